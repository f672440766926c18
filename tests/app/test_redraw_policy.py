"""What one result delivery sends to the browser: only the sources whose values changed.

Every ``source.data`` assignment goes to the page and repaints each figure drawing it, so the
results panel and the replay assign a source only when its values differ (``figures.assign``,
``plots.same_data``). A run's coarse ensemble is its first paths, so the full result after it
has the same sample paths: that delivery sends nothing for the sample-path views. The stale
banner is judged once the server's callback is over, so a slider move (scenario replaced, run
started in the same callback) never flashes it. Asserted on the Bokeh sources, not on timings.
"""

import dataclasses

import numpy as np
import pytest
from bokeh.models import ColumnDataSource

import engine
from app.components.dashboard import create_app
from app.components.results_panel import ResultsPanel
from app.render import plot_trust, plots
from app.render.figures import TimeFigures, assign

#: The sources drawn from the recorded sample paths only.
SAMPLE_SOURCES = ("relative_states_x1", "relative_states_x2", "gain_sample", "effort_lines",
                  "agent_points", "agent_trails")


def scenario():
    """The default preset's size: 100 paths, of which a coarse ensemble of the first 16."""
    return engine.presets.paper_directed()


@pytest.fixture(scope="module")
def dash():
    d = create_app(scenario()).dashboard
    assert d.state.wait_idle(180)
    yield d
    d.state.close()


@pytest.fixture(scope="module")
def runs(dash):
    sc = dash.state.scenario
    preview = dash.state.preview_of(sc)
    assert preview is not None and preview.n_paths < sc.n_paths
    return engine.simulate(preview), engine.simulate(sc)


def named_sources(dash) -> dict[str, ColumnDataSource]:
    figs = dash.figs
    models = set()
    for f in (figs.gains, figs.errors, figs.effort, figs.agents,
              *[f for f, _s, _c in figs.relative]):
        models |= set(f.references())
    models |= set(figs.run_info.references())
    return {m.name: m for m in models if isinstance(m, ColumnDataSource) and m.name}


@pytest.fixture
def sent(dash):
    """The names of the sources assigned from now on, in order."""
    log: list[str] = []
    sources = named_sources(dash)

    def watch(name):
        return lambda attr, old, new: log.append(name)

    callbacks = {name: watch(name) for name in sources}
    for name, src in sources.items():
        src.on_change("data", callbacks[name])
    yield log
    for name, src in sources.items():
        src.remove_on_change("data", callbacks[name])


def test_the_full_result_after_its_coarse_ensemble_sends_no_sample_path_data(dash, runs, sent):
    coarse, full = runs
    assert plots.same_samples(coarse, full)  # the coarse ensemble is the first paths
    dash.state.result = coarse
    sent.clear()
    dash.state.result = full
    assert not set(SAMPLE_SOURCES) & set(sent)
    assert {"run_info", "gain_mean", "gain_band", "error_totals"} <= set(sent)
    assert sent[0] == "run_info"  # what the plotted data belongs to, before the data
    # what is drawn is still the full result's
    figs = dash.figs
    for k, (_f, src, _c) in enumerate(figs.relative):
        assert plots.same_data(src.data, plots.relative_state_lines(full, k))
    assert plots.same_data(figs.gain_sample.data, plots.gain_sample_lines(full))
    assert plots.same_data(figs.effort_lines.data, plots.effort_lines(full))
    assert plots.same_data(figs.gain_mean.data, plots.gain_mean_lines(full))
    assert figs.run_info.data["n_paths_done"] == [full.n_paths_done]


def test_the_same_result_again_sends_nothing(dash, runs, sent):
    _coarse, full = runs
    dash.state.result = full
    sent.clear()
    dash.state.result = dataclasses.replace(full)  # equal values, a new object
    assert sent == []


def test_other_sample_paths_are_sent(dash, runs, sent):
    _coarse, full = runs
    dash.state.result = full
    other = engine.simulate(full.scenario.replace(seed=full.scenario.seed + 1, n_paths=16))
    assert not plots.same_samples(full, other)
    sent.clear()
    dash.state.result = other
    assert set(SAMPLE_SOURCES) <= set(sent) and sent[0] == "run_info"
    dash.state.result = full
    assert dash.state.wait_idle(60)


