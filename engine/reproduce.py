"""The paper's Section 5 experiments, computed (figures are drawn by ``app.report``).

:func:`run_experiments` returns the three experiments' results and :func:`summarize` the
numbers a reader checks against the paper: P, K, Γ, the SARE residuals of our P and of the
printed one, final mean gains, m.s. errors at t = 1, 5, 10, fitted rates and theorem checks,
and per experiment how far to trust them (``trust``: the final interval, the rate interval,
the heavy-tail flags and the analytic warnings).
:func:`save_experiments` writes the results to a directory and :func:`load_experiments` reads
them back, so ``python -m app.report DIR`` can draw the figures without re-simulating.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import paper, presets
from ._simulate import simulate
from .errors import EngineError
from .result import Result
from .riccati import sare_residual
from .scenario import Scenario
from .theory import check_theorems, fit_rate

REPORT_TIMES = (1.0, 5.0, 10.0)


@dataclass(frozen=True)
class Experiments:
    """Results of Section 5: directed, undirected (γ = 1) and the γ comparison."""

    directed: Result
    undirected: Result
    gamma_comparison: dict[float, Result]


def experiment_scenarios(n_paths: int = 100, seed: int = 0,
                         T: float = 10.0) -> dict[str, Scenario | list[Scenario]]:
    """The scenarios of Section 5 (with the number of paths, seed and horizon given)."""
    common = dict(n_paths=n_paths, seed=seed, T=T)
    return {
        "directed": presets.paper_directed(**common),
        "undirected": presets.paper_undirected(**common),
        "gamma_comparison": presets.gamma_comparison(presets.paper_gamma_comparison(**common)),
    }


def run_experiments(n_paths: int = 100, seed: int = 0, T: float = 10.0,
                    progress: Callable[[str], None] | None = None) -> Experiments:
    """Simulate the three experiments of Section 5."""
    scenarios = experiment_scenarios(n_paths, seed, T)
    say = progress or (lambda _msg: None)
    say("directed graph, unified protocol μ = 1")
    directed = simulate(scenarios["directed"])
    say("undirected graph, γ = 1")
    undirected = simulate(scenarios["undirected"])
    comparison = {}
    for s in scenarios["gamma_comparison"]:
        say(f"γ comparison, γ = {s.gamma:g}")
        comparison[s.gamma] = simulate(s)
    return Experiments(directed, undirected, comparison)


def _at_times(result: Result, times=REPORT_TIMES) -> dict[str, dict[str, object]]:
    out: dict[str, dict[str, object]] = {}
    for t in times:
        if t > result.t[-1] + 1e-12:
            continue
        k = int(np.argmin(np.abs(result.t - t)))
        per_agent = result.ms_relative_error[k]  # (N, n)
        out[f"t={t:g}"] = {
            "per_component_sum_over_agents": per_agent.sum(axis=0).tolist(),
            "per_agent": per_agent.tolist(),
        }
    return out


def _trust(result: Result, fit) -> dict[str, object]:
    """How far the numbers of one experiment can be trusted (docs/TRUST.md)."""
    def number(x):
        return float(x) if x is not None and np.isfinite(x) else None  # strict JSON: no NaN

    def listed(a):
        return None if a is None else [number(x) for x in np.asarray(a, dtype=float)]

    counts = result.heavy_tail_counts()
    ci = result.ms_disagreement_ci
    return {
        "ms_disagreement_final": number(result.ms_disagreement[-1]),
        "ms_disagreement_final_ci": None if ci is None else listed(ci[:, -1]),
        "ci_level": result.ci_level,
        "fitted_rate_ci": [number(fit.rate_low), number(fit.rate_high)],
        "heavy_tail_share": result.heavy_tail_share,
        "heavy_tailed_records": None if counts is None else {
            "ms_disagreement": counts[0], "component": counts[1].tolist()},
        "analytic_warnings": list(result.analytic_warnings),
        "warnings": list(result.trust_warnings()),
    }


def _describe(result: Result) -> dict[str, object]:
    report = check_theorems(result.scenario)
    fit = fit_rate(result)
    fit_median = fit_rate(result, quantity="median_disagreement")
    return {
        "scenario": result.scenario.to_dict(),
        "n_paths_used": result.n_paths_used,
        "n_diverged": result.n_diverged,
        "final_mean_gain": result.mean_gain[-1].tolist(),
        "ms_relative_error": _at_times(result),
        "fitted_rate_ms_disagreement": fit.rate,
        "fitted_rate_median_disagreement": fit_median.rate,
        "fit_window": [fit.t_start, fit.t_end],
        "trust": _trust(result, fit),
        "theorems_applicable": list(report.applicable),
        "theorem_summary": report.summary(),
        "delta": report.delta,
        "gamma_window": list(report.gamma_window) if report.gamma_window else None,
    }


def summarize(experiments: Experiments) -> dict[str, object]:
    """A JSON-ready summary of the experiments, beside the paper's printed numbers."""
    s = experiments.directed.scenario
    gains = experiments.directed.gains
    return {
        "P": gains.P.tolist(),
        "K": gains.K.tolist(),
        "Gamma": gains.Gamma.tolist(),
        "lambda_max_P": gains.lambda_max_P,
        "sare_residual": gains.sare_residual,
        "printed": {
            "P": paper.PRINTED_P.tolist(),
            "K": paper.PRINTED_K.tolist(),
            "Gamma": paper.PRINTED_GAMMA.tolist(),
            "sare_residual": sare_residual(s.A, s.B, s.noise_matrix, paper.PRINTED_P),
            "residual_matrix": (s.A.T @ paper.PRINTED_P + paper.PRINTED_P @ s.A
                                - paper.PRINTED_P @ s.B @ s.B.T @ paper.PRINTED_P
                                + s.C.T @ paper.PRINTED_P @ s.C + np.eye(2)).tolist(),
            "lambda_max_P": float(np.linalg.eigvalsh(paper.PRINTED_P)[-1]),
        },
        "directed": _describe(experiments.directed),
        "undirected": _describe(experiments.undirected),
        "gamma_comparison": {f"{g:g}": _describe(r)
                             for g, r in experiments.gamma_comparison.items()},
    }


