"""create_app() without a browser: the page's sources follow the state, edits flip theorems."""

import html
import io
import json
import re

import numpy as np
import param
import pytest

import engine
from app.components.dashboard import create_app
from app.server.sharing import decode_view


def shown(alert) -> str:
    """The text an alert displays (its object is escaped Markdown)."""
    return html.unescape(re.sub(r"\\(.)", r"\1", alert.object)).replace("<br>", "\n")


@pytest.fixture
def dash(small):
    tpl = create_app(small())
    d = tpl.dashboard
    d.state.compare_gammas = "0, 0.5, 1"
    assert d.state.wait_idle(120)
    yield d
    d.state.close()


def _names(fig_or_models):
    from bokeh.models import ColumnDataSource
    return {m.name for m in fig_or_models.references() if isinstance(m, ColumnDataSource)}


def test_create_app_returns_a_template_with_named_sources(dash):
    import panel as pn

    assert isinstance(dash.template, pn.template.FastListTemplate)
    figs = dash.figs
    names = set()
    for f in [figs.gains, figs.errors, figs.effort, figs.comparison, figs.agents,
              *[f for f, _s, _c in figs.relative]]:
        names |= _names(f)
    assert {"gain_mean", "gain_band", "gain_sample", "error_totals", "error_agents",
            "error_band", "error_rate", "effort_lines", "comparison_lines", "comparison_fits",
            "agent_points", "agent_trails", "relative_states_x1", "relative_states_x2"} <= names
    for f in [figs.relative[0][0], figs.errors, figs.comparison]:  # the many-path plots
        assert f.output_backend == "canvas"  # software WebGL repaints cost ~5× (figures.py)
        assert any(t.__class__.__name__ == "SaveTool" for t in f.tools)


def test_sources_hold_the_result(dash):
    res = dash.state.result
    src = dash.figs.relative[0][1]
    N = res.scenario.n_agents
    assert len(src.data["xs"]) == res.sample_x.shape[0] * N
    np.testing.assert_allclose(src.data["ys"][1],
                               res.sample_x[0, :, 1, 0] - res.sample_x[0, :, 0, 0])
    assert len(dash.figs.gain_mean.data["xs"]) == N
    assert dash.figs.errors_paths.text.startswith("8 paths (complete")


def test_gamma_change_updates_the_plotted_gains(dash):
    before = [np.asarray(y).copy() for y in dash.figs.gain_mean.data["ys"]]
    dash.controls.sliders["gamma"].value = 1.0
    assert dash.state.scenario.gamma == 1.0  # one field replaced, at once
    assert dash.state.wait_idle(60)
    after = dash.figs.gain_mean.data["ys"]
    assert dash.state.result.scenario.gamma == 1.0
    assert not all(np.allclose(a, b) for a, b in zip(before, after, strict=True))


def test_a_drag_runs_each_value_and_a_large_run_previews_its_first_paths(dash):
    s = dash.state
    assert s.preview_of(s.scenario) is None  # the small run follows the drag in full
    dash.controls.sliders["k1"].value = 2.0
    assert s.scenario.k1 == 2.0 and s.running and not s.live
    assert s.wait_idle(60) and s.result.scenario.k1 == 2.0
    s.set(n_paths=40_000, T=5.0)  # 6 agents × 40,000 paths × 500 steps > LIVE_WORK
    s.stop()
    assert s.wait_idle(120)
    preview = s.preview_of(s.scenario)
    assert preview is not None and preview.n_paths < 40_000
    assert "while you drag" in dash.controls.live_note.object
    dash.controls.sliders["k1"].value = 3.0  # dragged: the first paths only
    assert s.live and s.scenario.k1 == 3.0
    assert s.wait_idle(120)
    assert s.result.scenario == preview.replace(k1=3.0) and s.result_is_current
    assert s.status()[0] == "stopped" and "release" in s.status()[1]
    np.testing.assert_allclose(  # the preview's paths are the full run's first paths
        s.result.sample_x[0], engine.simulate(s.scenario.replace(n_paths=1)).sample_x[0])
    with param.edit_constant(dash.controls.sliders["k1"]):  # what releasing the mouse does
        dash.controls.sliders["k1"].value_throttled = 3.0
    assert s.running and not s.live  # every path now, the coarse paths first
    assert s.status() == ("running", "Running 40,000 paths…")
    s.stop()
    assert s.wait_idle(120)