def test_same_data_compares_values_not_objects():
    a = {"xs": [np.array([0.0, 1.0])], "ys": [np.array([1.0, np.nan])], "label": ["a"],
         "agent": [0]}
    b = {"xs": [np.array([0.0, 1.0])], "ys": [np.array([1.0, np.nan])], "label": ["a"],
         "agent": [0]}
    assert plots.same_data(a, b)
    assert not plots.same_data(a, {**b, "ys": [np.array([1.0, 2.0])]})
    assert not plots.same_data(a, {**b, "label": ["b"]})
    assert not plots.same_data(a, {**b, "xs": [np.array([0.0, 1.0, 2.0])]})
    assert not plots.same_data(a, {**b, "agent": [0, 1]})
    assert not plots.same_data(a, {k: v for k, v in b.items() if k != "agent"})
    assert plots.same_data({"x": [], "y": []}, {"x": [], "y": []})
    assert plots.same_data({"x": np.array([1.0, np.nan])}, {"x": np.array([1.0, np.nan])})


def test_assign_skips_equal_values():
    src = ColumnDataSource({"x": [np.array([1.0, 2.0])]})
    events = []
    src.on_change("data", lambda attr, old, new: events.append(new))
    assert not assign(src, {"x": [np.array([1.0, 2.0])]})
    assert events == []
    assert assign(src, {"x": [np.array([1.0, 3.0])]})
    assert len(events) == 1 and src.data["x"][0][1] == 3.0


def test_a_slider_move_never_flashes_the_stale_banner(dash):
    """The banner is judged after the callback that replaced the scenario and started its
    run: it never shows for a change whose run is on its way; it shows when none runs."""
    queue = []

    def after_the_callback():
        while queue:
            queue.pop(0)()

    panel = ResultsPanel(dash.state, TimeFigures(), defer=queue.append)
    shown = []
    panel.stale_alert.param.watch(lambda e: shown.append(e.new), "visible")
    gamma, a_text = dash.state.scenario.gamma, dash.controls.inputs["A"].value
    try:
        dash.controls.sliders["gamma"].value = gamma + 0.05
        assert queue  # judged later, not in the slider's callback
        after_the_callback()
        assert shown == [] and not panel.stale_alert.visible
        assert dash.state.wait_idle(60)
        after_the_callback()
        assert shown == []
        dash.controls.inputs["A"].value = "1 2; x 4"  # refused: nothing of these inputs comes
        after_the_callback()
        assert panel.stale_alert.visible and shown == [True]
        dash.controls.inputs["A"].value = a_text
        after_the_callback()
        assert not panel.stale_alert.visible
    finally:
        dash.controls.inputs["A"].value = a_text
        dash.controls.sliders["gamma"].value = gamma
        dash.state.settle()
        assert dash.state.wait_idle(60)
        after_the_callback()
    assert not panel.stale_alert.visible and shown == [True, False]


def test_the_heavy_tail_note_changes_only_with_a_final_result(dash, runs):
    coarse, full = runs
    assert plot_trust.heavy_tails(full)  # this run has one (docs/TRUST.md)
    dash.state.result = full
    note = dash.results.heavy_alert.object
    assert note and dash.results.heavy_alert.visible
    changes = []
    watcher = dash.results.heavy_alert.param.watch(lambda e: changes.append(e.name),
                                                   ["object", "visible"])
    try:
        dash.state.result = coarse  # a coarse picture: the note stays as it is
        assert changes == [] and dash.results.heavy_alert.object == note
        dash.state.result = full
        assert changes == []  # the same final text
    finally:
        dash.results.heavy_alert.param.unwatch(watcher)


def test_sample_health_is_computed_once_per_result(runs):
    _coarse, full = runs
    assert plots.sample_health(full) is plots.sample_health(full)
    diverged = np.ones_like(full.sample_diverged, dtype=bool)
    other = dataclasses.replace(full, sample_diverged=diverged)  # a new result: recomputed
    assert not plots.sample_health(other).sound.any()
    assert plots.sample_health(full).sound.all()


# -- the y axes come with the data: one paint per update ---------------------------------

def _finite(cols, log=False):
    v = np.concatenate([np.asarray(c, dtype=float).ravel() for c in cols] or [np.zeros(0)])
    v = v[np.isfinite(v)]
    return v[v > 1e-290] if log else v


