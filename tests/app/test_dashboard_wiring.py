"""create_app() without a browser: the page's sources follow the state, edits flip theorems."""

import html
import io
import json
import re

import numpy as np
import param
import pytest

import engine
from app.dashboard import create_app
from app.sharing import decode_view


def shown(alert) -> str:
    """The text an alert displays (its object is escaped Markdown)."""
    return html.unescape(re.sub(r"\\(.)", r"\1", alert.object)).replace("<br>", "\n")


def small(**changes):
    base = dict(n_paths=8, T=1.0, dt=1e-2)
    base.update(changes)
    return engine.presets.paper_directed(**base)


@pytest.fixture
def dash():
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
        assert f.output_backend == "webgl"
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
    dash.state.gamma = 1.0
    assert dash.state.wait_idle(60)
    after = dash.figs.gain_mean.data["ys"]
    assert dash.state.result.scenario.gamma == 1.0
    assert not all(np.allclose(a, b) for a, b in zip(before, after, strict=True))


def test_small_runs_follow_the_slider_large_ones_wait_for_release(dash):
    s = dash.state
    assert s.is_small
    dash.sliders["k1"].value = 2.0
    assert s.k1 == 2.0
    s.n_paths = 3000  # 3000 × 100 steps > 2e5
    assert s.wait_idle(120)
    assert not s.is_small
    dash.sliders["k1"].value = 3.0
    assert s.k1 == 2.0 and s.preview_report is not None
    assert s.preview_values == {"k1": 3.0}
    dash.sliders["gamma"].value = 0.45
    assert "γ = 0.45 is inside" in dash.theorem_pane.object  # before any run
    with param.edit_constant(dash.sliders["k1"]):  # what releasing the mouse does
        dash.sliders["k1"].value_throttled = 3.0
    assert s.k1 == 3.0 and s.preview_report is None
    s.stop()
    assert s.wait_idle(120)


def test_a_coalesced_slider_message_does_not_undo_the_users_last_move(dash):
    # Fast key presses reach the server as one message holding the newest ``value`` and an
    # older ``value_throttled`` (seen in CI: {'value': 0.7, 'value_throttled': 0.75}).
    # The state takes the throttled value, but must not push it back into the slider.
    s = dash.state
    w = dash.sliders["noise_scale"]
    with param.edit_constant(w):
        w.param.update(value=0.7, value_throttled=0.75)
    assert w.value == 0.7
    assert s.noise_scale == 0.75
    with param.edit_constant(w):
        w.param.update(value=0.55, value_throttled=0.55)
    assert w.value == 0.55 and s.noise_scale == 0.55
    s.noise_scale = 0.8  # a change from elsewhere (preset, upload, link) still moves it
    assert w.value == 0.8
    assert s.wait_idle(60)


def test_editing_the_graph_flips_the_theorem_panel(dash):
    dash._on_preset("no_spanning_tree")
    assert dash.state.wait_idle(120)
    assert "No theorem applies" in dash.theorem_pane.object
    assert dash.no_theorem_alert.visible
    assert "no directed spanning tree" in dash.graph_facts.object
    dash.editor.toggle_edge(0, 3)  # what two taps in "add edge" mode do
    assert dash.state.weights[3, 0] == 1.0
    assert "Applies: Theorem 4.1" in dash.theorem_pane.object
    assert not dash.no_theorem_alert.visible
    assert list(dash.editor.highlight) == [0, 1, 2]
    dash.editor.remove_edge(0, 3)
    assert "No theorem applies" in dash.theorem_pane.object
    assert dash.state.wait_idle(60)


def test_presets_load(dash):
    assert set(engine.presets.PRESETS) < set(dash.presets)  # plus assets/presets/*.json
    assert "step_too_large" in dash.presets
    for key in dash.presets:
        dash._on_preset(key)
        assert dash.state.preset_key == key
        assert dash.preset_info.object
    dash._on_preset("paper_gamma_comparison")
    assert dash.state.compare_gammas == "0, 0.5, 1"
    assert dash.state.scenario.x0 is not None
    dash.state.stop()
    assert dash.state.wait_idle(300)


