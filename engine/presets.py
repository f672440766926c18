"""Preset graphs and scenarios: the paper's Section 5 experiments and a few teaching cases.

The paper's graph figures are missing, so :func:`directed_six` and :func:`undirected_six` are
ours (see :mod:`engine.paper`). Every preset is a function returning a fresh, validated
:class:`~engine.Scenario`; :data:`PRESETS` lists them by name with a one-line explanation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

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
from .scenario import Scenario

__all__ = [
    "GRAPHS",
    "PRESETS",
    "Preset",
    "complete_graph",
    "directed_six",
    "directed_without_spanning_tree",
    "gamma_comparison",
    "line_graph",
    "paper_directed",
    "paper_gamma_comparison",
    "paper_undirected",
    "random_graph",
    "ring_graph",
    "ring_with_chords",
    "star_graph",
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


def effect_of_mu(**changes) -> Scenario:
    """Teaching: unified protocol with μ = 3 from the γ-comparison start on the directed
    graph. Σ_i(0) = k1(k2 + σ_i/c_i)^μ is huge at first (σ_i ~ 10³), so the gain acts hard and
    fast while the errors are large, then relaxes to k1 k2^μ."""
    base = paper_directed(mu=3.0, x0=GAMMA_COMPARISON_X0)
    return base.replace(**changes) if changes else base


def no_spanning_tree(**changes) -> Scenario:
    """Teaching: a directed graph without a spanning tree. Two groups listen to different
    roots, nothing ties them together: no theorem applies and consensus fails."""
    base = paper_directed(adjacency=directed_without_spanning_tree())
    return base.replace(**changes) if changes else base


def noise_too_strong(**changes) -> Scenario:
    """Teaching: noise on a state the input cannot reach. With A = diag(−0.5, −20) the first
    state is uncontrollable and C11 = 1.5 gives 2·(−0.5) + 1.5² > 0: no protocol can stabilize
    it in mean square, the SARE has no solution, and the engine says so (SareError)."""
    base = paper_undirected(A=np.diag([-0.5, -20.0]), C=np.diag([1.5, 6.5]))
    return base.replace(**changes) if changes else base


@dataclass(frozen=True)
class Preset:
    """A named scenario factory with a one-line explanation."""

    name: str
    label: str
    explanation: str
    build: Callable[..., Scenario]


PRESETS: dict[str, Preset] = {p.name: p for p in [
    Preset("paper_directed", "Paper §5: directed",
           "Directed 6-node graph with a spanning tree, unified protocol μ = 1 (Theorem 4.1).",
           paper_directed),
    Preset("paper_undirected", "Paper §5: undirected, γ = 1",
           "Connected undirected graph, Σ_i = 1, γ = 1 as printed in the paper.",
           paper_undirected),
    Preset("paper_gamma_comparison", "Paper: γ comparison",
           "The paper's fixed x(0); compare γ = 0, 0.5, 1 in the comparison pane.",
           paper_gamma_comparison),
    Preset("effect_of_mu", "Teaching: the effect of μ",
           "μ = 3 makes Σ_i enormous while errors are large: fast, stiff start.",
           effect_of_mu),
    Preset("no_spanning_tree", "Teaching: no spanning tree",
           "Two groups listen to different roots: no theorem applies, no consensus.",
           no_spanning_tree),
    Preset("noise_too_strong", "Teaching: noise too strong",
           "Noise on a state no input reaches: the SARE has no solution.",
           noise_too_strong),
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