def test_a_coalesced_slider_message_does_not_undo_the_users_last_move(dash):
    # Fast key presses reach the server as one message holding the newest ``value`` and an
    # older ``value_throttled`` (seen in CI: {'value': 0.7, 'value_throttled': 0.75}).
    s = dash.state
    w = dash.controls.sliders["noise_scale"]
    with param.edit_constant(w):
        w.param.update(value=0.7, value_throttled=0.75)
    assert w.value == 0.7 and s.scenario.noise_scale == 0.7
    with param.edit_constant(w):
        w.param.update(value=0.55, value_throttled=0.55)
    assert w.value == 0.55 and s.scenario.noise_scale == 0.55
    s.set(noise_scale=0.8)  # a change from elsewhere (preset, upload, link) moves it
    assert w.value == 0.8
    assert s.wait_idle(60)


def test_a_rest_handled_before_the_last_move_still_runs_every_path(dash):
    # One message may also hold the rest first ({'value_throttled': 0.2, 'value': 0.2}, seen
    # in CI): the preview of the last move must not be what the page is left with.
    s = dash.state
    s.set(n_paths=40_000, T=5.0)  # large enough for drags to preview the first paths
    s.stop()
    assert s.wait_idle(120)
    w = dash.controls.sliders["k1"]
    order = []
    for name in ("value_throttled", "value"):
        w.param.watch(lambda e: order.append(e.name), name)
    with param.edit_constant(w):
        w.param.update(value=2.5)  # the thumb moves: a preview
    assert s.live and s.scenario.k1 == 2.5
    order.clear()
    with param.edit_constant(w):
        w.param.update(value_throttled=3.0, value=3.0)
    assert order == ["value_throttled", "value"]  # the order this test is about
    assert s.scenario.k1 == 3.0 and s.running and not s.live
    assert s.status() == ("running", "Running 40,000 paths…")
    s.stop()
    assert s.wait_idle(120)


def test_editing_the_graph_flips_the_theorem_panel(dash):
    dash.controls._on_preset("no_spanning_tree")
    pane = dash.theorems.theorem_pane
    assert "No theorem applies" in pane.object
    assert dash.theorems.no_theorem_alert.visible
    assert "no directed spanning tree" in dash.graph.graph_facts.object
    W = np.asarray(dash.state.scenario.adjacency)
    i, j = _restoring_edge(W)
    dash.editor.toggle_edge(j, i)  # what two taps in "add edge" mode do
    assert np.asarray(dash.state.scenario.adjacency)[i, j] == 1.0
    assert "Applies: Theorem" in pane.object
    assert not dash.theorems.no_theorem_alert.visible
    dash.editor.remove_edge(j, i)
    assert "No theorem applies" in pane.object
    assert dash.state.wait_idle(60)


def _restoring_edge(W):
    """An edge (i receives from j) that gives W a directed spanning tree."""
    N = len(W)
    for i in range(N):
        for j in range(N):
            if i != j and W[i, j] == 0:
                W2 = W.copy()
                W2[i, j] = 1.0
                if engine.analyze_graph(W2).has_spanning_tree:
                    return i, j
    raise AssertionError("no single edge restores a spanning tree")


def test_presets_load_and_are_marked_edited(dash):
    c = dash.controls
    assert set(engine.presets.PRESETS) < set(c.presets)  # plus assets/presets/*.json
    for key in c.presets:
        c._on_preset(key)
        assert dash.state.preset_key == key
        assert c.preset_info.object and "edited" not in c.preset_info.object
    c._on_preset("paper_gamma_comparison")
    assert dash.state.compare_gammas == "0, 0.5, 1"
    assert dash.state.scenario.x0 is not None
    c.sliders["mu"].value = 2.0
    assert "edited" in c.preset_info.object
    c.sliders["mu"].value = 1.0  # back to the preset's value: no longer edited
    assert "edited" not in c.preset_info.object
    dash.state.stop()
    assert dash.state.wait_idle(300)


