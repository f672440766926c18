"""Engine of the adaptive-consensus explorer: pure computation, no plotting.

Public API (see docs/ARCHITECTURE.md)::

    import engine
    scenario = engine.Scenario(protocol="undirected", gamma=1.0,
                               adjacency=engine.presets.undirected_six())
    result = engine.simulate(scenario)              # or engine.simulate_iter(scenario)
    report = engine.check_theorems(scenario)
"""

from . import graphs, paper, presets
from .errors import EngineError, GraphError, SareError, ScenarioError
from .graphs import GraphAnalysis, analyze_graph, laplacian
from .protocols import PROTOCOLS, ProtocolGains
from .result import QUANTILE_LEVELS, Result
from .riccati import SareSolution, is_mean_square_stable, sare_residual, solve_sare
from .scenario import NOISE_MODELS, Scenario
from .schemes import DEFAULT_SCHEME, SCHEMES
from .simulate import brownian_increments, protocol_gains, simulate, simulate_iter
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
    "EngineError",
    "GraphError",
    "ProtocolGains",
    "Result",
    "SareError",
    "SareSolution",
    "Scenario",
    "ScenarioError",
    "brownian_increments",
    "is_mean_square_stable",
    "protocol_gains",
    "sare_residual",
    "simulate",
    "simulate_iter",
    "solve_sare",
]
