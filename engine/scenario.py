"""`Scenario`: a validated, immutable description of one simulation run.

Validation follows ``scipy.integrate.solve_ivp``'s habit: every field is checked up front, in a
fixed order, and a bad value raises :class:`~engine.errors.ScenarioError` whose ``field`` names
it and whose message says what was expected and what was found.
"""

from __future__ import annotations

import dataclasses
import json
import math
import weakref
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import _validate, paper
from .errors import ScenarioError
from .protocols import PROTOCOLS
from .schemes import DEFAULT_SCHEME, IMPLICIT_MAX_SYSTEM, LARGE_NETWORK_SCHEME, SCHEMES

NOISE_MODELS = ("common", "independent")
MAX_STATE_DIM = 20
#: Input dimension m allowed (B is n×m, K is m×n).
MAX_INPUT_DIM = 20
#: Agents N allowed (a vector over the agents is then at most 8 MB).
MAX_AGENTS = 1_000_000
#: Stored weights (nonzeros) of a sparse adjacency.
MAX_EDGES = 50_000_000
#: Records of a run (``n_steps // record_every + 1``).
MAX_RECORDS = 100_000
#: Doubles a run keeps per record summed over records (means, bands, sample paths): 2 GB.
MAX_RECORDED_FLOATS = 250_000_000
#: Longest scenario JSON accepted (a dense 1,000-agent graph is about 4 MB of text).
MAX_JSON_CHARS = 20_000_000
_INT_LIMIT = 2**63 - 1


def _as_float_array(name: str, value: Any) -> np.ndarray:
    return _validate.as_float_array(name, value)


def _matrix(name: str, value: Any, *, ndim: int = 2) -> np.ndarray:
    arr = _validate.array(name, value, ndim=ndim)
    arr.setflags(write=False)
    return arr


def _number(name: str, value: Any, *, low: float | None = None, high: float | None = None,
            low_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ScenarioError(name, f"must be a number, found {_short(value)}")
    try:
        v = float(value)
    except OverflowError as exc:
        raise ScenarioError(name, "is too large for a float (above 1e308)") from exc
    if not math.isfinite(v):
        raise ScenarioError(name, f"must be finite, found {v}")
    if low is not None and (v <= low if low_open else v < low):
        raise ScenarioError(name, f"must be {'>' if low_open else '≥'} {low:g}, found {v:g}")
    if high is not None and v > high:
        raise ScenarioError(name, f"must be ≤ {high:g}, found {v:g}")
    return v


def _integer(name: str, value: Any, *, low: int, high: int = _INT_LIMIT) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ScenarioError(name, f"must be an integer, found {_short(value)}")
    v = int(value)
    if v < low or v > high:
        raise ScenarioError(name, f"must be between {low} and {high}, found {_short(v)}")
    return v


_short = _validate.short


def _choice(name: str, value: Any, options) -> str:
    if value not in options:
        raise ScenarioError(name, f"must be one of {', '.join(map(repr, options))}; "
                                  f"found {value!r:.80}")
    return str(value)


def _symmetric(name: str, value: Any, n: int, definiteness: str, *, strict: bool) -> np.ndarray:
    """An n×n symmetric matrix, positive definite (``strict``) or semidefinite."""
    M = _validate.square_matrix(name, value, n)
    M.setflags(write=False)
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-12):
        raise ScenarioError(name, "must be symmetric")
    smallest = np.linalg.eigvalsh(M)[0]
    if (smallest <= 0) if strict else (smallest < -1e-12 * max(1.0, np.abs(M).max())):
        raise ScenarioError(name, f"must be {definiteness}; its smallest eigenvalue is "
                                  f"{smallest:.3g}")
    return M


#: Dense adjacencies this module validated (and made read-only), by id: ``Scenario.replace``
#: hands the same array on, and a slider move should not re-check N² weights.
_CHECKED_ADJACENCY: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