def test_comparison_has_one_curve_per_gamma(dash):
    d = dash.figs.comparison_lines.data
    assert d["gamma"] == [0.0, 0.5, 1.0]
    cmp = dash.comparison
    assert "<td>" in cmp.compare_table.object
    cmp.compare_quantity.value = "x₂"
    comp = dash.figs.comparison_lines.data
    res = dash.state.comparison[0.5]
    np.testing.assert_allclose(comp["ys"][1], res.ms_relative_error[:, :, 1].sum(axis=1))
    assert dash.figs.comparison_fits.data["xs"] == []
    cmp.compare_quantity.value = "E|ϑ|²"
    assert len(dash.figs.comparison_fits.data["xs"]) == 3
    cmp.compare_input.value = "0, 2"
    assert dash.state.wait_idle(60)
    assert dash.figs.comparison_lines.data["gamma"] == [0.0, 2.0]
    cmp.compare_input.value = "zero"
    assert cmp.compare_error.visible and "not a number" in cmp.compare_error.object


def test_comparison_is_marked_stale_when_switched_off_or_not_rerun(dash):
    cmp = dash.comparison
    assert not cmp.stale_alert.visible
    cmp.compare_toggle.value = False
    assert cmp.stale_alert.visible and "switched off" in shown(cmp.stale_alert)
    cmp.compare_toggle.value = True
    assert dash.state.wait_idle(60)
    assert not cmp.stale_alert.visible
    dash.controls.sliders["mu"].value = 2.0  # dragged: the comparison waits for the release
    assert dash.state.wait_idle(60)
    assert cmp.stale_alert.visible
    dash.state.settle()
    assert dash.state.wait_idle(60) and not cmp.stale_alert.visible
    assert all(r.scenario.mu == 2.0 for r in dash.state.comparison.values())


def test_bad_matrix_shows_an_inline_error_and_recovers(dash):
    c = dash.controls
    c.inputs["A"].value = "1 2; x 4"
    assert c.field_errors["A"].visible
    assert "'x'" in shown(c.field_errors["A"])
    assert "No verdict" in dash.theorems.theorem_pane.object  # no old verdict kept
    assert dash.status.status.object.count("Not run") == 1
    assert dash.results.stale_alert.visible
    c.inputs["A"].value = "-0.5 0.1; 0 -20"
    assert not c.field_errors["A"].visible
    assert "Applies: Theorem" in dash.theorems.theorem_pane.object
    assert dash.state.wait_idle(60)
    assert not dash.results.stale_alert.visible


@pytest.mark.parametrize("field, value, expected", [
    ("dt", 0.0, "must be > 0"), ("dt", 2.0, "must be ≤ T"), ("T", -5.0, "must be > 0"),
    ("c0", 0.0, "must be > 0"), ("n_paths", 0, "between 1 and"),
])
def test_a_rejected_number_shows_its_allowed_range_by_the_field(dash, field, value, expected):
    c = dash.controls
    c.inputs[field].value = value
    assert c.inputs[field].value == value  # not snapped back silently
    assert c.field_errors[field].visible and expected in shown(c.field_errors[field])
    assert dash.state.status()[0] == "invalid"
    c._on_preset("paper_directed")  # a preset clears it and moves the box
    assert not c.field_errors[field].visible
    dash.state.stop()
    assert dash.state.wait_idle(60)


def test_no_sare_solution_clears_done_and_claims_no_run(dash):
    dash.controls._on_preset("noise_too_strong")
    assert dash.state.wait_idle(60)
    kind, text = dash.state.status()
    assert kind == "failed" and not text.startswith("Done")
    assert "not mean-square stabilizable" in text
    assert dash.results.stale_alert.visible  # the earlier curves are marked, not passed off
    assert "still runs" not in shown(dash.theorems.no_theorem_alert)
    assert "nothing is simulated" in shown(dash.theorems.no_theorem_alert)


