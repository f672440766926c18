"""Preset graphs and scenarios: the paper's Section 5 experiments and the teaching cases.

The paper's graph figures are missing, so :func:`directed_six` and :func:`undirected_six` are
ours (see :mod:`engine.paper`). Every preset is a function returning a fresh, validated
:class:`~engine.Scenario`; :data:`PRESETS` lists them by name, each with a one-line
explanation and ONE claim, a sentence about the engine's numbers that
``tests/engine/test_preset_claims.py`` checks (``docs/TEACHING.md`` lists what it measured).

The teaching agents are harmonic oscillators, ẋ₁ = x₂, ẋ₂ = −x₁ + u (:data:`TEACHING_A`):
alone they neither settle nor agree, so when they agree it is the protocol's work. In the
paper's example A is Hurwitz and every agent decays to 0 on its own, so there "consensus" is
just stability (see the claim of ``paper_directed``).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from .errors import SareError
from .graphs import (
    complete_graph,
    line_graph,
    random_graph,
    ring_graph,
    ring_with_chords,
    star_graph,
)
from .paper import (
    GAMMA_COMPARISON_VALUES,
    GAMMA_COMPARISON_X0,
    PAPER_A,
    PAPER_B,
    PAPER_C,
    directed_six,
    undirected_six,
)
from .riccati import solve_sare
from .scenario import Scenario

log = logging.getLogger(__name__)

__all__ = [
    "GRAPHS",
    "PRESETS",
    "TEACHING_A",
    "TEACHING_B",
    "TEACHING_C",
    "Preset",
    "complete_graph",
    "consensus_not_stability",
    "directed_six",
    "directed_six_without_edge",
    "directed_without_spanning_tree",
    "effect_of_mu",
    "gamma_comparison",
    "gamma_speeds_adaptation",
    "lambda_max_by_noise_scale",
    "line_graph",
    "load_presets",
    "network_matters",
    "no_spanning_tree",
    "noise_too_strong",
    "oscillators",
    "paper_directed",
    "paper_gamma_comparison",
    "paper_undirected",
    "random_graph",
    "ring_graph",
    "ring_start",
    "ring_with_chords",
    "sare_noise_margin",
    "star_graph",
    "stiff_start",
    "undirected_six",
]


def directed_without_spanning_tree() -> np.ndarray:
    """:func:`directed_six` without the edges 0 → 3 and 1 → 4, plus 3 → 4 kept: agents 3, 4, 5
    then hear only from {3} and {2}; the root components are {0, 1, 2} and {3}, so no directed
    spanning tree exists. Adding the edge 0 → 3 (or 1 → 3) restores one."""
    W = directed_six()
    W[3, 0] = 0.0
    W[4, 1] = 0.0
    return W


def paper_directed(**changes) -> Scenario:
    """Section 5.1: directed graph, protocol (4-1) = unified with μ = 1, k1 = k2 = 1,
    c_i(0) = 1, x_i(0) ~ U[−2, 2], 100 paths."""
    base = Scenario(A=PAPER_A, B=PAPER_B, C=PAPER_C, adjacency=directed_six(),
                    protocol="unified", mu=1.0, k1=1.0, k2=1.0, gamma=0.0, c0=1.0,
                    x0=None, x0_range=(-2.0, 2.0), n_paths=100, T=10.0, dt=1e-3)
    return base.replace(**changes) if changes else base


def paper_undirected(**changes) -> Scenario:
    """Section 5.2: undirected graph, protocol (3-1) with γ = 1, c_i(0) = 1, x_i(0) ~ U[−2, 2]."""
    base = Scenario(A=PAPER_A, B=PAPER_B, C=PAPER_C, adjacency=undirected_six(),
                    protocol="undirected", gamma=1.0, c0=1.0, x0=None, x0_range=(-2.0, 2.0),
                    n_paths=100, T=10.0, dt=1e-3)
    return base.replace(**changes) if changes else base


def paper_gamma_comparison(**changes) -> Scenario:
    """Section 5.2's comparison start: undirected protocol from the fixed x(0) of the paper
    (γ is then varied over :data:`engine.paper.GAMMA_COMPARISON_VALUES`)."""
    base = paper_undirected(x0=GAMMA_COMPARISON_X0, gamma=0.0)
    return base.replace(**changes) if changes else base


def gamma_comparison(scenario: Scenario,
                     gammas=GAMMA_COMPARISON_VALUES) -> list[Scenario]:
    """The same scenario for each γ in ``gammas`` (the paper's Figures 9–10)."""
    return [scenario.replace(gamma=float(g)) for g in gammas]


def stiff_start(**changes) -> Scenario:
    """The paper's model on :func:`directed_six` from the γ-comparison start x(0) =
    :data:`~engine.paper.GAMMA_COMPARISON_X0`, unified protocol with μ = 3: σ_i(0) ~ 10³ makes
    Σ_i(0) = k1(k2 + σ_i/c_i)^μ enormous, a very stiff first few steps (explicit schemes
    overflow). Not a preset: a test case of the schemes (it was ``effect_of_mu`` before the
    teaching presets moved to oscillators)."""
    base = paper_directed(mu=3.0, x0=GAMMA_COMPARISON_X0)
    return base.replace(**changes) if changes else base


# ------------------------------------------------------------------------- teaching cases
#: Teaching agents: harmonic oscillators ẋ₁ = x₂, ẋ₂ = −x₁ + u, eigenvalues ±i. Alone they
#: keep oscillating forever and never agree (nor settle).
TEACHING_A = np.array([[0.0, 1.0], [-1.0, 0.0]])
TEACHING_B = np.array([[0.0], [1.0]])
#: Multiplicative noise on the velocity, as the paper's C acts on its second state.
TEACHING_C = np.array([[0.0, 0.0], [0.0, 0.3]])


def ring_start(n_agents: int = 6, center=(1.5, 0.0), radius: float = 1.0) -> np.ndarray:
    """x_i(0) = center + radius·(cos 2πi/N, sin 2πi/N), shape (N, 2): the agents on a circle.

    A fixed start, so that a claim does not hinge on a lucky draw; the average is ``center``,
    away from 0, so the common motion the agents agree on is a visible oscillation.
    """
    angle = 2.0 * np.pi * np.arange(n_agents) / n_agents
    return np.asarray(center, dtype=float) + radius * np.column_stack([np.cos(angle),
                                                                        np.sin(angle)])


def directed_six_without_edge(source: int = 0, target: int = 3) -> np.ndarray:
    """:func:`directed_six` without the one edge ``source → target`` (W[target, source] = 0).

    Without 0 → 3, agent 3 hears nobody: the root components are {0, 1, 2} and {3} and no
    directed spanning tree exists (agents 4 and 5 hear both sides).
    """
    W = directed_six()
    if W[target, source] == 0:
        raise ValueError(f"directed_six has no edge {source} → {target}")
    W[target, source] = 0.0
    return W


def oscillators(**changes) -> Scenario:
    """Teaching base: six oscillators (:data:`TEACHING_A`, B, C) on :func:`directed_six`,
    unified protocol μ = 1, k1 = k2 = 1, c_i(0) = 1, x(0) = :func:`ring_start`, T = 10,
    dt = 0.01, 100 paths. Theorem 4.1 applies."""
    base = Scenario(A=TEACHING_A, B=TEACHING_B, C=TEACHING_C, adjacency=directed_six(),
                    protocol="unified", mu=1.0, k1=1.0, k2=1.0, gamma=0.0, c0=1.0,
                    x0=ring_start(), T=10.0, dt=1e-2, n_paths=100)
    return base.replace(**changes) if changes else base


def network_matters(**changes) -> Scenario:
    """Teaching: the oscillators on a directed graph WITH a spanning tree (:func:`oscillators`).
    Its variant removes the edge 0 → 3 (:func:`no_spanning_tree`)."""
    base = oscillators()
    return base.replace(**changes) if changes else base


def no_spanning_tree(**changes) -> Scenario:
    """Teaching: :func:`network_matters` without the edge 0 → 3. Agent 3 hears nobody and
    keeps its own phase; the leaders {0, 1, 2} follow theirs; 4 and 5 are pulled both ways.
    Nothing ties the two roots together: no theorem applies and the agents never agree."""
    base = oscillators(adjacency=directed_six_without_edge(0, 3))
    return base.replace(**changes) if changes else base


def consensus_not_stability(**changes) -> Scenario:
    """Teaching: the oscillators on :func:`undirected_six` with the undirected protocol
    (Σ_i = 1, γ = 0). The differences vanish while the common motion, a circle of radius
    about 1.5 around 0, goes on: consensus is agreement, not rest."""
    base = oscillators(adjacency=undirected_six(), protocol="undirected")
    return base.replace(**changes) if changes else base


def gamma_speeds_adaptation(**changes) -> Scenario:
    """Teaching: gains that start too low. Undirected protocol, c_i(0) = 0.01, the agents close
    together (ring of radius 0.1): ċ_i = e^{γt} ξ_iᵀΓξ_i is tiny, so at γ = 0 the gains stay
    near 0.01 for the whole horizon and agreement crawls; e^{γt} lets them catch up."""
    base = oscillators(adjacency=undirected_six(), protocol="undirected", c0=0.01,
                       x0=ring_start(center=(0.15, 0.0), radius=0.1))
    return base.replace(**changes) if changes else base


def effect_of_mu(**changes) -> Scenario:
    """Teaching: :func:`oscillators` with μ = 3 (its variant μ = 1). Σ_i = k1(k2 + σ_i/c_i)^μ
    is large while the errors are large, so μ = 3 hits much harder at the start (control
    effort) and leaves less to the adaptive gains; once σ_i is small, Σ_i → k1 k2^μ = 1 for
    both, and the slow mode of the oscillators sets the pace of agreement for both."""
    base = oscillators(mu=3.0)
    return base.replace(**changes) if changes else base


#: Agents of :func:`noise_too_strong`: a state x₁ that decays on its own (rate 0.5) and that no
#: input reaches, beside a controlled oscillator (x₂, x₃).
NOISY_A = np.array([[-0.5, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
NOISY_B = np.array([[0.0], [0.0], [1.0]])
NOISY_C = np.diag([1.5, 0.0, 0.3])


def noise_too_strong(**changes) -> Scenario:
    """Teaching: noise on a state the input cannot reach. x₁ obeys dx₁ = −0.5 x₁ dt +
    1.5 s x₁ dw whatever the protocol, so E x₁² grows iff 2·(−0.5) + (1.5 s)² > 0, i.e. for
    noise scales s > 2/3 (:func:`sare_noise_margin`). At s = 1 no protocol can stabilize it in
    mean square, the SARE has no solution, and the engine says so (SareError)."""
    base = Scenario(A=NOISY_A, B=NOISY_B, C=NOISY_C, adjacency=undirected_six(),
                    protocol="undirected", gamma=0.0, c0=1.0, x0=None, x0_range=(0.0, 2.0),
                    T=10.0, dt=1e-2, n_paths=100, noise_scale=1.0)
    return base.replace(**changes) if changes else base


# ------------------------------------------------------------------------- the noise margin
def _solvable(scenario: Scenario, scale: float) -> bool:
    try:
        solve_sare(scenario.A, scenario.B, scale * scenario.C)
    except SareError:
        return False
    return True


def sare_noise_margin(scenario: Scenario, *, upper: float = 100.0,
                      rtol: float = 1e-3) -> float:
    """The largest noise scale for which the SARE of ``scenario`` has a solution.

    Bisection on s ∈ [0, ``upper``] with :func:`engine.solve_sare` on (A, B, s·C): the SARE
    AᵀP + PA − PBBᵀP + s²CᵀPC + I = 0 has its stabilizing solution for s below the returned
    value and none above (to the relative tolerance ``rtol``). Compare it with
    ``scenario.noise_scale``.

    Returns
    -------
    float
        The margin s*; ``math.inf`` when the SARE still solves at ``upper``; 0.0 when it fails
        already without noise ((A, B) not stabilizable).
    """
    if not (upper > 0 and math.isfinite(upper)):
        raise ValueError(f"`upper` must be a finite number > 0, found {upper!r}")
    if not (0 < rtol < 1):
        raise ValueError(f"`rtol` must be in (0, 1), found {rtol!r}")
    if not _solvable(scenario, 0.0):
        return 0.0
    if _solvable(scenario, upper):
        return math.inf
    lo, hi = 0.0, float(upper)
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if _solvable(scenario, mid):
            lo = mid
        else:
            hi = mid
    return lo


def lambda_max_by_noise_scale(scenario: Scenario, scales) -> np.ndarray:
    """λmax(P) of the SARE solution for each noise scale in ``scales`` (NaN where none exists).

    P grows without bound as s approaches :func:`sare_noise_margin`: a curve of how the
    margin shrinks, for the noise-too-strong lesson. Shape (len(scales),).
    """
    scales = np.asarray(scales, dtype=float).ravel()
    out = np.full(scales.shape, np.nan)
    for k, s in enumerate(scales):
        try:
            P = solve_sare(scenario.A, scenario.B, s * scenario.C).P
        except SareError:
            continue
        out[k] = float(np.linalg.eigvalsh(P)[-1])
    return out


# ------------------------------------------------------------------------- the registry
def _frozen(changes: Mapping[str, Any]) -> Mapping[str, Any]:
    """A read-only copy of scenario changes (arrays copied and made read-only)."""
    out = {}
    for name, value in changes.items():
        if isinstance(value, np.ndarray):
            value = value.copy()
            value.setflags(write=False)
        out[name] = value
    return MappingProxyType(out)


@dataclass(frozen=True, eq=False)
class Preset:
    """A named scenario factory with a one-line explanation and the claim it teaches.

    Attributes
    ----------
    name, label, explanation : str
        Key, button label and one line of explanation.
    build : callable
        ``build(**changes)`` returns the scenario (with the changes applied).
    claim : str
        One sentence about the engine's numbers, checked by
        ``tests/engine/test_preset_claims.py``.
    compare_gammas : str or None
        γ values for the comparison pane ("0, 0.5, 1"), when the lesson is about γ.
    variant : mapping or None
        Scenario fields to change for the contrasting run the claim speaks of (e.g. the
        graph without one edge, μ = 1 beside μ = 3); :meth:`build_variant` applies them.
    variant_label : str
        A short name of that variant ("without the edge 0 → 3").
    """

    name: str
    label: str
    explanation: str
    build: Callable[..., Scenario]
    claim: str = ""
    compare_gammas: str | None = None
    variant: Mapping[str, Any] | None = None
    variant_label: str = ""

    def __post_init__(self) -> None:
        if self.variant is not None:
            object.__setattr__(self, "variant", _frozen(self.variant))

    @property
    def key(self) -> str:
        """The preset's key in :data:`PRESETS` and :func:`load_presets` (its ``name``)."""
        return self.name

    def build_variant(self) -> Scenario | None:
        """The preset's scenario with :attr:`variant` applied (None without a variant)."""
        if self.variant is None:
            return None
        return self.build().replace(**self.variant)

    @classmethod
    def from_spec(cls, spec: Any) -> Preset:
        """A preset from its JSON form, built once here so that a bad one fails now::

            {"key": "...", "label": "Teaching: ...", "explanation": "one line",
             "claim": "one sentence the engine's numbers bear out",
             "base": "paper_directed", "changes": {"dt": 0.01},  # or "scenario": {to_dict()}
             "compare_gammas": "0, 0.5, 1",                      # optional
             "variant": {"scheme": "implicit"},                  # optional: the contrasting run
             "variant_label": "implicit scheme"}                 # optional

        Raises KeyError (an unknown base), TypeError or ValueError (a malformed field, or a
        scenario that does not validate: a ScenarioError).
        """
        if not isinstance(spec, dict):
            raise TypeError(f"must be a JSON object, found {type(spec).__name__}")
        if "scenario" in spec:
            data = spec["scenario"]

            def build(**more):
                scenario = Scenario.from_dict(data)
                return scenario.replace(**more) if more else scenario
        else:
            base = PRESETS[spec["base"]].build
            changes = dict(spec.get("changes", {}))

            def build(**more):
                return base(**{**changes, **more})
        variant = spec.get("variant")
        if variant is not None and not isinstance(variant, dict):
            raise TypeError(f"`variant` must be an object of scenario fields, "
                            f"found {variant!r:.60}")
        gammas = spec.get("compare_gammas")
        preset = cls(_text(spec, "key"), _text(spec, "label"), _text(spec, "explanation"),
                     build, claim=_text(spec, "claim", ""),
                     compare_gammas=None if gammas is None else str(gammas),
                     variant=variant, variant_label=_text(spec, "variant_label", ""))
        preset.build()
        preset.build_variant()
        return preset


def _text(spec: dict, name: str, default: str | None = None) -> str:
    value = spec.get(name, default)
    if not isinstance(value, str):
        raise TypeError(f"`{name}` must be a string, found {value!r:.60}")
    return value


def load_presets(directory: Path | None = None) -> dict[str, Preset]:
    """:data:`PRESETS`, then the JSON presets (:meth:`Preset.from_spec`) in ``directory``
    sorted by file name; a file that does not load is skipped with a log message, never
    half-loaded."""
    presets = dict(PRESETS)
    paths = sorted(directory.glob("*.json")) if directory is not None and directory.is_dir() \
        else []
    for path in paths:
        try:
            p = Preset.from_spec(json.loads(path.read_text()))
        except (OSError, KeyError, TypeError, ValueError) as exc:
            log.warning("preset %s skipped: %s", path.name, exc)
            continue
        presets[p.name] = p
    return presets


PRESETS: dict[str, Preset] = {p.name: p for p in [
    Preset("paper_directed", "Paper §5: directed",
           "Directed 6-node graph with a spanning tree, unified protocol μ = 1 (Theorem 4.1).",
           paper_directed,
           claim="E|ϑ|² falls by more than 10⁴ over T = 10 at the fitted rate 1.00, twice the "
                 "decay rate 0.5 of the agents' own slowest mode: in the paper's example A is "
                 "stable, so agreement is just stability."),
    Preset("paper_undirected", "Paper §5: undirected, γ = 1",
           "Connected undirected graph, Σ_i = 1, γ = 1 as printed in the paper.",
           paper_undirected,
           claim="E|ϑ|² falls by more than 10⁴ over T = 10, at the fitted rate 1.00 of the "
                 "agents' own slowest mode, as on the directed graph."),
    Preset("paper_gamma_comparison", "Paper: γ comparison",
           "The paper's fixed x(0); compare γ = 0, 0.5, 1 in the comparison pane.",
           paper_gamma_comparison,
           claim="γ does not help in the paper's example: the fitted rates of E|ϑ|² at "
                 "γ = 0, 0.5, 1 agree to 0.01 %, all set by the agents' own slow mode.",
           compare_gammas=", ".join(f"{g:g}" for g in GAMMA_COMPARISON_VALUES)),
    Preset("network_matters", "Teaching: the network matters",
           "Six oscillators on a directed graph with a spanning tree agree; delete the edge "
           "0 → 3 and they do not.",
           network_matters,
           claim="With a spanning tree E|ϑ|² falls by more than 100× over the horizon; "
                 "without the edge 0 → 3 (no spanning tree) it never falls below 10 % of its "
                 "start.",
           variant={"adjacency": directed_six_without_edge(0, 3)},
           variant_label="without the edge 0 → 3"),
    Preset("no_spanning_tree", "Teaching: no spanning tree",
           "Agent 3 hears nobody: two roots, no theorem applies, no consensus.",
           no_spanning_tree,
           claim="Without a spanning tree E|ϑ|² never falls below 10 % of its start; put the "
                 "edge 0 → 3 back and it falls by more than 100×.",
           variant={"adjacency": directed_six()},
           variant_label="with the edge 0 → 3"),
    Preset("consensus_not_stability", "Teaching: consensus is not stability",
           "Oscillators agree on a common motion that never stops: differences vanish, "
           "states do not.",
           consensus_not_stability,
           claim="E|ϑ|² falls by more than 10⁴ while the agents keep oscillating: at T their "
                 "RMS distance from 0 is still over half of its start and x₁ changes sign "
                 "in the last period.",
           variant={"protocol": "none"},
           variant_label="no control"),
    Preset("gamma_speeds_adaptation", "Teaching: γ speeds up adaptation",
           "Gains that start too low (c_i(0) = 0.01) catch up sooner with e^{γt}: compare "
           "γ = 0, 0.5, 1.",
           gamma_speeds_adaptation,
           claim="E|ϑ|²(T) at γ = 1 is more than 10× below γ = 0, because the gains, "
                 "starting at 0.01, grow many times more with e^{γt}.",
           compare_gammas="0, 0.5, 1"),
    Preset("effect_of_mu", "Teaching: the effect of μ",
           "μ = 3 against μ = 1: Σ_i is far larger while the errors are large.",
           effect_of_mu,
           claim="μ = 3 starts with more than 100× the control effort of μ = 1 and its gains "
                 "c_i adapt less than half as much, yet it ends no closer to agreement: "
                 "E|ϑ|²(T) is higher than with μ = 1.",
           variant={"mu": 1.0}, variant_label="μ = 1"),
    Preset("noise_too_strong", "Teaching: noise too strong",
           "Noise on a state no input reaches: above the noise scale 2/3 the SARE has no "
           "solution.",
           noise_too_strong,
           claim="The SARE has no solution at noise scale 1 because the largest noise scale "
                 "for which it has one is 2/3 (= √(2·0.5)/1.5).",
           variant={"noise_scale": 0.6}, variant_label="noise scale 0.6"),
]}

#: Graph generators by name, each a function of the number of agents (seeded where random).
GRAPHS: dict[str, Callable[[int], np.ndarray]] = {
    "paper directed (6)": lambda n=6: directed_six(),
    "paper undirected (6)": lambda n=6: undirected_six(),
    "ring": lambda n: ring_graph(n),
    "directed ring": lambda n: ring_graph(n, directed=True),
    "line": lambda n: line_graph(n),
    "directed line": lambda n: line_graph(n, directed=True),
    "star": lambda n: star_graph(n),
    "complete": lambda n: complete_graph(n),
    "random": lambda n: random_graph(n, p=min(1.0, 4.0 / max(n - 1, 1)), seed=1),
}