def _adjacency(value: Any) -> np.ndarray | sp.csr_array:
    """Validate W (dense or scipy sparse): square, finite, ≥ 0, zero diagonal."""
    if (isinstance(value, np.ndarray) and not value.flags.writeable
            and _CHECKED_ADJACENCY.get(id(value)) is value):
        return value  # validated here before and still read-only, so unchanged
    if sp.issparse(value):
        _check_graph_size(tuple(value.shape), int(value.nnz))  # before any copy is made
    W = _validate.weights("adjacency", value)
    if sp.issparse(W):
        for part in (W.data, W.indices, W.indptr):
            part.setflags(write=False)
        return W
    _check_graph_size(W.shape, 0)
    W.setflags(write=False)
    _CHECKED_ADJACENCY[id(W)] = W
    return W


def _adjacency_to_json(W) -> Any:
    if sp.issparse(W):
        coo = sp.coo_array(W)
        return {"format": "coo", "shape": list(coo.shape), "row": coo.row.tolist(),
                "col": coo.col.tolist(), "data": coo.data.tolist()}
    return W.tolist()


def _check_graph_size(shape: tuple, nnz: int) -> None:
    if len(shape) == 2 and shape[0] > MAX_AGENTS:
        raise ScenarioError("adjacency", f"has {shape[0]:,} agents, above the limit of "
                                         f"{MAX_AGENTS:,}")
    if nnz > MAX_EDGES:
        raise ScenarioError("adjacency", f"has {nnz:,} stored weights, above the limit of "
                                         f"{MAX_EDGES:,}")


_COO_KEYS = ("format", "shape", "row", "col", "data")


def _coo_part(name: str, value: Any, n: int | None) -> np.ndarray:
    """``row``/``col`` (indices below ``n``) or ``data`` (``n`` None) of a COO adjacency."""
    where = f"sparse form's '{name}'"
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise ScenarioError("adjacency", f"{where} must be a list, found {_short(value)}")
    if len(value) > MAX_EDGES:
        raise ScenarioError("adjacency", f"has {len(value):,} stored weights, above the limit "
                                         f"of {MAX_EDGES:,}")
    arr = _as_float_array("adjacency", value)
    if arr.ndim != 1:
        raise ScenarioError("adjacency", f"{where} must be a flat list of numbers, found "
                                         f"shape {arr.shape}")
    if n is None:
        return arr
    bad = ~np.isfinite(arr) | (arr != np.round(arr)) | (arr < 0) | (arr >= n)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ScenarioError("adjacency", f"{where} must hold integer indices 0 … {n - 1}, "
                                         f"found {arr[k]:g} at position {k}")
    return arr.astype(np.int64)


def _adjacency_from_json(value: Any) -> Any:
    """A dense nested list as it is, or the sparse form ``{'format': 'coo', 'shape': [N, N],
    'row', 'col', 'data'}`` checked part by part (sizes first) and built as CSR."""
    if not isinstance(value, dict):
        return value
    form = "sparse form must be {'format': 'coo', 'shape': [N, N], 'row', 'col', 'data'}"
    missing = [k for k in _COO_KEYS if k not in value]
    extra = sorted(str(k) for k in value if k not in _COO_KEYS)
    if missing or extra:
        what = f"missing {missing[0]!r}" if missing else f"unknown key {extra[0][:40]!r}"
        raise ScenarioError("adjacency", f"{form}: {what}")
    if value["format"] != "coo":
        raise ScenarioError("adjacency", f"{form}: 'format' is {_short(value['format'])}")
    shape = value["shape"]
    if not isinstance(shape, (list, tuple)) or len(shape) != 2:
        raise ScenarioError("adjacency", f"{form}: 'shape' must be [N, N], found "
                                         f"{_short(shape)}")
    try:
        rows, cols = (_integer("adjacency", k, low=1, high=MAX_AGENTS) for k in shape)
    except ScenarioError as exc:
        raise ScenarioError("adjacency", f"sparse form's 'shape' [N, N]: N {exc.reason}") \
            from None
    if rows != cols:
        raise ScenarioError("adjacency", f"must be a square N×N matrix, found shape "
                                         f"({rows}, {cols})")
    lengths = {len(value[k]) if isinstance(value[k], (list, tuple)) else -1
               for k in ("row", "col", "data")}
    if len(lengths) > 1:
        raise ScenarioError("adjacency", f"{form}: 'row', 'col' and 'data' must have the same "
                                         "length")
    row = _coo_part("row", value["row"], rows)
    col = _coo_part("col", value["col"], cols)
    data = _coo_part("data", value["data"], None)
    return sp.csr_array((data, (row, col)), shape=(rows, cols))