INDEX_FILE = "experiments.json"
"""Name of the index that :func:`save_experiments` writes beside the result archives."""


def save_experiments(experiments: Experiments, out_dir: str | Path) -> list[Path]:
    """Write every experiment's :class:`Result` as ``.npz`` plus the index ``experiments.json``.

    Files: ``directed.npz``, ``undirected.npz``, ``gamma_comparison_{k}.npz`` (k = 0, 1, … in
    the order of ``experiments.gamma_comparison``). Returns the paths written, index last.
    """
    out = Path(out_dir)
    files = {"directed": "directed.npz", "undirected": "undirected.npz",
             "gamma_comparison": [f"gamma_comparison_{k}.npz"
                                  for k in range(len(experiments.gamma_comparison))]}
    written = [experiments.directed.to_npz(out / files["directed"]),
               experiments.undirected.to_npz(out / files["undirected"])]
    for name, result in zip(files["gamma_comparison"], experiments.gamma_comparison.values(),
                            strict=True):
        written.append(result.to_npz(out / name))
    index = out / INDEX_FILE
    index.write_text(json.dumps(files, indent=2))
    return [*written, index]


def load_experiments(data_dir: str | Path) -> Experiments:
    """Read a directory written by :func:`save_experiments`.

    Raises
    ------
    OSError
        A file cannot be read.
    EngineError
        The index or an archive is not what :func:`save_experiments` writes.
    """
    root = Path(data_dir)
    index = root / INDEX_FILE
    try:
        files = json.loads(index.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise EngineError(f"{index}: is not an experiments index ({exc})") from exc
    names = files.get("gamma_comparison") if isinstance(files, dict) else None
    if (not isinstance(names, list) or not all(isinstance(n, str) for n in names)
            or not all(isinstance(files.get(k), str) for k in ("directed", "undirected"))):
        raise EngineError(f"{index}: must map 'directed' and 'undirected' to file names and "
                          f"'gamma_comparison' to a list of file names")

    def read(name: str) -> Result:
        if Path(name).name != name:  # names only: the index must not point outside root
            raise EngineError(f"{index}: {name!r} is not a plain file name")
        return Result.from_npz(root / name)

    comparison = {}
    for name in names:
        result = read(name)
        comparison[result.scenario.gamma] = result  # γ is part of the stored scenario
    return Experiments(read(files["directed"]), read(files["undirected"]), comparison)