def test_an_undirected_graph_offers_the_undirected_protocol(dash):
    g = dash.graph
    g.graph_select.value = "ring"
    g.graph_n.value = 5
    g._on_graph_preset()
    assert not dash.state.graph.directed and dash.state.scenario.protocol == "unified"
    assert g.advice_button.visible and "undirected" in g.advice_button.label
    assert "Theorems 3.1" in shown(g.advice)
    g._on_advice()
    assert dash.state.scenario.protocol == "undirected"
    assert not g.advice_button.visible
    assert "Applies: Theorem 3." in dash.theorems.theorem_pane.object
    assert dash.state.wait_idle(60)
    assert len(dash.figs.gain_mean.data["xs"]) == 5


def test_diverged_simulation_is_reported(small, dash):
    dash.state.load_scenario(small(dt=0.2, T=2.0, scheme="euler"))
    assert dash.state.wait_idle(60)
    assert dash.status.divergence_alert.visible
    assert "diverged" in dash.status.divergence_alert.object


def test_share_link_is_absolute_and_settled_changes_make_history(dash):
    share = dash.share
    before = share.history.command
    dash.controls.sliders["gamma"].value = 0.4  # a drag event: no history entry yet
    assert share.history.command == before
    dash.state.settle()
    assert share.history.command.startswith("push ")
    assert dash.state.wait_idle(60)
    token = dash.view_token()
    assert share.link_box.value.endswith(token) and token in share.history.command
    sc, pos, gammas = decode_view(token)
    assert sc == dash.state.scenario and gammas == "0, 0.5, 1"
    other = create_app(sc, positions=pos, compare_gammas=gammas).dashboard
    assert other.state.scenario == dash.state.scenario
    other.state.close()
    # Back: the browser reports the earlier entry's query, the state follows
    first = before.split(" ", 2)[2]
    share.history.popped = "1 " + first
    assert dash.state.scenario.gamma == 0.0
    assert "browser history" in dash.state.notice
    text = share._scenario_file().getvalue()
    assert engine.Scenario.from_json(text) == dash.state.scenario
    assert dash.state.wait_idle(60)
    csv = share._results_file().getvalue()
    assert "ms_disagreement" in csv.splitlines()[0]


def test_node_positions_travel_in_the_link(dash):
    P = np.asarray(dash.editor.positions, dtype=float) + 0.25
    dash.editor.positions = P
    token = dash.view_token()
    _sc, pos, _g = decode_view(token)
    np.testing.assert_allclose(pos, P, atol=1e-3)  # the link keeps 3 decimals
    other = create_app(_sc, positions=pos).dashboard
    np.testing.assert_allclose(other.editor.positions, P, atol=1e-3)
    other.state.close()


def test_upload_widget(small, dash):
    share = dash.share
    before = dash.state.scenario
    files = {"bad.json": b"not a scenario"}
    share.upload.value = files
    assert share.upload_error.visible and dash.state.scenario == before
    files["good.json"] = json.dumps(small(gamma=0.2).to_dict()).encode()  # as the widget does
    share.upload.param.trigger("value")
    assert dash.state.scenario.gamma == 0.2 and not share.upload_error.visible
    assert dash.state.wait_idle(60)
    assert isinstance(share._results_file(), io.StringIO)


def test_an_empty_upload_says_so_and_clears_the_previous_error(dash):
    share = dash.share
    share.upload.value = {"bad.json": b"not a scenario"}
    assert share.upload_error.visible and "not a valid" in shown(share.upload_error)
    share.upload.value = {"bad.json": b"not a scenario", "empty.json": b""}
    assert share.upload_error.visible and "empty" in shown(share.upload_error)
    assert "not a valid" not in shown(share.upload_error)


def test_player_moves_the_snapshot(dash):
    player = dash.replay.player
    R = len(dash.state.result.t)
    assert player.end == R - 1
    player.value = 5
    np.testing.assert_allclose(dash.figs.agent_points.data["x"],
                               dash.state.result.sample_x[0, 5, :, 0])
    assert all(s.visible for s in dash.figs.cursors)


def test_an_empty_graph_is_reported_at_the_graph(dash):
    dash.editor.set_graph(np.zeros((0, 0)))
    assert dash.graph.graph_error.visible and "graph" in dash.graph.graph_error.object
    assert dash.state.status()[0] == "invalid"
    dash.controls._on_preset("paper_directed")
    assert not dash.graph.graph_error.visible
    dash.state.stop()
    assert dash.state.wait_idle(120)