_ARRAY_FIELDS = ("A", "B", "C", "c0", "x0", "K", "Gamma", "P")


@dataclass(frozen=True, eq=False)
class Scenario:
    """One run: agents dx_i = (A x_i + B u_i) dt + noise_scale·C x_i dw, protocol, graph, grid.

    Parameters (all keyword; see docs/ARCHITECTURE.md for the table)
    ----------
    A : (n, n), B : (n, m), C : (n, n)
        Agent dynamics; ``noise_scale`` multiplies C.
    adjacency : (N, N) array or scipy sparse
        Weights W, W[i, j] > 0 when agent i receives from agent j.
    protocol : {"unified", "remark", "undirected", "none"}
    gamma, mu, k1, k2 : float
        ċ_i = e^{γt} ξ_iᵀΓξ_i and Σ_i = k1 (k2 + σ_i/c_i)^μ (unified) or k1 (k2 + σ_i)^μ.
    c0 : float or (N,)
        Initial adaptive gains c_i(0) > 0.
    x0 : (N, n) or (N·n,) or None
        Initial states; None draws them uniformly from ``x0_range`` with ``seed``.
    T, dt : float
        Horizon and step (T is rounded to a whole number of steps).
    n_paths, seed : int
        Monte Carlo paths; path p's noise depends only on (seed, p).
    scheme : {"euler", "milstein", "tamed", "implicit"}
    record_every : int or None
        Record every k-th step; None picks about 500 records (fewer for very large N).
    noise : {"common", "independent"}
        One Brownian motion for all agents (the paper), or one per agent (beyond the paper).
    K, Gamma, P : arrays or None
        Overrides of K = −BᵀP (m, n), Γ = PBBᵀP (n, n) and the SARE solution P (n, n).
    n_sample_paths : int
        Number of full sample paths kept in the result (paths 0 … S−1).
    """

    A: Any = field(default_factory=lambda: paper.PAPER_A.copy())
    B: Any = field(default_factory=lambda: paper.PAPER_B.copy())
    C: Any = field(default_factory=lambda: paper.PAPER_C.copy())
    adjacency: Any = field(default_factory=paper.directed_six)
    protocol: str = "unified"
    gamma: float = 0.0
    mu: float = 1.0
    k1: float = 1.0
    k2: float = 1.0
    c0: Any = 1.0
    x0: Any = None
    x0_range: tuple[float, float] = (-2.0, 2.0)
    T: float = 10.0
    dt: float = 1e-3
    n_paths: int = 100
    seed: int = 0
    scheme: str = DEFAULT_SCHEME
    record_every: int | None = None
    noise: str = "common"
    noise_scale: float = 1.0
    K: Any = None
    Gamma: Any = None
    P: Any = None
    n_sample_paths: int = 3

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        B = _as_float_array("B", self.B)
        A, B, C = _validate.system(self.A, B.reshape(-1, 1) if B.ndim == 1 else B, self.C)
        for M in (A, B, C):
            M.setflags(write=False)
        n = A.shape[0]
        if n > MAX_STATE_DIM:
            raise ScenarioError("A", f"state dimension n must be ≤ {MAX_STATE_DIM}, found {n}")
        if B.shape[1] > MAX_INPUT_DIM:
            raise ScenarioError("B", f"input dimension m must be ≤ {MAX_INPUT_DIM}, found "
                                     f"{B.shape[1]}")
        set_(self, "A", A)
        set_(self, "B", B)
        set_(self, "C", C)
        W = _adjacency(self.adjacency)
        set_(self, "adjacency", W)
        N = W.shape[0]
        m = B.shape[1]
        set_(self, "protocol", _choice("protocol", self.protocol, tuple(PROTOCOLS)))
        set_(self, "scheme", _choice("scheme", self.scheme, tuple(SCHEMES)))
        set_(self, "noise", _choice("noise", self.noise, NOISE_MODELS))
        set_(self, "gamma", _number("gamma", self.gamma, low=0.0, high=50.0))
        set_(self, "mu", _number("mu", self.mu, low=1.0, high=20.0))
        set_(self, "k1", _number("k1", self.k1, low=0.0, low_open=True))
        set_(self, "k2", _number("k2", self.k2, low=0.0, low_open=True))
        try:
            scalar_c0 = np.ndim(self.c0) == 0
        except ValueError:  # a ragged nested list: refused as an array below
            scalar_c0 = False
        if scalar_c0:
            c0 = np.full(N, _number("c0", self.c0, low=0.0, low_open=True))
        else:
            c0 = _matrix("c0", self.c0, ndim=1).copy()
            if c0.shape != (N,):
                raise ScenarioError("c0", f"must be a scalar or have one entry per agent "
                                          f"({N}), found shape {c0.shape}")
            if np.any(c0 <= 0):
                raise ScenarioError("c0", f"every c_i(0) must be > 0, found {c0.min():g}")
        c0.setflags(write=False)
        set_(self, "c0", c0)
        if self.x0 is not None:
            x0 = _as_float_array("x0", self.x0)
            if x0.ndim == 1 and x0.size == N * n:
                x0 = x0.reshape(N, n)
            x0 = _matrix("x0", x0)
            if x0.shape != (N, n):
                raise ScenarioError("x0", f"must have shape (N, n) = ({N}, {n}) or N·n = "
                                          f"{N * n} entries, found {np.shape(self.x0)}")
            set_(self, "x0", x0)
        try:
            lo, hi = (float(v) for v in self.x0_range)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ScenarioError("x0_range", f"must be a pair (low, high), found "
                                            f"{self.x0_range!r:.80}") from exc
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ScenarioError("x0_range", f"must be finite with low < high, found "
                                            f"({lo:g}, {hi:g})")
        set_(self, "x0_range", (lo, hi))
        T = _number("T", self.T, low=0.0, low_open=True)
        dt = _number("dt", self.dt, low=0.0, low_open=True)
        if dt > T:
            raise ScenarioError("dt", f"must be ≤ T ({T:g}), found {dt:g}")
        if T / dt > 1e8:
            raise ScenarioError("dt", f"T/dt = {T / dt:.3g} steps exceeds the limit of 1e8")
        set_(self, "T", T)
        set_(self, "dt", dt)
        set_(self, "n_paths", _integer("n_paths", self.n_paths, low=1, high=10_000_000))
        set_(self, "seed", _integer("seed", self.seed, low=0))
        if self.record_every is not None:
            set_(self, "record_every", _integer("record_every", self.record_every, low=1,
                                                high=self.n_steps))
        set_(self, "n_sample_paths", _integer("n_sample_paths", self.n_sample_paths, low=0,
                                              high=50))
        self._check_recording()
        set_(self, "noise_scale", _number("noise_scale", self.noise_scale, low=0.0,
                                          high=1e6))
        if self.P is not None:
            set_(self, "P", _symmetric("P", self.P, n, "positive definite", strict=True))
        if self.K is not None:
            K = _matrix("K", self.K)
            if K.shape != (m, n):
                raise ScenarioError("K", f"must have shape (m, n) = ({m}, {n}), found "
                                         f"{K.shape}")
            set_(self, "K", K)
        if self.Gamma is not None:
            set_(self, "Gamma", _symmetric("Gamma", self.Gamma, n, "positive semidefinite "
                                           "(else c_i can decrease through zero)",
                                           strict=False))
        set_(self, "n_sample_paths", _integer("n_sample_paths", self.n_sample_paths, low=0,
                                              high=50))
        if self.scheme == "implicit" and N * m > IMPLICIT_MAX_SYSTEM:
            raise ScenarioError("scheme", f"'implicit' solves an (N·m)×(N·m) system each step "
                                          f"and allows N·m ≤ {IMPLICIT_MAX_SYSTEM}; here "
                                          f"N·m = {N * m}. Use '{LARGE_NETWORK_SCHEME}' "
                                          f"(explicit, tamed per agent) for large networks.")

    def _check_recording(self) -> None:
        """Refuse a recording whose arrays would exceed :data:`MAX_RECORDS` records or
        :data:`MAX_RECORDED_FLOATS` doubles, before the run allocates them."""
        from ._simulate import (
            EXACT_QUANTILE_MAX_PATHS,
            FINE_BINS,
            LANE_CHOICES,
            MAX_BANDED_AGENTS,
            N_BINS,
            QUANTILE_PILOT_PATHS,
            recording_step,
        )

        every = recording_step(self)
        records = self.n_steps // every + 1
        if records > MAX_RECORDS:
            raise ScenarioError("record_every", f"the run would keep {records:,} records "
                                       f"(n_steps // record_every + 1), above the limit of "
                                       f"{MAX_RECORDS:,}: record less often")
        N, n = self.n_agents, self.n_states
        S = min(self.n_sample_paths, self.n_paths)
        q = 1 + n + min(N, MAX_BANDED_AGENTS)
        # the per-path values behind exact bands; beyond them the pilot's values, the window's
        # and the quarter-octave histograms' counts (int32: half a double each)
        pilot = QUANTILE_PILOT_PATHS + max(LANE_CHOICES)
        bands = (q * self.n_paths if self.n_paths <= EXACT_QUANTILE_MAX_PATHS
                 else q * (pilot + (FINE_BINS + 2 + N_BINS) // 2))
        floats = records * (N * (n + 1) * (1 + S) + bands)
        if floats > MAX_RECORDED_FLOATS:
            without_samples = records * (N * (n + 1) + bands)
            field = "n_sample_paths" if without_samples <= MAX_RECORDED_FLOATS else "record_every"
            raise ScenarioError(field, f"{records:,} records of {N:,} agents (n = {n}, "
                                       f"{S} sample paths, {self.n_paths:,} paths) would keep "
                                       f"{floats:.3g} doubles, above the limit of "
                                       f"{MAX_RECORDED_FLOATS:.3g}: record less often, or "
                                       "keep fewer sample paths")

    # ---- derived sizes -------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        """N, the number of agents."""
        return int(self.adjacency.shape[0])

    @property
    def n_states(self) -> int:
        """n, the state dimension of one agent."""
        return int(self.A.shape[0])

    @property
    def n_inputs(self) -> int:
        """m, the input dimension of one agent."""
        return int(self.B.shape[1])

    @property
    def n_steps(self) -> int:
        """Number of time steps, round(T/dt) (at least 1)."""
        return max(1, int(round(self.T / self.dt)))

    @property
    def noise_matrix(self) -> np.ndarray:
        """The diffusion matrix actually used, noise_scale · C."""
        return self.noise_scale * self.C

    def initial_state(self) -> np.ndarray:
        """x(0) as an (N, n) array: ``x0``, or a uniform draw from ``x0_range`` keyed by seed."""
        if self.x0 is not None:
            return np.array(self.x0)
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(1,)))
        lo, hi = self.x0_range
        return rng.uniform(lo, hi, size=(self.n_agents, self.n_states))

    def replace(self, **changes: Any) -> Scenario:
        """A validated copy with some fields changed."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            name = sorted(unknown)[0]
            raise ScenarioError(name, "is not a field of Scenario")
        return dataclasses.replace(self, **changes)

    # ---- serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python (JSON-ready) dictionary of every field."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "adjacency":
                value = _adjacency_to_json(value)
            elif f.name == "c0":
                value = float(value[0]) if np.all(value == value[0]) else value.tolist()
            elif isinstance(value, np.ndarray):
                value = value.tolist()
            elif isinstance(value, tuple):
                value = list(value)
            out[f.name] = value
        return out

    def to_json(self, **kwargs: Any) -> str:
        """JSON text of :meth:`to_dict` (pass ``indent=2`` for a readable file)."""
        return json.dumps(self.to_dict(), **kwargs)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        """Build and validate a Scenario from a dictionary; unknown keys are refused."""
        if not isinstance(data, dict):
            raise ScenarioError("scenario", f"must be a JSON object, found "
                                            f"{type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            if key not in names:
                if not key or len(str(key)) > 80:
                    raise ScenarioError("scenario", f"has an unknown key {_short(key)}")
                raise ScenarioError(str(key), "is not a field of Scenario")
        kwargs = dict(data)
        if "adjacency" in kwargs:
            kwargs["adjacency"] = _adjacency_from_json(kwargs["adjacency"])
        if "x0_range" in kwargs and isinstance(kwargs["x0_range"], list):
            kwargs["x0_range"] = tuple(kwargs["x0_range"])
        return cls(**kwargs)

    @classmethod
    def from_json(cls, text: str | bytes) -> Scenario:
        """Parse JSON text (as written by :meth:`to_json`) into a validated Scenario."""
        if len(text) > MAX_JSON_CHARS:
            raise ScenarioError("scenario", f"is {len(text):,} characters long, above the limit "
                                            f"of {MAX_JSON_CHARS:,}")
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ScenarioError("scenario", f"is not valid JSON: {exc}") from exc
        except RecursionError as exc:
            raise ScenarioError("scenario", "is nested too deeply to be a scenario") from exc
        except ValueError as exc:  # e.g. an integer of more than 4,300 digits
            raise ScenarioError("scenario", f"is not valid JSON: {exc}") from exc
        try:
            return cls.from_dict(data)
        except RecursionError as exc:
            raise ScenarioError("scenario", "is nested too deeply to be a scenario") from exc

    @property
    def key(self) -> tuple:
        """The scenario's value as a hashable tuple (scalars and the bytes of its read-only
        arrays), computed once: equal keys mean the same run, so caches are keyed on it."""
        cached = self.__dict__.get("_key")
        if cached is None:
            parts: list[Any] = []
            for f in dataclasses.fields(self):
                value = getattr(self, f.name)
                if sp.issparse(value):
                    csr = sp.csr_array(value, copy=True)
                    csr.sort_indices()
                    value = ("csr", csr.shape, csr.indptr.astype(np.int64).tobytes(),
                             csr.indices.astype(np.int64).tobytes(), csr.data.tobytes())
                elif isinstance(value, np.ndarray):
                    value = (value.shape, value.tobytes())
                parts.append(value)
            cached = tuple(parts)
            object.__setattr__(self, "_key", cached)
        return cached

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return self is other or self.key == other.key

    def __hash__(self) -> int:
        cached = self.__dict__.get("_hash")
        if cached is None:
            cached = hash(self.key)
            object.__setattr__(self, "_hash", cached)
        return cached

    def __repr__(self) -> str:
        return (f"Scenario(N={self.n_agents}, n={self.n_states}, m={self.n_inputs}, "
                f"protocol={self.protocol!r}, gamma={self.gamma:g}, mu={self.mu:g}, "
                f"k1={self.k1:g}, k2={self.k2:g}, T={self.T:g}, dt={self.dt:g}, "
                f"n_paths={self.n_paths}, seed={self.seed}, scheme={self.scheme!r}, "
                f"noise={self.noise!r})")
