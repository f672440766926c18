"""A whole view in one URL parameter: compact, versioned, validated on the way back.

``encode_view`` packs the scenario (``Scenario.to_dict()``), the node layout and the γ list into
JSON, deflates it and writes it as unpadded base64url; ``decode_view`` reverses this and validates
the scenario with ``Scenario.from_dict``. Pure functions, no Panel.
"""

from __future__ import annotations

import base64
import binascii
import json
import zlib

import numpy as np

import engine

__all__ = ["QUERY_KEY", "ShareError", "decode_view", "encode_view", "query_value"]

#: The query parameter holding the view: ``...?s=<payload>``.
QUERY_KEY = "s"
_VERSION = 1
#: Longest link payload read, and the most its JSON may inflate to (a deflate "bomb" of a few
#: kB could otherwise expand to gigabytes on the server).
MAX_LINK_CHARS = 400_000
MAX_LINK_JSON_BYTES = 8_000_000


class ShareError(ValueError):
    """The link's payload cannot be read (truncated, not ours, or an invalid scenario)."""


def encode_view(scenario: engine.Scenario, *, positions=None, compare_gammas: str | None = None
                ) -> str:
    """Compact base64url text of the scenario (graph included), layout and γ list."""
    payload: dict = {"v": _VERSION, "scenario": scenario.to_dict()}
    if positions is not None and len(positions):
        payload["pos"] = np.round(np.asarray(positions, dtype=float), 3).tolist()
    if compare_gammas is not None:
        payload["gammas"] = compare_gammas
    raw = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
    packed = zlib.compress(raw, 9)
    return base64.urlsafe_b64encode(packed).rstrip(b"=").decode("ascii")


def decode_view(text: str | bytes) -> tuple[engine.Scenario, np.ndarray | None, str | None]:
    """``(scenario, positions or None, γ list text or None)``; raises :class:`ShareError`."""
    if isinstance(text, bytes):
        text = text.decode("ascii", errors="replace")
    text = (text or "").strip()
    if not text:
        raise ShareError("the link holds no scenario")
    if len(text) > MAX_LINK_CHARS:
        raise ShareError(f"the link is too long ({len(text):,} characters; at most "
                         f"{MAX_LINK_CHARS:,} are read)")
    damaged = "the link is damaged or truncated (copy the whole address)"
    try:
        packed = base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))
        inflater = zlib.decompressobj()
        raw = inflater.decompress(packed, MAX_LINK_JSON_BYTES)
    except (binascii.Error, zlib.error, ValueError):
        raise ShareError(damaged) from None
    if inflater.unconsumed_tail:
        raise ShareError(f"the link's scenario is larger than {MAX_LINK_JSON_BYTES:,} bytes")
    try:
        payload = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise ShareError(damaged) from None  # JSONDecodeError and huge integers are ValueErrors
    if not isinstance(payload, dict) or payload.get("v") != _VERSION or "scenario" not in payload:
        raise ShareError("the link was not made by this version of the dashboard")
    try:
        scenario = engine.Scenario.from_dict(payload["scenario"])
    except engine.EngineError as exc:
        raise ShareError(f"the link's scenario is not valid: {exc}") from None
    except (RecursionError, TypeError, ValueError, OverflowError):
        raise ShareError(damaged) from None
    positions = payload.get("pos")
    if positions is not None:
        try:
            positions = np.asarray(positions, dtype=float)
        except (TypeError, ValueError):
            positions = None
        if positions is not None and (positions.ndim != 2 or positions.shape != (
                scenario.n_agents, 2) or not np.all(np.isfinite(positions))):
            positions = None
    gammas = payload.get("gammas")
    if gammas is not None and not isinstance(gammas, str):
        gammas = None
    return scenario, positions, gammas


def query_value(args, key: str) -> str:
    """The last value of ``?key=…`` in ``pn.state.session_args`` ({name: [bytes, …]}), decoded,
    stripped and lower-cased; "" when absent."""
    raw = (args or {}).get(key)
    if isinstance(raw, (list, tuple)):
        raw = raw[-1] if raw else None
    if isinstance(raw, bytes):
        raw = raw.decode("utf-8", errors="replace")
    return "" if raw is None else str(raw).strip().lower()
