"""The event-loop stalls of a server's log, by kind and by when in a scripted session.

``python -m benchmarks.stall_kinds LOG [PHASES.json]`` reads the stalls that
``app/server/lag_monitor.py`` logged (each with the loop thread's stack, sampled while it was
stalled) and prints one row per stall: how long, what the loop was doing (the deepest frame
that names a kind of work, :data:`KINDS`), the project's own frame that led there, and the
phase of the bench's script it happened in (``benchmarks/firstpage.py`` writes the phases).
"""

from __future__ import annotations

import json
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

__all__ = ["KINDS", "classify", "read_stalls", "summary", "table"]

#: (kind, a frame's function, a piece of its file's path): the first found from the deepest
#: frame up names the stall.
KINDS = (
    ("gc: a full collection", "_garbage_collect", "document"),
    ("gc: a full collection", "_gc_callback", ""),
    ("gc: a full collection", "collect", "gc"),
    ("model graph: recompute", "recompute", "bokeh/document/models.py"),
    ("Panel: stylesheet walk", "patch_model_css", "panel"),
    ("page HTML: render", "server_html_page_for_session", "bokeh"),
    ("page HTML: render", "html_page_for_render_items", "bokeh"),
    ("document: validate", "validate", "bokeh/document/document.py"),
    ("first pull: document to JSON", "_handle_pull", "bokeh/server"),
    ("patch: serialise", "create", "bokeh/protocol/messages/patch_doc.py"),
    ("patch: serialise", "encode", "bokeh/core/serialization.py"),
    ("patch: apply the browser's", "apply_json_patch", "bokeh/document"),
    ("websocket: write", "write_message", "tornado"),
    ("page build", "create_app", "app/components/dashboard.py"),
    ("page build", "initialize_document", "bokeh"),
    ("model: new Bokeh models", "__init__", "bokeh/model/model.py"),
)
_FRAME = re.compile(r'^\s*File "([^"]+)", line (\d+), in (\S+)')
_LOGGED = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3}) .*event loop stalled for (\d+) ms")


def _frames(stack: str) -> list[tuple[str, str]]:
    return [(m.group(1), m.group(3)) for line in stack.splitlines()
            if (m := _FRAME.match(line))]


def classify(stack: str) -> tuple[str, str]:
    """``(kind, ours)``: the kind of work of a stall's stack (:data:`KINDS`, else the deepest
    frame as ``file:function``) and the innermost frame of the project's code (``app/...``)
    that led there, or ``-``."""
    frames = _frames(stack)
    kind = None
    for path, func in reversed(frames):
        for name, fn, where in KINDS:
            if func == fn and where in path:
                kind = name
                break
        if kind:
            break
    if kind is None:
        kind = (f"other: {frames[-1][0].rsplit('/', 2)[-1]}:{frames[-1][1]}" if frames
                else "not sampled")
    ours = "-"
    for path, func in reversed(frames):
        if "/app/" in path and "/site-packages/" not in path:
            ours = f"{path.rsplit('/app/', 1)[1]}:{func}"
            break
    return kind, ours


def read_stalls(log_text: str) -> list[dict]:
    """Every stall of a server's log: ``at`` (epoch s, when it was logged), ``ms``, ``kind``,
    ``ours`` and ``stack``."""
    from app.server.lag_monitor import parse_log

    stacks = parse_log(log_text)
    stamps = []
    for line in log_text.splitlines():
        m = _LOGGED.match(line)
        if m:
            stamps.append(time.mktime(time.strptime(m.group(1), "%Y-%m-%d %H:%M:%S"))
                          + int(m.group(2)) / 1e3)
    rows = []
    for k, (seconds, stack) in enumerate(stacks):
        kind, ours = classify(stack)
        rows.append({"at": stamps[k] if k < len(stamps) else None, "ms": round(1e3 * seconds),
                     "kind": kind, "ours": ours, "stack": stack})
    return rows


def _phase(at, phases) -> str:
    found = "-"
    for start, label in phases:
        if at is not None and start <= at:
            found = label
    return found


def summary(rows: list[dict], phases=()) -> dict:
    """Per kind: count, worst and total ms; the phase of the worst stall."""
    by_kind: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        by_kind[row["kind"]].append(row)
    out = {}
    for kind, group in sorted(by_kind.items(), key=lambda kv: -max(r["ms"] for r in kv[1])):
        worst = max(group, key=lambda r: r["ms"])
        out[kind] = {"n": len(group), "worst_ms": worst["ms"],
                     "total_ms": sum(r["ms"] for r in group),
                     "worst_phase": _phase(worst["at"], phases), "worst_ours": worst["ours"]}
    return out


def table(rows: list[dict], phases=()) -> str:
    """A Markdown table, one row per kind, then one line per stall in order."""
    t0 = phases[0][0] if phases else (rows[0]["at"] if rows and rows[0]["at"] else 0.0)
    lines = ["| kind | stalls | worst ms | sum ms | worst's phase | our frame of the worst |",
             "|---|---|---|---|---|---|"]
    for kind, s in summary(rows, phases).items():
        lines.append(f"| {kind} | {s['n']} | {s['worst_ms']} | {s['total_ms']} | "
                     f"{s['worst_phase']} | {s['worst_ours']} |")
    lines.append("")
    for row in rows:
        at = "-" if row["at"] is None else f"{row['at'] - t0:7.1f}"
        lines.append(f"{at} s  {row['ms']:5d} ms  {_phase(row['at'], phases):18s} "
                     f"{row['kind']:32s} {row['ours']}")
    return "\n".join(lines)


if __name__ == "__main__":
    text = Path(sys.argv[1]).read_text(errors="replace")
    marks = [tuple(p) for p in json.loads(Path(sys.argv[2]).read_text())] if len(
        sys.argv) > 2 else []
    print(table(read_stalls(text), marks))
