"""Online ensemble statistics beyond the means: intervals, heavy-tail diagnostics, path groups.

Everything here is merged batch by batch (block by block where the result depends on the order)
in path order, so it is the same for any thread count or batching, and its memory does not
grow with the number of paths. Used by :mod:`engine._simulate`; see ``docs/TRUST.md``.

* :class:`RunningMoments` — count, mean and centred sums of squares and cubes per record,
  blocks merged with the update of Chan, Golub & LeVeque ("Algorithms for computing the sample
  variance", The American Statistician 37(3), 1983) and its third-moment form (P. Pébay,
  "Formulas for robust, one-pass parallel computation of covariances and arbitrary-order
  statistical moments", Sandia report SAND2008-6212): no cancellation of Σv² − (Σv)²/n.
  Its :meth:`~RunningMoments.interval` is the skewness-corrected :func:`skewed_interval`.
* :class:`TopValues` — the largest ``k + 1`` values per record and quantity, for Hill's tail
  index and the share of the largest path.
* :class:`GroupSums` — sums over the paths p ≡ g (mod :data:`N_GROUPS`), for the jackknife
  interval of a fitted rate (``engine.theory.fit_rate``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np

# the functions scipy.stats' t.ppf and norm.ppf call, without importing scipy.stats at start-up
from scipy.special import ndtri, stdtrit

from . import kernels

#: Confidence level of every interval of a :class:`~engine.Result`.
CI_LEVEL = 0.95
#: Hill's estimator uses the k = ⌊√n⌋ largest of n paths, clipped to this range.
TAIL_K_MIN, TAIL_K_MAX = 10, 100
#: One-sided level of the heavy-tail test (α < 2 rejected at this level): z = 1.645.
TAIL_TEST_Z = float(ndtri(0.95))
#: Paths are split into this many groups (path p in group p mod N_GROUPS) for jackknife intervals.
N_GROUPS = 20


#: ``split(work, n_records)`` runs ``work(lo, hi)`` over record ranges covering [0, n_records),
#: on worker threads or not: the statistics below write disjoint records per range.
Split = Callable[[Callable[[int, int], object], int], object]


def _whole(work: Callable[[int, int], object], n_records: int) -> None:
    work(0, n_records)


def tail_k_store(n_paths: int) -> int:
    """Values kept per record and quantity: k + 1 for the largest k used with ``n_paths``."""
    return min(TAIL_K_MAX, max(TAIL_K_MIN, math.isqrt(n_paths))) + 1


def tail_k(n_used: int, n_paths: int) -> int:
    """k of Hill's estimator for ``n_used`` paths: ⌊√n_used⌋ clipped to [10, 100] and to what
    is stored for a run of ``n_paths`` (partial results use fewer)."""
    return min(tail_k_store(n_paths) - 1, max(TAIL_K_MIN, math.isqrt(max(n_used, 0))))


@functools.lru_cache(maxsize=256)
def t_quantile(n: int, level: float = CI_LEVEL) -> float:
    """Two-sided Student-t quantile with n − 1 degrees of freedom (NaN for n < 2)."""
    if n < 2:
        return float("nan")
    return float(stdtrit(n - 1, 0.5 + level / 2))


class RunningMoments:
    """Count, mean and centred sums of squares (M2) and, with ``third``, of cubes (M3) of
    per-path values, shape ``shape``."""

    def __init__(self, shape: tuple[int, ...], third: bool = False):
        self.count = 0
        self.mean = np.zeros(shape)
        self.m2 = np.zeros(shape)
        self.m3 = np.zeros(shape) if third else None

    def merge(self, count: int, mean: np.ndarray, m2: np.ndarray,
              m3: np.ndarray | None = None) -> None:
        """Add a group of ``count`` values with mean ``mean``, centred sum of squares ``m2`` and
        (when this keeps them) centred sum of cubes ``m3``."""
        if count == 0:
            return
        total = self.count + count
        delta = mean - self.mean
        if self.m3 is not None:
            # Pébay (2008) eq. (2.3) for p = 3; it reads the M2 from before the merge
            self.m3 = (self.m3 + m3
                       + delta ** 3 * (self.count * count * (self.count - count) / total ** 2)
                       + 3.0 * delta * (self.count * m2 - count * self.m2) / total)
        self.mean = self.mean + delta * (count / total)
        self.m2 = self.m2 + m2 + delta * delta * (self.count * count / total)
        self.count = total

    def half_width(self, level: float = CI_LEVEL) -> np.ndarray:
        """Half-width t_{n−1} · s/√n of the normal-theory interval for the mean (NaN, n < 2)."""
        if self.count < 2:
            return np.full(self.mean.shape, np.nan)
        variance = np.maximum(self.m2, 0.0) / (self.count - 1)
        return t_quantile(int(self.count), level) * np.sqrt(variance / self.count)

    def interval(self, nonnegative: bool, level: float = CI_LEVEL) -> np.ndarray:
        """(2, ...) :func:`skewed_interval` of the mean (the t interval without ``third``)."""
        m3 = self.m3 if self.m3 is not None else np.zeros(self.mean.shape)
        return skewed_interval(self.count, self.mean, self.m2, m3, nonnegative, level)


def skewness(count: int, m2: np.ndarray, m3: np.ndarray) -> np.ndarray:
    """Sample skewness γ̂ = (M3/n) / (M2/n)^{3/2}: 0 where the values do not spread (or n < 3),
    clipped to the largest a sample of n values can have, (n − 2)/√(n − 1), which rounding of
    nearly constant values could otherwise exceed."""
    if count < 3:
        return np.zeros(np.shape(m2))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        gamma = (m3 / count) / (np.maximum(m2, 0.0) / count) ** 1.5
    bound = (count - 2) / math.sqrt(count - 1)
    return np.clip(np.where(np.isfinite(gamma), gamma, 0.0), -bound, bound)


def skewed_interval(count: int, mean: np.ndarray, m2: np.ndarray, m3: np.ndarray,
                    nonnegative: bool, level: float = CI_LEVEL) -> np.ndarray:
    """(2, ...) lower and upper bounds for E v from n values' mean, M2 and M3.

    Hall's skewness-removing transformation of the Studentized mean T = √n (v̄ − μ)/s
    (P. Hall, "On the removal of skewness by transformation", JRSS B 54(1), 1992):
    g(T) = T + aT² + a²T³/3 + b with a = γ̂/(3√n), b = γ̂/(6√n) is monotone, with the inverse
    g⁻¹(x) = ((1 + 3a(x − b))^{1/3} − 1)/a, and gives [v̄ − g⁻¹(c)·s/√n, v̄ − g⁻¹(−c)·s/√n],
    longer on the side of the skew. The critical value c = t_{n−1} + γ̂²·z(z⁴ + 2z² − 3)/(18n)
    (z the normal quantile) adds to Student's the skewness part of the n⁻¹ term of the
    two-sided Edgeworth expansion of T (Hall, *The Bootstrap and Edgeworth Expansion*,
    Springer 1992, ch. 2: q₂(x) = x{κ(x² − 3)/12 − γ²(x⁴ + 2x² − 3)/18 − (x² + 3)/4}); its
    last part is in Student's quantile, and the kurtosis part, which would only narrow, is
    left out (its estimate from ~100 skewed values is unreliable): a heuristic on top of Hall's
    interval, chosen by measured coverage (docs/TRUST.md). Without skew (γ̂ = 0) this is the
    t interval. NaN for n < 2; a mean of non-negative values has its lower bound ≥ 0.
    """
    if count < 2:
        nan = np.full(np.shape(mean), np.nan)
        return np.stack([nan, nan])
    n = float(count)
    se = np.sqrt(np.maximum(m2, 0.0) / (n - 1) / n)
    gamma = skewness(count, m2, m3)
    z = float(ndtri(0.5 + level / 2))
    c = t_quantile(int(count), level) + gamma * gamma * z * (z ** 4 + 2 * z * z - 3) / (18 * n)
    a = gamma / (3.0 * math.sqrt(n))
    b = gamma / (6.0 * math.sqrt(n))
    skewed = np.abs(a) > 1e-12
    safe_a = np.where(skewed, a, 1.0)

    def inverse(x: np.ndarray) -> np.ndarray:
        return np.where(skewed, (np.cbrt(1.0 + 3.0 * a * (x - b)) - 1.0) / safe_a, x - b)

    low = mean - inverse(c) * se
    high = mean - inverse(-c) * se
    if nonnegative:
        low = np.maximum(low, 0.0)
    return np.stack([low, high])


class TopValues:
    """The ``k_store`` largest values per entry of (R, q) seen so far (−inf until filled), kept
    as (R, q, k_store) min-heaps (``engine.kernels.passes.merge_top_values``)."""

    def __init__(self, k_store: int, shape: tuple[int, int]):
        self.values = np.full(shape + (k_store,), -np.inf)

    def add(self, traces: np.ndarray, ok: np.ndarray, split: Split = _whole) -> None:
        """Merge the paths ``ok`` (B·L,) of ``traces`` (B, R, ≥ q, L), columns j < q (record
        ranges through ``split``): a set, the same in any order."""
        split(lambda lo, hi: kernels.merge_top_values(traces, ok, lo, hi, self.values),
              self.values.shape[0])

    def take_sorted(self, ordered: np.ndarray) -> None:
        """Keep the largest values of ``ordered`` (R, q, n), sorted ascending along its last
        axis (every value of the run): the set that merging them would have kept (a sorted
        row, −inf before it, is a heap)."""
        k, n = self.values.shape[-1], ordered.shape[-1]
        count = min(k, n)
        self.values[..., k - count:] = ordered[..., n - count:]

    def sorted(self) -> np.ndarray:
        """The kept values (k_store, R, q), largest first."""
        return np.moveaxis(np.sort(self.values, axis=-1)[..., ::-1], -1, 0)


def hill_tail_index(top: np.ndarray, k: int) -> np.ndarray:
    """Hill's estimate α̂ = 1 / ((1/k) Σ_{j≤k} ln(X_(j)/X_(k+1))) from ``top`` (≥ k+1, ...),
    sorted largest first (Hill, Ann. Statist. 3(5), 1975).

    ∞ where the top k + 1 values are equal (no tail), 0 where X_(k+1) = 0 < X_(1) (fewer than
    k + 1 paths carry the whole sum), NaN where fewer than k + 1 values are known or all are 0.
    """
    upper, threshold = top[:k], top[k]
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = np.log(upper / threshold)
        mean_log = logs.mean(axis=0)
        alpha = 1.0 / mean_log
    unknown = ~np.isfinite(threshold) | (top[0] <= 0.0) | ~np.isfinite(top[0])
    return np.where(unknown, np.nan, alpha)


def heavy_tail_threshold(k: int) -> float:
    """α̂ below 2 / (1 + z/√k) rejects α ≥ 2 (finite variance) at the one-sided 5 % level.

    Hill's estimator is asymptotically normal with √k (1/α̂ − 1/α) → N(0, 1/α²) (de Haan &
    Ferreira, Extreme Value Theory: An Introduction, Springer 2006, §3.2), so under α = 2,
    1/α̂ > ½ (1 + z/√k) with probability 5 %.
    """
    return 2.0 / (1.0 + TAIL_TEST_Z / math.sqrt(k))


class GroupSums:
    """Sums of per-path values (R,) over the paths of each of :data:`N_GROUPS` groups."""

    def __init__(self, n_records: int, n_groups: int = N_GROUPS):
        self.sums = np.zeros((n_records, n_groups))  # a record's G sums side by side: cached
        self.counts = np.zeros(n_groups, dtype=np.int64)

    def add(self, traces: np.ndarray, ok: np.ndarray, first_path: int, column: int,
            split: Split = _whole) -> None:
        """Add column ``column`` of the paths ``ok`` (B·L,) of ``traces`` (B, R, q, L), whose
        first path is the global ``first_path``, in path order (record ranges through
        ``split``)."""
        paths = first_path + np.flatnonzero(ok)
        np.add.at(self.counts, paths % self.counts.shape[0], 1)
        split(lambda lo, hi: kernels.accumulate_groups(traces, ok, first_path, column, lo, hi,
                                                        self.sums), self.sums.shape[0])

    def means(self) -> np.ndarray:
        """(G, R): each group's mean by record."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.ascontiguousarray((self.sums / self.counts).T)


def block_third_moments(traces: np.ndarray, ok: np.ndarray, means: np.ndarray,
                        first_column: int, split: Split = _whole) -> np.ndarray:
    """(B, R, J): per block, Σ over its paths ``ok`` (B·L,) of (v − the block's mean)³ for the
    columns [first_column, first_column + J) of ``traces`` (B, R, q, L); ``means`` (B, R, J)
    (record ranges through ``split``)."""
    out = np.zeros(means.shape)
    means = np.ascontiguousarray(means, dtype=float)
    record_outer = traces.strides[0] < traces.strides[1]  # the kept bands' view by block
    split(lambda lo, hi: kernels.block_third_moments(
        traces, np.ascontiguousarray(ok), means, first_column, lo, hi, record_outer, out),
        means.shape[1])
    return out
