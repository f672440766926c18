"""Which theorem of the paper covers a scenario, with what guarantee; and measured decay rates.

Theorem names follow the paper's LaTeX labels, as the project's issues do: "Theorem 1"
(``theorem-1``), "Theorem 4.1" (``the4-1-linear``), the remark after Theorem 1
(``remark-11``), "Theorem 3.1" (``the-3.1``) and "Theorem 3.2" (``the3-1-linear``). In the
compiled paper (theorems numbered within Section 4) they print as Theorems 4.1, 4.2, 4.3, 4.4
and Remark 4.1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._gains import protocol_gains
from ._stats import t_quantile
from .errors import SareError
from .graphs import GraphAnalysis, analyze_graph
from .result import Result
from .scenario import Scenario


@dataclass(frozen=True)
class Condition:
    """One hypothesis of a theorem: its name, the value found, the requirement, pass/fail."""

    name: str
    value: str
    requirement: str
    passed: bool


@dataclass(frozen=True)
class TheoremCheck:
    """Whether one theorem applies to a scenario (``applies`` = every condition passed)."""

    key: str
    title: str
    paper_label: str
    conclusion: str
    conditions: tuple[Condition, ...]
    notes: tuple[str, ...] = ()

    @property
    def applies(self) -> bool:
        return all(c.passed for c in self.conditions)


@dataclass(frozen=True)
class TheoremReport:
    """Theorem checks of one scenario, plus the rates of Theorem 3.2.

    ``delta`` = 1/λmax(P) (m.s. rate of Theorem 3.2) and ``as_rate`` = δ/2 (a.s. rate of |ϑ|)
    are reported whenever the SARE is solvable; ``rate_guaranteed`` says whether Theorem 3.2
    actually applies. ``gamma_window`` = [1/λmax(P), 3/(2λmax(P))). ``input_bounded`` is True/False
    for the undirected protocol on a connected undirected graph (bounded iff 0 < γ <
    3/(2λmax(P))), None where the paper says nothing.
    """

    theorems: tuple[TheoremCheck, ...]
    sare_ok: bool
    sare_message: str
    lambda_max_P: float | None
    delta: float | None
    as_rate: float | None
    gamma_window: tuple[float, float] | None
    input_bounded: bool | None
    rate_guaranteed: bool
    graph_summary: str
    notes: tuple[str, ...] = field(default=())

    @property
    def applicable(self) -> tuple[str, ...]:
        """Keys of the theorems whose every condition holds."""
        return tuple(t.key for t in self.theorems if t.applies)

    def get(self, key: str) -> TheoremCheck:
        for t in self.theorems:
            if t.key == key:
                return t
        raise KeyError(key)

    def summary(self) -> str:
        """One plain-language line: which theorem covers the scenario."""
        if not self.sare_ok:
            return f"No theorem applies: {self.sare_message}"
        names = [t.title.split(" —")[0] for t in self.theorems if t.applies]
        if not names:
            return "No theorem of the paper covers this scenario."
        text = "Covered by " + " and ".join(names)
        if self.rate_guaranteed and self.delta is not None:
            text += f"; guaranteed m.s. rate δ = {self.delta:.4g}, a.s. rate δ/2 = "
            text += f"{self.as_rate:.4g}"
        return text + "."


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _sigma_gain0(scenario: Scenario, P: np.ndarray, graph: GraphAnalysis) -> np.ndarray:
    """Σ_i(0) from x(0): unified k1(k2 + σ_i/c_i)^μ, remark k1(k2 + σ_i)^μ."""
    x0 = scenario.initial_state()
    xi = np.asarray(graph.laplacian_csr @ x0)
    sigma = np.einsum("ia,ab,ib->i", xi, P, xi)
    c0 = np.asarray(scenario.c0)
    if scenario.protocol == "remark":
        return scenario.k1 * (scenario.k2 + sigma) ** scenario.mu
    return scenario.k1 * (scenario.k2 + sigma / c0) ** scenario.mu


def check_theorems(scenario: Scenario, graph: GraphAnalysis | None = None) -> TheoremReport:
    """Check the hypotheses of every theorem of the paper against ``scenario``.

    Cheap (a SARE solve, cached, and a graph analysis): meant to run on every slider move.
    Pass ``graph`` to reuse an existing :func:`~engine.analyze_graph` result.
    """
    graph = graph if graph is not None else analyze_graph(scenario.adjacency)
    try:
        # the SARE's verdict whatever the protocol, without re-validating a copy of it
        gains = protocol_gains(scenario, require_sare=True)
        sare_ok, sare_message = True, (
            f"SARE solved (relative residual {gains.sare_residual:.1e})"
            if gains.sare_residual is not None else "P supplied by the user")
        P = gains.P
        lam = gains.lambda_max_P
    except SareError as exc:
        sare_ok, sare_message, P, lam = False, str(exc), None, None
    overrides = [name for name in ("K", "Gamma", "P") if getattr(scenario, name) is not None]
    c0_min = float(np.min(scenario.c0))
    proto = scenario.protocol
    undirected = not graph.directed

    sare = Condition("SARE AᵀP + PA − PBBᵀP + CᵀPC + I = 0 solvable (P > 0)",
                     "yes" if sare_ok else "no", "solvable", sare_ok)
    default_gain = Condition("gains K = −BᵀP, Γ = PBBᵀP",
                             "default" if not overrides else "overridden: " + ", ".join(overrides),
                             "default", not overrides)
    tree = Condition("directed spanning tree", "yes" if graph.has_spanning_tree else "no",
                     "exists", graph.has_spanning_tree)
    connected = Condition("undirected and connected",
                          ("undirected" if undirected else "directed") + ", "
                          + ("connected" if graph.connected else "not connected"),
                          "undirected, connected", undirected and graph.connected)
    gamma_zero = Condition("γ", _fmt(scenario.gamma), "= 0", scenario.gamma == 0.0)

    def protocol_is(name: str) -> Condition:
        return Condition("protocol", proto, name, proto == name)

    def sigma0_condition() -> Condition:
        if P is None or proto not in ("unified", "remark"):
            return Condition("Σ_i(0)", "n/a", "≥ 1", False)
        s0 = float(np.min(_sigma_gain0(scenario, P, graph)))
        return Condition("min Σ_i(0)", _fmt(s0), "≥ 1", s0 >= 1.0)

    high_order = (
        Condition("μ", _fmt(scenario.mu), "> 1", scenario.mu > 1.0),
        Condition("k1", _fmt(scenario.k1), "≥ 1", scenario.k1 >= 1.0),
        Condition("k2", _fmt(scenario.k2), "≥ 1", scenario.k2 >= 1.0),
        Condition("min c_i(0)", _fmt(c0_min), "≥ 1", c0_min >= 1.0),
        sigma0_condition(),
    )
    theorems = [
        TheoremCheck(
            "theorem_1", "Theorem 1 — directed graphs, μ > 1", "theorem-1 (printed 4.1)",
            "m.s. and a.s. consensus", (tree, protocol_is("unified"), *high_order, gamma_zero,
                                        sare, default_gain)),
        TheoremCheck(
            "theorem_4_1", "Theorem 4.1 — directed graphs, μ = 1", "the4-1-linear (printed 4.2)",
            "m.s. and a.s. consensus",
            (tree, protocol_is("unified"),
             Condition("μ", _fmt(scenario.mu), "= 1", scenario.mu == 1.0),
             Condition("k1, k2", f"{_fmt(scenario.k1)}, {_fmt(scenario.k2)}", "> 0", True),
             gamma_zero, sare, default_gain)),
        TheoremCheck(
            "remark", "Remark — Σ_i = k1(k2 + σ_i)^μ on directed graphs",
            "remark-11 (printed Remark 4.1)", "m.s. and a.s. consensus",
            (tree, protocol_is("remark"), *high_order, gamma_zero, sare, default_gain)),
        TheoremCheck(
            "theorem_3_1", "Theorem 3.1 — undirected graphs, Σ_i = 1, γ = 0",
            "the-3.1 (printed 4.3)", "m.s. and a.s. consensus",
            (connected, protocol_is("undirected"), gamma_zero, sare, default_gain)),
    ]
    if lam is not None:
        lo, hi = 1.0 / lam, 3.0 / (2.0 * lam)
        window = Condition("γ window 1/λmax(P) ≤ γ < 3/(2λmax(P))", _fmt(scenario.gamma),
                           f"in [{_fmt(lo)}, {_fmt(hi)})", lo <= scenario.gamma < hi)
    else:
        lo = hi = None
        window = Condition("γ window 1/λmax(P) ≤ γ < 3/(2λmax(P))", _fmt(scenario.gamma),
                           "needs P", False)
    theorems.append(TheoremCheck(
        "theorem_3_2", "Theorem 3.2 — undirected graphs, γ window, explicit rates",
        "the3-1-linear (printed 4.4)",
        "m.s. exponential consensus at rate δ = 1/λmax(P), a.s. at δ/2, bounded input",
        (connected, protocol_is("undirected"), window, sare, default_gain)))
    t32 = theorems[-1]
    input_bounded = None
    if proto == "undirected" and undirected and graph.connected and hi is not None:
        input_bounded = 0.0 < scenario.gamma < hi
    notes = []
    if proto in ("unified", "remark") and scenario.gamma != 0:
        notes.append("The directed-graph theorems assume γ = 0.")
    if proto == "none":
        notes.append("Protocol 'none' applies no control: no theorem is about it.")
    if scenario.noise == "independent":
        notes.append("Independent noise (one w_i per agent) is beyond the paper, whose "
                     "agents share one Brownian motion; the theorems are stated for that case.")
        theorems = [TheoremCheck(t.key, t.title, t.paper_label, t.conclusion,
                                 (*t.conditions, Condition("noise model", "independent",
                                                           "common (one w)", False)), t.notes)
                    for t in theorems]
        t32 = theorems[-1]
    return TheoremReport(
        theorems=tuple(theorems), sare_ok=sare_ok, sare_message=sare_message,
        lambda_max_P=lam, delta=None if lam is None else 1.0 / lam,
        as_rate=None if lam is None else 0.5 / lam,
        gamma_window=None if lo is None else (lo, hi), input_bounded=input_bounded,
        rate_guaranteed=t32.applies, graph_summary=graph.summary(), notes=tuple(notes),
    )


def ms_bound(scenario: Scenario, t: np.ndarray) -> np.ndarray | None:
    """Theorem 3.2's bound on E|ϑ(t)|², or None where the theorem does not apply.

    The proof gives E ϑᵀ(L⊗P)ϑ ≤ ϑ(0)ᵀ(L⊗P)ϑ(0) e^{−δt}; with ϑᵀ(L⊗P)ϑ ≥ λ2(L) λmin(P) |ϑ|²
    on the disagreement subspace, E|ϑ|² ≤ ϑ(0)ᵀ(L⊗P)ϑ(0) / (λ2(L) λmin(P)) · e^{−δt}.
    """
    report = check_theorems(scenario)
    if not report.rate_guaranteed:
        return None
    graph = analyze_graph(scenario.adjacency)
    P = protocol_gains(scenario).P
    x0 = scenario.initial_state()
    theta0 = x0 - x0.mean(axis=0)
    V0 = float(np.einsum("ia,ab,ib->", np.asarray(graph.laplacian @ theta0), P, theta0))
    scale = V0 / (graph.lambda2 * float(np.linalg.eigvalsh(P)[0]))
    return scale * np.exp(-report.delta * np.asarray(t, dtype=float))


@dataclass(frozen=True)
class RateFit:
    """Least-squares fit log y(t) ≈ intercept − rate·t over [t_start, t_end].

    ``rate`` > 0 means exponential decay, comparable with δ = 1/λmax(P) for m.s. errors.
    ``rate_low``, ``rate_high``: its 95 % interval (``ci``), a delete-one-group jackknife over
    ``n_groups`` independent groups of paths (see :func:`fit_rate`); NaN where it does not exist
    (the median curve, fewer than two groups of paths, a leave-one-out curve not positive).
    """

    rate: float
    intercept: float
    t_start: float
    t_end: float
    quantity: str
    n_points: int
    rate_low: float = float("nan")
    rate_high: float = float("nan")
    n_groups: int = 0

    @property
    def ci(self) -> tuple[float, float]:
        """(rate_low, rate_high)."""
        return self.rate_low, self.rate_high


def _log_slope(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    slope, intercept = np.polyfit(t, np.log(y), 1)
    return float(slope), float(intercept)


def _jackknife_rate(result: Result, mask: np.ndarray, level: float) -> tuple[float, float, int]:
    """Jackknife half-width of the fitted rate of E|ϑ|² and the number of groups used.

    Group g holds the paths p ≡ g (mod G) (``Result.ms_disagreement_by_group``): the groups are
    independent and alike, so the rates of the leave-one-group-out curves r_(−g) give the
    variance (G − 1)/G · Σ (r_(−g) − r̄)² (Shao & Tu, The Jackknife and Bootstrap, Springer
    1995, ch. 2; consistent for smooth functions of means), and the interval uses the Student
    t quantile with G − 1 degrees of freedom.
    """
    means, counts = result.ms_disagreement_by_group, result.n_paths_by_group
    if means is None or counts is None:
        return float("nan"), float("nan"), 0
    used = np.flatnonzero(counts > 0)
    if used.size < 2:
        return float("nan"), float("nan"), int(used.size)
    sums = means[used] * counts[used, None]
    total, n_total = sums.sum(axis=0), counts[used].sum()
    t = result.t[mask]
    rates = np.empty(used.size)
    for j in range(used.size):
        rest = (total - sums[j]) / (n_total - counts[used[j]])
        y = rest[mask]
        if not np.all(np.isfinite(y) & (y > 0.0)):
            return float("nan"), float("nan"), int(used.size)
        rates[j] = -_log_slope(t, y)[0]
    g = used.size
    variance = (g - 1) / g * float(np.sum((rates - rates.mean()) ** 2))
    half = t_quantile(g, level) * np.sqrt(variance)
    return half, half, g


def fit_rate(result: Result, *, quantity: str = "ms_disagreement",
             t_start: float | None = None, t_end: float | None = None,
             floor: float = 1e-280, level: float = 0.95) -> RateFit:
    """Empirical exponential decay rate of an ensemble error curve of ``result``.

    ``quantity``: ``"ms_disagreement"`` (E|ϑ|², default) or ``"median_disagreement"`` (the
    50 % quantile of |ϑ|², robust to rare large paths). The default window is the last three
    quarters of the horizon; points at or below ``floor`` or non-finite are left out.

    The interval (``level``, 95 %) of the E|ϑ|² rate is a jackknife over 20 groups of paths,
    not the regression's standard error: every point of the curve is a mean over the same
    paths, so the residuals of the fit are strongly correlated in time and the textbook
    standard error (which assumes independent residuals) is wrong, typically far too small.
    Leaving out one independent group of paths at a time and refitting carries that
    correlation into the spread of the refitted rates. It assumes the mean curve itself is
    reliable: where ``result.disagreement_heavy_tailed`` is set it is not. The median curve
    has no interval (NaN): its groups' quantiles are not kept.
    """
    if quantity == "ms_disagreement":
        y = result.ms_disagreement
    elif quantity == "median_disagreement":
        y = result.disagreement_quantiles[1]
    else:
        raise ValueError(f"`quantity` must be 'ms_disagreement' or 'median_disagreement', "
                         f"found {quantity!r}")
    t = result.t
    t0 = 0.25 * t[-1] if t_start is None else float(t_start)
    t1 = t[-1] if t_end is None else float(t_end)
    mask = (t >= t0) & (t <= t1) & np.isfinite(y) & (y > floor)
    if mask.sum() < 2:
        return RateFit(float("nan"), float("nan"), t0, t1, quantity, int(mask.sum()))
    slope, intercept = _log_slope(t[mask], y[mask])
    rate = -slope
    if quantity == "ms_disagreement":
        below, above, groups = _jackknife_rate(result, mask, level)
    else:
        below = above = float("nan")
        groups = 0
    return RateFit(rate, intercept, t0, t1, quantity, int(mask.sum()),
                   rate - below, rate + above, groups)
