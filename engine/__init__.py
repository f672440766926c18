"""Engine of the adaptive-consensus explorer: pure computation, no plotting.

Public API (see docs/ARCHITECTURE.md)::

    import engine
    scenario = engine.Scenario(protocol="undirected", gamma=1.0,
                               adjacency=engine.presets.undirected_six())
    result = engine.simulate(scenario)              # or engine.simulate_iter(scenario)
    report = engine.check_theorems(scenario)
"""

from . import _numba_cache  # noqa: F401  # isort: skip  (first: numba needs a cache dir)
from . import graphs, paper, presets
from ._checks import StepCheck, check_step, check_work
from ._gains import protocol_gains
from ._moments import exact_second_moment
from ._simulate import (
    CancelToken,
    brownian_increments,
    check_budget,
    simulate,
    simulate_iter,
    work,
)
from ._sweep import (
    AGREE_FALL,
    DEFAULT_METRIC,
    DEFAULT_TOLERANCE,
    derive_seeds,
    local_cluster,
    sweep,
    worker_count,
)
from ._sweep_store import THEOREM_KEYS, read_table
from ._tails import TailReport, analyze_tails, tail_warnings
from ._validate import validate_weights
from ._warm import WarmReport, warm
from .errors import (
    BudgetError,
    EngineError,
    GraphError,
    SareError,
    SareInputError,
    ScenarioError,
)
from .graphs import GraphAnalysis, analyze_graph, laplacian
from .protocols import PROTOCOLS, ProtocolGains
from .result import QUANTILE_LEVELS, Result
from .riccati import SareSolution, is_mean_square_stable, sare_residual, solve_sare
from .scenario import NOISE_MODELS, Scenario
from .schemes import DEFAULT_SCHEME, SCHEMES
from .theory import (
    Condition,
    RateFit,
    TheoremCheck,
    TheoremReport,
    check_theorems,
    fit_rate,
    ms_bound,
)

__all__ = [
    "Condition",
    "GraphAnalysis",
    "RateFit",
    "TheoremCheck",
    "TheoremReport",
    "analyze_graph",
    "check_theorems",
    "fit_rate",
    "graphs",
    "laplacian",
    "ms_bound",
    "paper",
    "presets",
    "DEFAULT_SCHEME",
    "NOISE_MODELS",
    "PROTOCOLS",
    "QUANTILE_LEVELS",
    "SCHEMES",
    "BudgetError",
    "CancelToken",
    "EngineError",
    "GraphError",
    "ProtocolGains",
    "Result",
    "SareError",
    "SareInputError",
    "SareSolution",
    "Scenario",
    "ScenarioError",
    "StepCheck",
    "brownian_increments",
    "check_step",
    "exact_second_moment",
    "check_budget",
    "is_mean_square_stable",
    "protocol_gains",
    "sare_residual",
    "validate_weights",
    "simulate",
    "simulate_iter",
    "solve_sare",
    "sweep",
    "work",
    # the sweep's metric, tolerance and theorem keys, its seeds, cluster and stored table
    "AGREE_FALL",
    "DEFAULT_METRIC",
    "DEFAULT_TOLERANCE",
    "THEOREM_KEYS",
    "derive_seeds",
    "local_cluster",
    "read_table",
    "worker_count",
    # the dt check's work, and the one warm-up (the CLI's and the server's)
    "check_work",
    "WarmReport",
    "warm",
    "TailReport",
    "analyze_tails",
    "tail_warnings",
]