def test_the_time_plots_y_ranges_are_set_with_the_data_and_fit_it(dash, runs):
    # A DataRange1d fits itself in the browser after the first paint, which repaints the plot:
    # each update was painted twice. The ranges are Range1d, set from the server.
    from bokeh.models import Range1d

    _coarse, full = runs
    dash.state.result = full
    figs = dash.figs
    # the errors axis: the sums, their band and the guides; not one agent's thin lines
    ys = _finite([*figs.error_totals.data["ys"], *figs.error_band.data["ys"],
                  *figs.error_exact.data["ys"], figs.error_rate.data["y"]], log=True)
    lo, hi = np.log10(ys.min()), np.log10(ys.max())
    yr = figs.errors.y_range
    assert isinstance(yr, Range1d)
    assert np.log10(yr.start) == pytest.approx(lo - 0.05 * (hi - lo))
    assert np.log10(yr.end) == pytest.approx(hi + 0.05 * (hi - lo))
    assert (yr.reset_start, yr.reset_end) == (yr.start, yr.end)
    agents = _finite(figs.error_agents.data["ys"], log=True)
    assert agents.min() < yr.start  # an agent's line near 0 does not set the axis
    # the gains axis: every gain curve, band and interval, linear padding
    g = _finite([*figs.gain_band.data["ys"], *figs.gain_ci.data["ys"],
                 *figs.gain_mean.data["ys"], *figs.gain_sample.data["ys"]])
    span = g.max() - g.min()
    assert isinstance(figs.gains.y_range, Range1d)
    assert figs.gains.y_range.start == pytest.approx(g.min() - 0.05 * span)
    assert figs.gains.y_range.end == pytest.approx(g.max() + 0.05 * span)
    for fig, src, _c in figs.relative:
        r = _finite(src.data["ys"])
        assert isinstance(fig.y_range, Range1d)
        assert fig.y_range.start < r.min() and r.max() < fig.y_range.end
    e = _finite(figs.effort_lines.data["ys"], log=True)
    assert figs.effort.y_range.start < e.min() and e.max() < figs.effort.y_range.end


def test_the_same_result_again_moves_no_axis(dash, runs):
    _coarse, full = runs
    dash.state.result = full
    figs = dash.figs
    moved = []
    for fig in (figs.errors, figs.gains, figs.effort, *[f for f, _s, _c in figs.relative]):
        for attr in ("start", "end"):
            fig.y_range.on_change(attr, lambda a, old, new: moved.append(a))
    dash.state.result = dataclasses.replace(full)
    assert moved == []


def test_y_bounds_against_hand_computed_ranges():
    lines = {"xs": [np.arange(3.0)] * 2, "ys": [np.array([1.0, np.nan, 3.0]),
                                               np.array([-1.0, 2.0, np.inf])]}
    assert plots.y_bounds([lines]) == pytest.approx((-1.0 - 0.2, 3.0 + 0.2))
    # log: decades, and the floor that stands for 0 on a log axis does not count
    band = {"ys": [np.array([plots.LOG_FLOOR, 1e-2, 1e2, -5.0])]}
    lo, hi = plots.y_bounds([band], log=True)
    assert (np.log10(lo), np.log10(hi)) == pytest.approx((-2.2, 2.2))
    assert plots.y_bounds([{"x": [1.0], "y": [4.0]}]) == pytest.approx((3.8, 4.2))
    assert plots.y_bounds([{"xs": [], "ys": []}, {"x": [], "y": []}]) is None
    assert plots.y_bounds([{"ys": [np.array([0.0, -1.0])]}], log=True) is None


def test_a_previews_intervals_are_not_hatched_the_final_results_are(dash, runs):
    # the browser builds a hatch pattern anew on each paint: a drag's previews go without
    from app.render.figures import CI_HATCH

    coarse, full = runs
    assert coarse.scenario != dash.state.scenario  # the coarse ensemble: fewer paths
    figs = dash.figs
    dash.state.result = coarse
    for src in (figs.gain_ci, figs.error_ci):
        assert len(src.data["xs"]) > 0 and set(src.data["hatch"]) == {" "}
    dash.state.result = full
    for src in (figs.gain_ci, figs.error_ci):
        assert set(src.data["hatch"]) == {CI_HATCH}
        assert len(src.data["hatch"]) == len(src.data["xs"])


def _model_ids(dash) -> set[str]:
    figs = dash.figs
    ids = set()
    for f in (figs.gains, figs.errors, figs.effort, *[f for f, _s, _c in figs.relative]):
        ids |= {m.id for m in f.references()}
    return ids


def test_a_delivery_creates_no_model_and_drops_none(dash, runs):
    # A new renderer, legend item or figure is a new view in the browser (built, laid out
    # and painted from scratch): a delivery changes data and ranges only.
    coarse, full = runs
    dash.state.result = full
    figs = dash.figs
    before = _model_ids(dash)
    legend_items = [len(f.legend[0].items) for f in (figs.gains, figs.errors)]
    other = engine.simulate(full.scenario.replace(seed=full.scenario.seed + 2, n_paths=16))
    for res in (coarse, other, full):
        dash.state.result = res
        assert _model_ids(dash) == before
    assert [len(f.legend[0].items) for f in (figs.gains, figs.errors)] == legend_items
    assert dash.state.wait_idle(60)