def test_a_failing_view_callback_is_said_in_the_page_and_logged(dash, caplog, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr("app.render.plots.gain_mean_lines", broken)
    dash.state.set(gamma=0.3)
    assert dash.state.wait_idle(60)
    assert "Something went wrong" in dash.state.ui_error and "boom" in dash.state.ui_error
    assert dash.status.ui_error_alert.visible
    assert any("boom" in r.getMessage() or r.exc_info for r in caplog.records)


def test_trust_sources_are_named_and_the_trust_widgets_exist(dash):
    figs = dash.figs
    names = _names(figs.errors) | _names(figs.gains)
    assert {"error_ci", "error_means", "error_exact", "error_heavy", "gain_ci"} <= names
    r = dash.results
    assert r.errors_ci_toggle.value and r.gains_ci_toggle.value
    assert not r.median_toggle.value
    assert dash.status.check_button.label == "Check dt" and not dash.status.check_alert.visible
    assert "fitted rate [95 % interval]" in dash.comparison.compare_table.object


def test_the_sweep_follows_the_scenario_and_a_cell_loads_into_the_explorer(dash):
    dash.state.set(gamma=0.4)
    assert dash.sweep.scenario == dash.state.scenario
    cell = dash.state.scenario.replace(mu=2.0)
    dash._load_cell(cell)
    assert dash.state.scenario == cell and dash.state.preset_key == "sweep"
    assert "sweep" in dash.state.notice
    assert dash.state.wait_idle(60) and dash.state.result.scenario == cell


def test_a_graph_size_above_the_limit_is_explained_not_clamped(dash):
    from app.server.serving import LIMITS

    g = dash.graph
    before = dash.state.scenario
    g.graph_n.value = LIMITS.max_agents + 200
    assert g.graph_n.value == LIMITS.max_agents + 200  # kept as typed
    g._on_graph_preset()
    assert g.graph_error.visible and str(LIMITS.max_agents) in shown(g.graph_error)
    assert dash.state.scenario == before


def test_an_emptied_number_box_is_refused_and_stops_the_run(dash):
    s = dash.state
    s.set(n_paths=40_000, T=5.0)  # long enough to be running when the box is emptied
    assert s.running
    dash.controls.inputs["T"].value = None  # what clearing the box sends
    assert s.errors == {"T": "must be a number"} and not s.running
    assert s.status()[0] == "invalid" and "T" in s.status()[1]
    assert s.wait_idle(60)
    assert not s.result_is_current  # nothing claims to be of these inputs
    dash.controls.inputs["T"].value = 1.0
    assert s.errors == {} and s.scenario.T == 1.0
    assert s.wait_idle(60) and s.result.scenario == s.scenario


def test_a_preset_picked_in_presenter_mode_is_revealed_once_its_run_settles(dash):
    """Presenter mode: a preset's large plot (or the refusal of its inputs) is scrolled into
    sight once its run has settled, once per pick, and a story step's view once its run has
    settled; not with presenter mode off."""
    bridge = dash.presenter.bridge
    dash.controls._on_preset("paper_directed")
    assert dash.state.wait_idle(60)
    assert bridge.pulse == 0  # presenter mode off
    dash.presenter.on = True
    dash.controls._on_preset("network_matters")
    assert dash.state.wait_idle(60)
    assert dash.state.status()[0] == "done"
    assert bridge.pulse == 1 and bridge.reveal == "errors_figure"
    dash.state.set(gamma=0.25)  # a later run of the same preset: the user's scroll stays
    assert dash.state.wait_idle(60)
    assert bridge.pulse == 1
    dash.controls._on_preset("noise_too_strong")
    assert dash.state.wait_idle(60)
    assert bridge.pulse == 2 and bridge.reveal == ".status-panel"
    dash.story.start("step_too_large")  # its first step runs another scenario
    assert dash.state.wait_idle(60)
    assert bridge.pulse == 3 and bridge.reveal == ".story-focus"
    dash.presenter.on = False
    dash.story.next()
    assert dash.state.wait_idle(60)
    assert bridge.pulse == 3
