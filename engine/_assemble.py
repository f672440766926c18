"""A :class:`~engine.result.Result` from a run's :class:`~engine._ensemble.Ensemble`: the
means, the bands, the intervals, tail diagnostics and path-group means."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _stats
from ._ensemble import Ensemble
from ._prepare import MAX_BANDED_AGENTS
from .result import Result


class RunStatus(NamedTuple):
    """Where a run stands when a result is built: finished, cancelled, seconds so far."""

    complete: bool
    cancelled: bool
    elapsed: float


def make_result(ens: Ensemble, quantiles: np.ndarray, status: RunStatus) -> Result:
    """The (partial) result of the blocks merged into ``ens``, with the bands ``quantiles``
    (3, R, q)."""
    scenario = ens.scenario
    n = scenario.n_states
    n_used = ens.n_used
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = 1.0 / n_used if n_used else np.nan
    diverged = (np.concatenate(ens.diverged_paths) if ens.diverged_paths
                else np.zeros(0, dtype=np.int64))
    samples = ens.samples
    sample_index = np.arange(samples.x.shape[0])
    return Result(
        scenario=scenario, gains=ens.prep.gains, t=ens.t,
        sample_path_index=sample_index,
        sample_x=samples.x.copy(), sample_gain=samples.gain.copy(),
        sample_sigma_gain=samples.sigma_gain.copy(),
        sample_input_norm=samples.input_norm.copy(),
        sample_diverged=np.isin(sample_index, diverged),
        ms_relative_error=ens.total_rel * scale,
        ms_disagreement=ens.total_dis * scale,
        mean_gain=ens.total_gain * scale,
        disagreement_quantiles=quantiles[:, :, 0],
        component_error_quantiles=quantiles[:, :, 1:1 + n],
        gain_quantiles=quantiles[:, :, 1 + n:],
        n_paths_done=ens.n_done, n_paths_used=n_used, n_diverged=int(diverged.size),
        diverged_paths=diverged, first_divergence_time=ens.first_divergence,
        complete=status.complete, cancelled=status.cancelled, elapsed=status.elapsed,
        final_disagreement=ens.final_disagreement.copy(),
        max_input_norm=ens.max_input_norm.copy(),
        quantile_resolution_decades=ens.resolution,
        **trust_fields(ens),
    )


def trust_fields(ens: Ensemble) -> dict:
    """Intervals, tail diagnostics and path-group means of a (partial) result."""
    scenario, n_used = ens.scenario, ens.n_used
    scale = 1.0 / n_used if n_used else np.nan
    component_sum = ens.total_rel.sum(axis=1)
    k = _stats.tail_k(n_used, scenario.n_paths)
    top_values = ens.top.sorted()
    if n_used >= k + 1:
        alpha = _stats.hill_tail_index(top_values, k)
    else:
        alpha = np.full(top_values.shape[1:], np.nan)
    sums = np.column_stack([ens.total_dis, component_sum])
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(sums > 0.0, top_values[0] / sums, np.nan)
    heavy = alpha < _stats.heavy_tail_threshold(k)  # NaN compares False
    moments, gain_moments, groups = ens.moments, ens.gain_moments, ens.groups
    return dict(
        ms_disagreement_ci=interval(moments, ens.total_dis * scale, np.s_[:, 0], True),
        component_error_ci=interval(moments, component_sum * scale, np.s_[:, 1:], True),
        mean_gain_ci=interval(gain_moments, ens.total_gain * scale, np.s_[:, :], False,
                              skewed=min(scenario.n_agents, MAX_BANDED_AGENTS)),
        disagreement_tail_index=alpha[:, 0].copy(), component_tail_index=alpha[:, 1:].copy(),
        disagreement_top_share=share[:, 0].copy(), component_top_share=share[:, 1:].copy(),
        disagreement_heavy_tailed=heavy[:, 0].copy(), component_heavy_tailed=heavy[:, 1:].copy(),
        tail_k=int(k), ms_disagreement_by_group=groups.means(),
        n_paths_by_group=groups.counts.copy(), ci_level=_stats.CI_LEVEL,
    )


def interval(moments, centre, part, nonnegative, skewed: int | None = None) -> np.ndarray:
    """The skewness-corrected interval (engine._stats.skewed_interval) of columns ``part`` of
    ``moments``, about the plotted mean ``centre`` (its rounding, not the merged mean's). Only
    the first ``skewed`` columns (all by default) had their cubes summed: the merge gives the
    others a between-blocks part alone, so they get no skew (the t interval)."""
    m3 = moments.m3[part]
    if skewed is not None:
        m3 = m3.copy()
        m3[..., skewed:] = 0.0
    return _stats.skewed_interval(moments.count, centre, moments.m2[part], m3, nonnegative)