def test_comparison_has_one_curve_per_gamma(dash):
    d = dash.figs.comparison_lines.data
    assert d["gamma"] == [0.0, 0.5, 1.0]
    assert "fitted rate" in dash.compare_table.object or "<td>" in dash.compare_table.object
    dash.compare_quantity.value = "x₂"
    comp = dash.figs.comparison_lines.data
    res = dash.state.comparison[0.5]
    np.testing.assert_allclose(comp["ys"][1], res.ms_relative_error[:, :, 1].sum(axis=1))
    assert dash.figs.comparison_fits.data["xs"] == []
    dash.compare_quantity.value = "E|ϑ|²"
    assert len(dash.figs.comparison_fits.data["xs"]) == 3
    dash.state.compare_gammas = "0, 2"
    assert dash.state.wait_idle(60)
    assert dash.figs.comparison_lines.data["gamma"] == [0.0, 2.0]
    dash.state.compare_gammas = "zero"
    assert dash.compare_error.visible and "not a number" in dash.compare_error.object


def test_bad_matrix_shows_an_inline_error_and_recovers(dash):
    dash.matrix_inputs["A"].value = "1 2; x 4"
    assert dash.matrix_errors["A"].visible
    assert "'x'" in shown(dash.matrix_errors["A"])
    assert dash.input_error_alert.visible
    dash.matrix_inputs["A"].value = "-0.5 0.1; 0 -20"
    assert not dash.matrix_errors["A"].visible
    assert dash.state.wait_idle(60)


def test_diverged_simulation_is_reported(dash):
    dash.state.load_scenario(small(dt=0.2, T=2.0, scheme="euler"))
    assert dash.state.wait_idle(60)
    assert dash.divergence_alert.visible
    assert "diverged" in dash.divergence_alert.object


def test_share_token_and_downloads(dash):
    dash.state.gamma = 0.4
    assert dash.state.wait_idle(60)
    token = dash.view_token()
    assert token in dash.link_box.value
    sc, pos, gammas = decode_view(token)
    assert sc == dash.state.scenario and gammas == "0, 0.5, 1"
    other = create_app(sc, positions=pos, compare_gammas=gammas).dashboard
    assert other.state.scenario == dash.state.scenario
    other.state.close()
    text = dash._scenario_file().getvalue()
    assert engine.Scenario.from_json(text) == dash.state.scenario
    csv = dash._results_file().getvalue()
    assert "ms_disagreement" in csv.splitlines()[1]


def test_upload_widget(dash):
    before = dash.state.scenario
    files = {"bad.json": b"not a scenario"}
    dash.upload.value = files
    assert dash.upload_error.visible and dash.state.scenario == before
    files["good.json"] = json.dumps(small(gamma=0.2).to_dict()).encode()  # as the widget does
    dash.upload.param.trigger("value")
    assert dash.state.scenario.gamma == 0.2 and not dash.upload_error.visible
    assert dash.state.wait_idle(60)
    assert isinstance(dash._results_file(), io.StringIO)


def test_graph_preset_button(dash):
    dash.graph_select.value = "ring"
    dash.graph_n.value = 5
    dash._on_graph_preset()
    assert dash.state.scenario.n_agents == 5
    assert dash.state.graph.connected and not dash.state.graph.directed
    assert dash.state.wait_idle(60)
    assert len(dash.figs.gain_mean.data["xs"]) == 5


def test_player_moves_the_snapshot(dash):
    R = len(dash.state.result.t)
    assert dash.player.end == R - 1
    dash.player.value = 5
    np.testing.assert_allclose(dash.figs.agent_points.data["x"],
                               dash.state.result.sample_x[0, 5, :, 0])
    assert all(s.visible for s in dash.figs.cursors)


def test_an_empty_graph_is_reported_at_the_graph(dash):
    dash.editor.set_graph(np.zeros((0, 0)))
    assert dash.graph_error.visible and "graph" in dash.graph_error.object
    assert dash.input_error_alert.visible
    dash._on_preset("paper_directed")
    assert not dash.graph_error.visible
    dash.state.stop()
    assert dash.state.wait_idle(120)


def test_trust_sources_are_named_and_the_trust_widgets_exist(dash):
    figs = dash.figs
    names = _names(figs.errors) | _names(figs.gains)
    assert {"error_ci", "error_means", "error_exact", "error_heavy", "gain_ci"} <= names
    assert dash.errors_ci_toggle.value and dash.gains_ci_toggle.value
    assert not dash.median_toggle.value
    assert dash.check_button.label == "Check dt" and not dash.check_alert.visible
    assert "fitted rate [95 % interval]" in dash.compare_table.object
