"""The dashboard in headless Chromium: what a lecturer and a researcher actually do with it.

Every test opens a fresh page (a new server session). Plot data is read from the browser's
Bokeh document (``get_model_by_name(NAME).data``); the server-side ``Dashboard`` of the session
is only used to wait deterministically. Screenshots go to test-artifacts/ (git-ignored);
``make screenshots`` also refreshes the README's picture assets/screenshot.png. The slider→plot
latency is measured and written to
benchmarks/out/browser_latency.json (never asserted).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _support import (
    ARTIFACTS,
    JS_NODE_XY,
    JS_PANE_TEXT,
    JS_TOOLS_FOR_MODE,
    REPO,
    WS_OPEN,
    readme_image,
    upload_input,
)

pytestmark = pytest.mark.browser


LOAD_TIMEOUT = 120_000  # ms: a fresh CI machine compiles the numba kernels on first use

JS_COLUMN = """([name, col]) => {
  const doc = Bokeh.documents[0];
  const m = doc && doc.get_model_by_name(name);
  if (!m) { return null; }
  const d = m.data;
  const v = d instanceof Map ? d.get(col) : d[col];
  if (v == null) { return null; }
  return Array.from(v, (e) => (ArrayBuffer.isView(e) || Array.isArray(e))
                        ? Array.from(e, (x) => (Number.isFinite(x) ? x : null)) : e);
}"""



JS_SCROLL_TO_EDITOR = """() => {
  const doc = Bokeh.documents[0];
  Bokeh.index.find_one(doc.get_model_by_name('network_figure')).el
    .scrollIntoView({block: 'center'});
}"""


# Records, in the browser's clock, every key press and, for every change of the plotted gains,
# the γ and progress of the run the new data belongs to (``run_info`` is updated in the same
# tick, before the plot sources) and the time of the next repaint.
JS_INSTALL_LATENCY_PROBE = """() => {
  window.__probe = {keys: [], changes: []};
  document.addEventListener('keydown', () => { window.__probe.keys.push(performance.now()); },
                            true);
  const doc = Bokeh.documents[0];
  const src = doc.get_model_by_name('gain_mean');
  const info = doc.get_model_by_name('run_info');
  const col = (d, c) => (d instanceof Map ? d.get(c) : d[c]);
  src.properties.data.change.connect(() => {
    const t = performance.now();
    const d = info.data;
    const rec = {t: t, gamma: col(d, 'gamma')[0], complete: col(d, 'complete')[0],
                 done: col(d, 'n_paths_done')[0], paint: null};
    window.__probe.changes.push(rec);
    requestAnimationFrame(() => { rec.paint = performance.now(); });
  });
  return true;
}"""




class App:
    """One loaded page of the dashboard and its server-side session."""

    def __init__(self, page, dash, console):
        self.page, self.dash, self.console = page, dash, console

    @property
    def state(self):
        return self.dash.state

    def errors(self) -> list[str]:
        return [f"{kind}: {text}" for kind, text in self.console
                if kind in ("error", "pageerror")]

    def column(self, name: str, col: str):
        return self.page.evaluate(JS_COLUMN, [name, col])

    def wait(self, cond, what: str, timeout: float = 60.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = cond()
            if value:
                return value
            self.page.wait_for_timeout(50)
        raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")

    def wait_idle(self, timeout: float = 120.0):
        """The server finished its runs and the browser holds the final result."""
        self.wait(lambda: not self.state.busy, "the runs to finish", timeout)
        try:
            self.wait(lambda: self.text(".run-status").startswith(("Done", "Stopped")),
                      "the status line", 30)
        except AssertionError as exc:
            raise AssertionError(f"{exc}: it reads {self.text('.run-status')!r}") from None

    def text(self, css: str, page=None) -> str:
        """Visible text of the Panel pane with css class ``css``."""
        loc = (page or self.page).locator(css).first
        return loc.evaluate(JS_PANE_TEXT) or ""

    def headline(self) -> str:
        return self.text(".theorem-panel .theorem-headline")

    def shot(self, name: str, locator=None) -> Path:
        ARTIFACTS.mkdir(exist_ok=True)
        path = ARTIFACTS / f"{name}.png"
        target = self.page if locator is None else locator
        target.screenshot(path=str(path), animations="disabled")
        return path

    # ---------------------------------------------------------------- the network editor
    def set_mode(self, mode: str) -> None:
        self.page.locator(".ne-mode button", has_text=mode).click()
        self.wait(lambda: self.dash.editor.mode == mode, f"editor mode {mode!r}", 10)
        self.wait(lambda: self.page.evaluate(JS_TOOLS_FOR_MODE, mode), f"{mode!r} tools", 10)

    def tap_node(self, k: int) -> None:
        self.page.evaluate(JS_SCROLL_TO_EDITOR)
        self.page.wait_for_timeout(100)
        x, y = self.page.evaluate(JS_NODE_XY, k)
        self.page.mouse.click(x, y)


def open_app(page, app_server, query: str = "", wait_result: bool = True) -> App:
    console: list[tuple[str, str]] = []
    page.on("console", lambda m: console.append((m.type, m.text)))
    page.on("pageerror", lambda e: console.append(("pageerror", str(e))))
    before = len(app_server.sessions)
    page.goto(app_server.url + query, timeout=LOAD_TIMEOUT)
    deadline = time.monotonic() + LOAD_TIMEOUT / 1000
    while not any(WS_OPEN in text for _k, text in console):
        if time.monotonic() > deadline:
            raise AssertionError(f"the websocket never opened; console: {console[-5:]}")
        page.wait_for_timeout(50)
    while len(app_server.sessions) <= before:
        page.wait_for_timeout(50)
    app = App(page, app_server.sessions[before], console)
    if wait_result:
        app.wait(lambda: app.column("relative_states_x1", "xs"), "the first plotted result",
                 LOAD_TIMEOUT / 1000)
        app.wait_idle()
    return app


# ==================================================================== tests
def test_page_loads_without_console_errors(page, app_server):
    page.set_viewport_size({"width": 1600, "height": 3000})
    app = open_app(page, app_server)
    assert app.errors() == []
    assert len(app.column("relative_states_x1", "xs")) == 3 * 6  # 3 sample paths × 6 agents
    assert len(app.column("gain_mean", "xs")) == 6
    assert app.column("comparison_lines", "gamma") == [0.0, 0.5, 1.0]
    assert app.headline().startswith("Applies: Theorem 4.1")
    page.wait_for_timeout(300)
    app.shot("dashboard_top")
    app.shot("dashboard_plots", page.locator(".plots-box"))
    app.shot("dashboard_theorems", page.locator(".theorem-card"))
    assert app.errors() == []


#: Animation frames the page requests in ``ms`` milliseconds.
JS_FRAMES_REQUESTED = """(ms) => new Promise((done) => {
  const raf = window.requestAnimationFrame; let n = 0;
  window.requestAnimationFrame = function (cb) { n++; return raf.call(window, cb); };
  setTimeout(() => { window.requestAnimationFrame = raf; done(n); }, ms);
})"""


def test_an_idle_page_requests_no_animation_frames(page, app_server):
    # FilePond, the scenario drop zone's library, repaints on every frame while it is on the
    # page: the drop zone is added only when "Open a scenario file…" asks for it
    app = open_app(page, app_server)
    app.wait_idle()
    page.wait_for_timeout(1000)  # the result's paints are over
    assert page.evaluate(JS_FRAMES_REQUESTED, 2000) == 0
    upload_input(page)  # the drop zone, now on the page, runs its frame loop
    assert page.evaluate(JS_FRAMES_REQUESTED, 2000) > 20
    assert app.errors() == []


def test_the_errors_axis_follows_the_sums_not_one_agents_line(page, app_server):
    # The default page once had an axis down to 1e-33: one agent's thin line started near 0.
    app = open_app(page, app_server)
    totals = [v for ys in app.column("error_totals", "ys") for v in ys if v]
    band = [v for ys in app.column("error_band", "ys") for v in ys if v]
    lowest = min(totals + band)
    start = app.wait(lambda: page.evaluate(
        "() => Bokeh.documents[0].get_model_by_name('errors_figure').y_range.start"),
        "the errors axis", 30)
    assert lowest / 10 <= start <= lowest, (start, lowest)  # ~ the curves' lowest point


def test_moving_the_gamma_slider_changes_the_plotted_data(page, app_server):
    app = open_app(page, app_server)
    before = app.column("gain_mean", "ys")
    handle = page.locator(".slider-gamma .noUi-handle")
    handle.focus()
    for _ in range(4):
        handle.press("ArrowRight")
    app.wait(lambda: abs(app.state.scenario.gamma - 0.2) < 1e-9, "γ = 0.2 in the state", 20)
    app.wait(lambda: app.column("gain_mean", "ys") != before, "new gains in the browser", 60)
    app.wait_idle()
    assert app.state.result.scenario.gamma == pytest.approx(0.2)
    assert "γ = 0.2 is outside" in app.text(".theorem-panel")
    assert app.errors() == []


def test_tapping_two_nodes_adds_an_edge_and_the_theorem_flips(page, app_server):
    app = open_app(page, app_server)
    page.locator(".preset-no_spanning_tree button").click()
    app.wait(lambda: app.headline().startswith("No theorem applies"), "no theorem", 20)
    app.wait(lambda: "no directed spanning tree" in app.text(".graph-facts-pane"),
             "graph facts", 10)
    app.wait_idle()
    app.shot("no_spanning_tree")
    app.set_mode("add edge")
    app.tap_node(0)
    app.wait(lambda: app.dash.editor.selected == 0, "agent 0 selected", 10)
    app.tap_node(3)
    app.wait(lambda: np.asarray(app.state.scenario.adjacency)[3, 0] > 0,
             "edge 0 → 3 in the state", 10)
    app.wait(lambda: app.headline().startswith("Applies: Theorem 4.1"), "Theorem 4.1", 20)
    assert "has a directed spanning tree" in app.text(".graph-facts-pane")
    # deleting that edge breaks the spanning tree again
    app.set_mode("delete")
    app.tap_node(0)
    app.wait(lambda: app.dash.editor.selected == 0, "agent 0 selected", 10)
    app.tap_node(3)
    app.wait(lambda: np.asarray(app.state.scenario.adjacency)[3, 0] == 0, "edge 0 → 3 removed", 10)
    app.wait(lambda: app.headline().startswith("No theorem applies"), "no theorem again", 20)
    app.wait_idle()
    assert app.errors() == []


def test_a_preset_loads(page, app_server):
    app = open_app(page, app_server)
    page.locator(".preset-paper_undirected button").click()
    app.wait(lambda: app.state.preset_key == "paper_undirected", "the preset on the server", 30)
    app.wait(lambda: float(page.locator(".slider-gamma .noUi-handle")
                           .get_attribute("aria-valuetext")) == 1.0, "γ slider at 1", 30)
    app.wait(lambda: "undirected" in app.text(".graph-facts-pane"),
             "undirected graph facts", 30)
    app.wait(lambda: "Paper §5: undirected" in app.text(".preset-info"), "the preset's note", 30)
    # the server may still be inside the preset's update (its views redraw before its run is
    # submitted), so idle alone is not "done": wait for the preset's own result
    app.wait(lambda: app.state.result is not None
             and app.state.result.scenario == app.state.scenario, "the preset's result", 120)
    app.wait_idle()
    assert app.state.result.scenario.protocol == "undirected"
    assert app.errors() == []


def test_comparison_pane_shows_one_curve_per_gamma(page, app_server):
    app = open_app(page, app_server)
    box = page.locator(".compare-gammas input")
    box.fill("0, 1, 2, 3")
    box.press("Enter")
    app.wait(lambda: app.column("comparison_lines", "gamma") == [0.0, 1.0, 2.0, 3.0],
             "four comparison curves", 120)
    colors = app.column("comparison_lines", "color")
    assert len(set(colors)) == 4
    labels = app.column("comparison_lines", "label")
    assert all("fitted rate" in label for label in labels)
    app.wait(lambda: not app.state.compare_running, "comparison done", 120)
    page.locator(".comparison-card").scroll_into_view_if_needed()
    page.wait_for_timeout(300)
    app.shot("comparison", page.locator(".comparison-card"))
    assert app.errors() == []


def test_the_url_round_trip_restores_the_scenario(page, app_server, context):
    app = open_app(page, app_server)
    page.locator(".preset-effect_of_mu button").click()
    app.wait(lambda: app.state.preset_key == "effect_of_mu", "preset", 10)
    handle = page.locator(".slider-noise_scale .noUi-handle")
    handle.focus()
    for _ in range(9):  # 1.00 -> 0.55 in steps of 0.05
        handle.press("ArrowLeft")
    app.wait(lambda: abs(app.state.scenario.noise_scale - 0.55) < 1e-9, "noise intensity 0.55", 20)
    app.wait_idle()
    token = app.dash.view_token()
    app.wait(lambda: token in page.url, "the URL to hold the view", 20)
    url = page.url
    expected = app.state.scenario
    second = context.new_page()
    other = open_app(second, app_server, query="?" + url.split("?", 1)[1])
    assert other.state.scenario == expected
    assert other.state.scenario.mu == 3.0 and other.state.scenario.noise_scale == 0.55
    assert float(second.locator(".slider-noise_scale .noUi-handle").get_attribute(
        "aria-valuetext")) == pytest.approx(0.55)
    assert "restored from the link" in other.text(".notice-alert")
    assert other.errors() == []
    second.close()


def test_a_bad_matrix_entry_shows_an_inline_error(page, app_server):
    app = open_app(page, app_server)
    page.locator(".advanced-card .card-header").click()
    box = page.locator(".matrix-A input")
    box.fill("-0.5 0.1; zero -20")
    box.press("Enter")
    alert = page.locator(".matrix-error-A")
    app.wait(lambda: alert.is_visible() and "'zero'" in app.text(".matrix-error-A"),
             "inline error", 10)
    # nothing claims to be of these inputs: the theorem panel names the input, the status
    # says nothing ran, and the earlier plots are marked as such
    app.wait(lambda: app.headline().startswith("No verdict"), "the verdict to go", 10)
    assert app.text(".run-status").startswith("Not run")
    # the banner is judged once the server callback is over (ResultsPanel._on_stale), so it
    # can reach the page a moment after the verdict
    app.wait(lambda: page.locator(".stale-results").is_visible(), "the stale-results banner",
             10)
    alert.scroll_into_view_if_needed()
    app.shot("bad_matrix", page.locator(".advanced-card"))
    box.fill("-0.5 0.1; 0 -20")
    box.press("Enter")
    app.wait(lambda: not alert.is_visible(), "the error to go", 10)
    app.wait(lambda: app.headline().startswith("Applies"), "the verdict back", 10)
    app.wait_idle()
    assert not page.locator(".stale-results").is_visible()
    assert app.errors() == []


def test_stop_keeps_the_partial_result(page, app_server):
    app = open_app(page, app_server)
    page.locator(".advanced-card .card-header").click()
    box = page.locator(".input-n_paths input")
    box.fill("20000")
    box.press("Enter")
    app.wait(lambda: app.state.running and app.state.scenario.n_paths == 20000, "a long run", 20)
    app.wait(lambda: app.state.result is not None and app.state.result.scenario.n_paths == 20000,
             "its first partial result", 60)
    page.locator(".stop-button button").click()
    app.wait(lambda: app.text(".run-status").startswith("Stopped"), "the stopped status", 60)
    res = app.state.result
    assert res.cancelled and 0 < res.n_paths_done < 20000
    assert app.column("run_info", "n_paths_done") == [res.n_paths_done]
    assert app.errors() == []


def test_download_and_upload_a_scenario(page, app_server, tmp_path):
    import engine

    app = open_app(page, app_server)
    with page.expect_download() as info:
        page.locator(".download-scenario button, .download-scenario a").first.click()
    path = tmp_path / "scenario.json"
    info.value.save_as(path)
    assert engine.Scenario.from_json(path.read_text()) == app.state.scenario
    with page.expect_download() as info:
        page.locator(".download-csv button, .download-csv a").first.click()
    csv_path = tmp_path / "results.csv"
    info.value.save_as(csv_path)
    assert "ms_disagreement" in csv_path.read_text().splitlines()[0]
    # a bad file: a clear message, nothing else changes
    before = app.state.scenario
    bad = tmp_path / "bad.json"
    bad.write_text('{"gamma": "fast"}')
    upload_input(page).set_input_files(str(bad))
    app.wait(lambda: page.locator(".upload-error").is_visible(), "the upload error", 20)
    assert "not a valid scenario" in app.text(".upload-error")
    assert app.state.scenario == before
    # a good file loads
    good = tmp_path / "good.json"
    good.write_text(engine.presets.paper_undirected(gamma=0.5, n_paths=20).to_json())
    upload_input(page).set_input_files(str(good))
    app.wait(lambda: app.state.scenario.n_paths == 20, "the uploaded scenario", 20)
    app.wait(lambda: not page.locator(".upload-error").is_visible(), "the error to go", 20)
    app.wait_idle()
    # the server has the new report; the page shows it once the websocket push is rendered
    assert "Theorem 3.2" in app.dash.theorems.theorem_pane.object
    app.wait(lambda: app.headline().startswith("Applies: Theorem 3.2"), "Theorem 3.2 shown", 20)
    assert app.errors() == []


def test_play_replays_the_agents_and_moves_the_time_cursor(page, app_server):
    app = open_app(page, app_server)
    card = page.locator(".agents-card")
    card.scroll_into_view_if_needed()
    page.locator(".agents-player button.first").click()
    app.wait(lambda: app.dash.replay.player.value == 0, "the player at the start", 10)
    start = app.column("agent_points", "x")
    page.locator(".agents-player button.play").click()
    app.wait(lambda: app.column("agent_points", "x") != start, "agents to move", 30)
    page.locator(".agents-player button.pause").click()  # the page plays; a pause tells the server
    app.wait(lambda: app.dash.replay.player.value > 0, "the paused record on the server", 20)
    r = app.dash.replay.player.value
    assert 0 < r < app.dash.replay.player.end
    assert app.dash.figs.agents_time.text.startswith("t = ")
    app.shot("agents_replay", card)
    assert app.errors() == []


def test_dark_theme_and_readme_screenshot(page, app_server):
    """README picture: the paper's undirected graph with γ in Theorem 3.2's window."""
    import engine
    from app.server.sharing import encode_view

    page.set_viewport_size({"width": 1600, "height": 1500})
    token = encode_view(engine.presets.paper_undirected(gamma=0.5))
    app = open_app(page, app_server, query=f"?s={token}")
    assert app.headline().startswith("Applies: Theorem 3.2")
    assert app.column("error_rate", "y")  # the guaranteed rate is drawn
    page.wait_for_timeout(500)
    readme_image(app.shot("readme_light"), "screenshot.png")
    dark_page = page.context.new_page()
    dark_page.set_viewport_size({"width": 1600, "height": 2600})
    dark = open_app(dark_page, app_server, query="?theme=dark")
    dark.page.wait_for_timeout(500)
    dark.shot("dashboard_dark")
    assert dark.errors() == []
    dark.page.close()


def test_slider_to_plot_latency_is_measured(page, app_server):
    """≥ 20 γ changes at default settings: key press → first repaint with the new γ's data."""
    app = open_app(page, app_server)
    page.wait_for_timeout(3000)  # let the first render of the page settle
    page.evaluate(JS_INSTALL_LATENCY_PROBE)
    handle = page.locator(".slider-gamma .noUi-handle")
    n_changes = 22
    first, complete = [], []
    for k in range(1, n_changes + 1):
        target = round(0.05 * k, 10)
        handle.focus()
        handle.press("ArrowRight")  # γ moves to a value never run before (no cache hit)

        def done(target=target):
            recs = page.evaluate("() => window.__probe.changes")
            return any(abs(r["gamma"] - target) < 1e-9 and r["complete"] and r["paint"]
                       for r in recs)

        app.wait(done, f"the complete run for γ = {target:g} on screen", 120)
        probe = page.evaluate("() => window.__probe")
        key = probe["keys"][-1]
        mine = [r for r in probe["changes"] if abs(r["gamma"] - target) < 1e-9 and r["paint"]]
        first.append(mine[0]["paint"] - key)
        complete.append(next(r["paint"] for r in mine if r["complete"]) - key)
        page.evaluate("() => { window.__probe.changes = []; }")
        app.wait(lambda: not app.state.busy, "idle", 60)
    sc = app.state.scenario

    def stats(xs):
        xs = sorted(xs)
        p95 = xs[min(len(xs) - 1, round(0.95 * (len(xs) - 1)))]
        return {"median_ms": round(statistics.median(xs), 1), "p95_ms": round(p95, 1),
                "min_ms": round(xs[0], 1), "max_ms": round(xs[-1], 1)}

    out = {
        "what": "γ slider key press (value_throttled) → repaint of the adaptive-gain plot with "
                "data of the new γ, in the browser's clock: the first (partial) result, and the "
                "complete run",
        "n_changes": n_changes,
        "scenario": f"default page: paper §5 directed, {sc.n_paths} paths × {sc.n_steps} steps, "
                    f"scheme {sc.scheme}; γ from 0.05 to {0.05 * n_changes:.2f}",
        "first_update": stats(first),
        "complete_run": stats(complete),
        "first_update_samples_ms": [round(x, 1) for x in first],
        "complete_run_samples_ms": [round(x, 1) for x in complete],
        "command": ".venv/bin/python -m pytest tests/browser/test_dashboard.py -k latency",
        "browser": "headless Debian chromium, software WebGL",
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0],
                    "platform": platform.platform()},
    }
    target_dir = REPO / "benchmarks" / "out"
    target_dir.mkdir(parents=True, exist_ok=True)
    (target_dir / "browser_latency.json").write_text(json.dumps(out, indent=2,
                                                                 ensure_ascii=False))
    assert len(first) == n_changes  # measured, never asserted on time
    assert app.errors() == []
