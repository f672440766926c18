"""The paper's Section 5 experiments, computed (figures are drawn by ``app.report``).

:func:`run_experiments` returns the three experiments' results and :func:`summarize` the
numbers a reader checks against the paper: P, K, Γ, the SARE residuals of our P and of the
printed one, final mean gains, m.s. errors at t = 1, 5, 10, fitted rates and theorem checks.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from . import paper, presets
from .result import Result
from .riccati import sare_residual
from .scenario import Scenario
from .simulate import simulate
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
