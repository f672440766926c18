"""`Result`: what a simulation returns, on the recording grid, and its export formats."""

from __future__ import annotations

import functools
import json
import math
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from .errors import EngineError
from .protocols import ProtocolGains
from .scenario import Scenario

QUANTILE_LEVELS = (0.1, 0.5, 0.9)


def _with_interval(value: float, low: float, high: float) -> str:
    """"v [lo, hi]" with enough digits that the bounds differ (NaN bounds: "no interval")."""
    if not (np.isfinite(low) and np.isfinite(high)):
        return f"{value:.4g} (no interval)"
    width = abs(high - low)
    size = max(abs(value), abs(low), abs(high))
    digits = 4 if width == 0 or size == 0 else min(12, max(4, 2 + math.ceil(
        math.log10(size / width))))
    return f"{value:.{digits}g} [{low:.{digits}g}, {high:.{digits}g}]"


@dataclass(frozen=True, eq=False)
class Result:
    """Sample paths and ensemble statistics of one (possibly partial) run.

    Shapes: R records, N agents, n states, S sample paths, Nb = min(N, 8) banded agents.
    Every statistic is over the ``n_paths_used`` paths that did not diverge.

    Attributes
    ----------
    t : (R,)  recording times.
    sample_x : (S, R, N, n)  full states of paths 0 … S−1 (NaN after a divergence).
    sample_gain, sample_sigma_gain, sample_input_norm : (S, R, N)  c_i, Σ_i and |u_i|.
    ms_relative_error : (R, N, n)  E (x_ik − x_1k)², the paper's m.s. relative states.
    ms_disagreement : (R,)  E |ϑ|², ϑ = x − 1⊗x̄ (the disagreement vector).
    mean_gain : (R, N)  E c_i.
    disagreement_quantiles : (3, R)  10/50/90 % quantiles of |ϑ|² over paths.
    component_error_quantiles : (3, R, n)  quantiles of Σ_i (x_ik − x_1k)².
    gain_quantiles : (3, R, Nb)  quantiles of c_i.
    final_disagreement : (P,)  |ϑ(T)|² of every path (NaN for diverged or not yet run paths).
    max_input_norm : (P,)  per path the largest |u_i| over agents and records (NaN likewise).

    How far to trust the means (``docs/TRUST.md``; None on results read by :meth:`from_npz`):

    ms_disagreement_ci : (2, R)  95 % interval (lower row first) for E |ϑ|².
    component_error_ci : (2, R, n)  95 % interval for Σ_i E (x_ik − x_1k)²
        (:attr:`ms_component_error`).
    mean_gain_ci : (2, R, N)  95 % interval for E c_i.
        All three are t_{n−1} · s/√n around the plotted mean, s the sample standard deviation
        over the paths used (lower bounds of the squared errors clipped at 0). They assume a
        finite variance: where ``*_heavy_tailed`` is True they are not to be trusted.
    disagreement_tail_index : (R,), component_tail_index : (R, n)  Hill's estimate α̂ of the
        tail index of |ϑ|² and of Σ_i (x_ik − x_1k)² over paths (P(v > x) ~ x^−α), from the
        ``tail_k`` largest paths (k = ⌊√n⌋ clipped to [10, 100]); ∞ when the top values are
        equal, NaN with fewer than k + 1 paths.
    disagreement_top_share : (R,), component_top_share : (R, n)  share of the sum over paths
        (so of the mean) held by the single largest path.
    disagreement_heavy_tailed : (R,), component_heavy_tailed : (R, n)  α̂ < 2 / (1 + 1.645/√k):
        the data reject a finite variance (α ≥ 2) at the one-sided 5 % level, so the mean is
        set by a few paths and its interval is meaningless.
    tail_k : int  k of the Hill estimates.
    ms_disagreement_by_group : (G, R), n_paths_by_group : (G,)  E |ϑ|² over the paths
        p ≡ g (mod G), G = 20, and their counts: the jackknife of :func:`engine.fit_rate`.
    ci_level : float  0.95.

    In words: :meth:`summary` (one line with the final intervals, the fitted rate's interval
    and every warning), :meth:`trust_warnings` (the sample's heavy-tail flags, then
    :attr:`analytic_warnings`, which depend on the model and not on the sample) and
    :attr:`heavy_tail_share`.
    """

    scenario: Scenario
    gains: ProtocolGains
    t: np.ndarray
    sample_path_index: np.ndarray
    sample_x: np.ndarray
    sample_gain: np.ndarray
    sample_sigma_gain: np.ndarray
    sample_input_norm: np.ndarray
    sample_diverged: np.ndarray
    ms_relative_error: np.ndarray
    ms_disagreement: np.ndarray
    mean_gain: np.ndarray
    disagreement_quantiles: np.ndarray
    component_error_quantiles: np.ndarray
    gain_quantiles: np.ndarray
    n_paths_done: int
    n_paths_used: int
    n_diverged: int
    diverged_paths: np.ndarray
    first_divergence_time: float | None
    complete: bool
    cancelled: bool
    elapsed: float
    final_disagreement: np.ndarray
    max_input_norm: np.ndarray
    quantile_levels: tuple[float, float, float] = QUANTILE_LEVELS
    quantile_resolution_decades: float = math.log10(1.25)  # engine._simulate.HIST_WIDTH
    ms_disagreement_ci: np.ndarray | None = None
    component_error_ci: np.ndarray | None = None
    mean_gain_ci: np.ndarray | None = None
    disagreement_tail_index: np.ndarray | None = None
    component_tail_index: np.ndarray | None = None
    disagreement_top_share: np.ndarray | None = None
    component_top_share: np.ndarray | None = None
    disagreement_heavy_tailed: np.ndarray | None = None
    component_heavy_tailed: np.ndarray | None = None
    tail_k: int | None = None
    ms_disagreement_by_group: np.ndarray | None = None
    n_paths_by_group: np.ndarray | None = None
    ci_level: float = 0.95

    # ---- conveniences --------------------------------------------------------------------
    @property
    def n_paths(self) -> int:
        """Paths requested by the scenario."""
        return self.scenario.n_paths

    @property
    def progress(self) -> float:
        """Fraction of the requested paths done."""
        return self.n_paths_done / self.scenario.n_paths

    @property
    def ms_component_error(self) -> np.ndarray:
        """(R, n) Σ_i E (x_ik − x_1k)², the curve behind :attr:`component_error_ci`."""
        return self.ms_relative_error.sum(axis=1)

    # ---- how far to trust it ---------------------------------------------------------------
    @functools.cached_property
    def analytic_warnings(self) -> tuple[str, ...]:
        """Heavy-tail warnings that do not depend on the sample: from A, B, noise_scale·C, this
        run's K, the graph and the starting gains (:func:`engine.tail_warnings`; the rule is in
        docs/TRUST.md, "The analytic warning"). Empty when there is none."""
        from ._tails import tail_warnings

        return tail_warnings(self.scenario, self.gains.K)

    def heavy_tail_counts(self) -> tuple[int, np.ndarray] | None:
        """Records at which the sample flags E|ϑ|² and each Σ_i E(x_ik − x_1k)² as heavy-tailed
        (``*_heavy_tailed``): (count for |ϑ|², (n,) counts); None without the flags."""
        if self.disagreement_heavy_tailed is None or self.component_heavy_tailed is None:
            return None
        return (int(np.count_nonzero(self.disagreement_heavy_tailed)),
                np.count_nonzero(self.component_heavy_tailed, axis=0))

    @property
    def heavy_tail_share(self) -> float | None:
        """Share of the records at which any mean-square curve is flagged heavy-tailed."""
        if self.disagreement_heavy_tailed is None or self.component_heavy_tailed is None:
            return None
        flagged = self.disagreement_heavy_tailed | self.component_heavy_tailed.any(axis=1)
        return float(np.count_nonzero(flagged) / max(flagged.size, 1))

    def sample_warnings(self) -> tuple[str, ...]:
        """The sample's heavy-tail flags in words (empty when none is set)."""
        counts = self.heavy_tail_counts()
        if counts is None:
            return ()
        parts = []
        R = self.t.size
        if counts[0]:
            low = np.nanmin(np.where(self.disagreement_heavy_tailed,
                                     self.disagreement_tail_index, np.nan))
            parts.append(f"E|ϑ|² at {counts[0]} of {R} records (tail index down to {low:.2g})")
        for k, count in enumerate(counts[1]):
            if count:
                flags = self.component_heavy_tailed[:, k]
                low = np.nanmin(np.where(flags, self.component_tail_index[:, k], np.nan))
                parts.append(f"Σ_i E(x_ik − x_0k)² of state k = {k} at {count} of {R} records "
                             f"(tail index down to {low:.2g})")
        if not parts:
            return ()
        return ("heavy tails in the sample (it rejects a finite variance): " + ", ".join(parts)
                + "; those means are set by a few paths and their 95 % intervals are not to be "
                  "trusted",)

    def trust_warnings(self) -> tuple[str, ...]:
        """Every warning on how far to trust the means: the sample's, then the analytic ones."""
        return (*self.sample_warnings(), *self.analytic_warnings)

    def trust_notes(self) -> tuple[str, ...]:
        """The final E|ϑ|² with its 95 % interval and the fitted rate with its interval."""
        from .theory import fit_rate

        notes = []
        level = f"{100 * self.ci_level:g} %"
        last = self.ms_disagreement[-1]
        if self.ms_disagreement_ci is not None and np.isfinite(last):
            notes.append(f"E|ϑ(T)|² = {_with_interval(last, *self.ms_disagreement_ci[:, -1])} "
                         f"({level})")
        if self.component_error_ci is not None:
            parts = [f"k = {k}: {_with_interval(v, *self.component_error_ci[:, -1, k])}"
                     for k, v in enumerate(self.ms_component_error[-1]) if np.isfinite(v)]
            if parts:
                notes.append(f"Σ_i E(x_ik − x_0k)²(T) {', '.join(parts)} ({level})")
        fit = fit_rate(self)
        if np.isfinite(fit.rate):
            notes.append(f"fitted decay rate of E|ϑ|² over t ∈ [{fit.t_start:.3g}, "
                         f"{fit.t_end:.3g}]: {_with_interval(fit.rate, *fit.ci)}")
        return tuple(notes)

    def summary(self) -> str:
        """One plain-language line about the run: paths, divergences, the final E|ϑ|² with
        its interval, the fitted rate with its interval, and every trust warning."""
        state = "complete" if self.complete else ("cancelled" if self.cancelled else "partial")
        text = (f"{state}: {self.n_paths_used} of {self.n_paths_done} paths used "
                f"({self.scenario.n_paths} requested), {self.t.size} records, "
                f"{self.elapsed:.2f} s")
        if self.n_diverged:
            text += (f"; {self.n_diverged} path(s) diverged, first at t = "
                     f"{self.first_divergence_time:.4g}")
        for part in self.trust_notes():
            text += f"; {part}"
        for warning in self.trust_warnings():
            text += f"; warning: {warning}"
        return text

    # ---- export --------------------------------------------------------------------------
    _ARRAYS = ("t", "sample_path_index", "sample_x", "sample_gain", "sample_sigma_gain",
               "sample_input_norm", "sample_diverged", "ms_relative_error", "ms_disagreement",
               "mean_gain", "disagreement_quantiles", "component_error_quantiles",
               "gain_quantiles", "diverged_paths", "final_disagreement", "max_input_norm")
    #: Arrays written when present and read when found (files from before they existed lack
    #: them; the result then has None there).
    _OPTIONAL_ARRAYS = ("ms_disagreement_ci", "component_error_ci", "mean_gain_ci",
                        "disagreement_tail_index", "component_tail_index",
                        "disagreement_top_share", "component_top_share",
                        "disagreement_heavy_tailed", "component_heavy_tailed",
                        "ms_disagreement_by_group", "n_paths_by_group")

    def to_npz(self, path: str | Path) -> Path:
        """Write every array, the scenario JSON and the gains to a compressed ``.npz`` archive.

        The archive is written to exactly ``path`` (no ``.npz`` is appended); returns ``path``.
        """
        path = Path(path)
        meta = {name: getattr(self, name) for name in (
            "n_paths_done", "n_paths_used", "n_diverged", "first_divergence_time", "complete",
            "cancelled", "elapsed", "quantile_resolution_decades")}
        meta["quantile_levels"] = list(self.quantile_levels)
        meta["sare_residual"] = self.gains.sare_residual
        meta["gains_from_sare"] = self.gains.from_sare
        meta["tail_k"] = self.tail_k
        optional = {name: getattr(self, name) for name in self._OPTIONAL_ARRAYS
                    if getattr(self, name) is not None}
        # an open file: np.savez_compressed appends ".npz" to a name that lacks it
        with open(path, "wb") as file:
            np.savez_compressed(
                file, **{name: getattr(self, name) for name in self._ARRAYS}, **optional,
                P=self.gains.P, K=self.gains.K, Gamma=self.gains.Gamma,
                scenario_json=np.array(self.scenario.to_json()),
                meta_json=np.array(json.dumps(meta)),
            )
        return path

    @classmethod
    def from_npz(cls, path: str | Path) -> Result:
        """Read a file written by :meth:`to_npz` (whatever its name).

        Raises
        ------
        OSError
            The file cannot be opened.
        EngineError
            The file is not an archive written by :meth:`to_npz` (``ScenarioError`` when its
            scenario is invalid).
        """
        try:
            with np.load(path, allow_pickle=False) as data:
                if not hasattr(data, "files"):
                    raise EngineError(f"{path}: is a single array, not a result archive")
                missing = [k for k in ("meta_json", "scenario_json", "P", "K", "Gamma",
                                       *cls._ARRAYS) if k not in data.files]
                if missing:
                    raise EngineError(f"{path}: is not a result archive written by "
                                      f"Result.to_npz (missing {', '.join(missing[:3])})")
                meta = json.loads(str(data["meta_json"]))
                gains = ProtocolGains(P=data["P"], K=data["K"], Gamma=data["Gamma"],
                                      sare_residual=meta.pop("sare_residual"),
                                      from_sare=meta.pop("gains_from_sare"))
                arrays = {name: data[name] for name in cls._ARRAYS}
                arrays.update({name: data[name] for name in cls._OPTIONAL_ARRAYS
                               if name in data.files})
                scenario = Scenario.from_json(str(data["scenario_json"]))
        except (zipfile.BadZipFile, json.JSONDecodeError, KeyError, TypeError) as exc:
            raise EngineError(f"{path}: is not a readable result archive ({exc})") from exc
        except ValueError as exc:
            if isinstance(exc, EngineError):
                raise
            # np.load's "cannot load file" (neither .npy nor .npz) and pickled-object refusals
            raise EngineError(f"{path}: is not a result archive ({exc})") from exc
        meta["quantile_levels"] = tuple(meta["quantile_levels"])
        names = {f.name for f in fields(cls)}
        return cls(scenario=scenario, gains=gains, **arrays,
                   **{k: v for k, v in meta.items() if k in names})

    def to_csv(self, path: str | Path | None = None) -> str:
        """Ensemble statistics as a CSV table that ``pandas.read_csv`` reads as it stands.

        One header line, then one row per recording time; agents and components are counted
        from 0 as in the API. Columns: ``t``, ``ms_disagreement`` with its interval
        (``ms_disagreement_ci_low``/``_high``), its quantiles ``disagreement_q10/50/90``, its
        tail index and heavy-tail flag (``disagreement_tail_index``,
        ``disagreement_heavy_tailed``: True/False), then per component ``ms_component_error_x{k}``
        with its interval, tail index and flag, ``ms_rel_err_agent{i}_x{k}``
        (E (x_ik − x_0k)²) and ``mean_gain_agent{i}`` with its interval (columns of intervals
        and flags are absent for results read from archives older than them).

        Returns the text. With ``path``, also writes it, and the run's metadata (summary,
        scenario, column descriptions; CSV on the Web format) to ``<path>-metadata.json``.
        """
        from ._export import csv_text, write_csv

        if path is None:
            return csv_text(self)
        return write_csv(self, path)[0]

    def to_xarray(self):
        """The run as an :class:`xarray.Dataset`.

        Coordinates ``t``, ``agent`` and ``component`` (from 0), ``quantile`` (the levels),
        ``bound`` (``lower``/``upper`` of the intervals), ``sample`` (stored sample paths),
        ``path``, ``group``; variables are the statistics of this class under their own names
        (``ms_disagreement``, ``ms_disagreement_ci``, ``ms_relative_error``, ``mean_gain``, the
        quantiles, tail indices and heavy-tail flags, the sample paths) plus ``P``, ``K``,
        ``Gamma``, each with ``long_name`` and ``units``. Attributes: the scenario as JSON
        (``scenario``), the summary line and the run's counts.
        """
        from ._export import to_xarray

        return to_xarray(self)

    def to_netcdf(self, path: str | Path) -> Path:
        """Write :meth:`to_xarray` as NetCDF-3 (64-bit offsets, xarray's scipy backend: no
        HDF5 library needed); returns ``path``. ``xarray.open_dataset(path)`` reads it."""
        from ._export import to_netcdf

        return to_netcdf(self, path)
