"""Numba kernels of the engine: plain arrays (and NamedTuple bundles of them) in and out, no
validation; the scenario validates and :mod:`engine._prepare` prepares every array.

* :mod:`.codes` the protocol, scheme and noise codes (their only definition) and constants;
* :mod:`.bundles` the typed argument bundles of the integrator;
* :mod:`.rng` per-path random streams and normals; :mod:`.drift` the closed-loop drift;
* :mod:`.steps` one step of each scheme; :mod:`.record` a block's per-record outputs;
* :mod:`.batch` the integrator's loop, :func:`simulate_batch`;
* :mod:`.passes` histograms, quantiles, group sums, sums of cubes and top values over
  recorded traces.

Conventions (all float64 unless stated): ``x`` (N, n) agent states, ``c`` (N,) adaptive gains;
the graph in CSR form of the weight matrix W with row sums ``degree``,
ξ_i = degree_i x_i − Σ_j W_ij x_j. The engine calls the kernels through this package's
attributes (benchmarks/sections.py wraps them to time the stages).
"""

from .batch import simulate_batch
from .bundles import Graph, Law, Model, Outputs, Run
from .codes import DIVERGENCE_BOUND
from .passes import (
                     ORDER_MASK,
                     accumulate_groups,
                     accumulate_log_histogram,
                     accumulate_window_histogram,
                     block_third_moments,
                     histogram_quantiles,
                     merge_top_values,
                     window_quantiles,
)
from .rng import brownian_normals, seed_path_state

__all__ = ["DIVERGENCE_BOUND", "ORDER_MASK", "Graph", "Law", "Model", "Outputs", "Run",
           "accumulate_groups", "accumulate_log_histogram", "accumulate_window_histogram",
           "block_third_moments", "brownian_normals", "histogram_quantiles", "merge_top_values",
           "seed_path_state", "simulate_batch", "window_quantiles"]
