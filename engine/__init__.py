"""Engine of the adaptive-consensus explorer: pure computation, no plotting.

Public API (see docs/ARCHITECTURE.md)::

    import engine
    scenario = engine.Scenario(protocol="undirected", gamma=1.0,
                               adjacency=engine.presets.undirected_six())
    result = engine.simulate(scenario)              # or engine.simulate_iter(scenario)
    report = engine.check_theorems(scenario)
"""

from .errors import EngineError, GraphError, SareError, ScenarioError
from .protocols import PROTOCOLS, ProtocolGains
from .result import QUANTILE_LEVELS, Result
from .riccati import SareSolution, is_mean_square_stable, sare_residual, solve_sare
from .scenario import NOISE_MODELS, Scenario
from .schemes import DEFAULT_SCHEME, SCHEMES
from .simulate import brownian_increments, protocol_gains, simulate, simulate_iter

__all__ = [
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
