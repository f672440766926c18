"""NetworkEditor in headless Chromium: taps, drags, buttons and the weight table.

The page holds only the editor. Chromium is launched here from the session-scoped
``playwright`` fixture of pytest-playwright (one Playwright per process), so this module
does not depend on, or fight with, any ``browser_type_launch_args`` in a conftest.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import panel as pn
import pytest
from _support import ARTIFACTS, JS_NODE_XY, JS_TOOLS_FOR_MODE, WS_OPEN

from app.components.editor.network_editor import NetworkEditor

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]

if not CHROMIUM.exists():  # pragma: no cover - machine without Debian's chromium
    pytest.skip("needs /usr/bin/chromium", allow_module_level=True)

EDITORS: list[NetworkEditor] = []


def six_node_W() -> np.ndarray:
    W = np.zeros((6, 6))
    W[1, 0] = W[2, 1] = W[0, 2] = 1.0
    W[3, 2] = 2.0
    W[2, 3] = 1.0
    W[4, 3] = 1.0
    W[5, 4] = 0.5
    return W


def make_page(theme: str | None = None) -> Callable[[], pn.viewable.Viewable]:
    """A page with only the editor (plain, or in a template with a dark theme)."""
    def page() -> pn.viewable.Viewable:
        editor = NetworkEditor(weights=six_node_W(), highlight=[0, 1, 2])
        EDITORS.append(editor)
        if theme is None:
            return pn.Column(editor, sizing_mode="stretch_width")
        return pn.template.BootstrapTemplate(main=[editor], theme=theme, title="network editor")
    return page


@pytest.fixture(scope="module")
def server_url() -> Iterator[str]:
    pn.extension("tabulator")
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    server = pn.serve({"/": make_page(), "/dark": make_page("dark")}, port=port,
                      address="127.0.0.1", threaded=True, show=False)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            break
        except OSError:
            time.sleep(0.1)
    yield f"http://127.0.0.1:{port}"
    server.stop()


@pytest.fixture(scope="module")
def chromium(playwright: Any) -> Iterator[Any]:
    browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
    yield browser
    browser.close()


class Session:
    """One loaded page, its console log and the editor the server built for it."""

    def __init__(self, page: Any, editor: NetworkEditor, console: list[str]) -> None:
        self.page, self.editor, self.console = page, editor, console

    def errors(self) -> list[str]:
        return [m for m in self.console if m.startswith(("error", "pageerror"))]

    def node_xy(self, k: int) -> tuple[float, float]:
        """Page pixel position of node k, from the plot view's data→screen scales."""
        return tuple(self.page.evaluate(JS_NODE_XY, k))

    def data(self, name: str) -> dict[str, list]:
        return self.page.evaluate(JS_SOURCE_DATA, name)

    def browser_edges(self) -> set[tuple[int, int]]:
        d = self.data("network_edges")
        return {(int(s), int(t)) for s, t in zip(d["source"], d["target"], strict=True)}

    def wait(self, cond: Callable[[], Any], what: str, timeout: float = 10.0) -> None:
        """Poll; the server runs in another thread, so Python state may be mid-callback."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            self.page.wait_for_timeout(50)
        raise AssertionError(f"timed out waiting for {what}; message={self.editor.message!r}")

    def click_node(self, k: int) -> None:
        x, y = self.node_xy(k)
        self.page.mouse.click(x, y)

    def set_mode(self, mode: str) -> None:
        self.page.locator(".ne-mode button", has_text=mode).click()
        self.wait(lambda: self.editor.mode == mode, f"mode {mode!r}")
        # the browser must have switched tools too before the next tap
        self.wait(lambda: self.page.evaluate(JS_TOOLS_FOR_MODE, mode), f"{mode!r} tools active")

    def shot(self, name: str) -> None:
        ARTIFACTS.mkdir(exist_ok=True)
        self.page.screenshot(path=str(ARTIFACTS / f"network_editor_{name}.png"),
                             animations="disabled")



JS_SOURCE_DATA = """(name) => {
  const d = Bokeh.documents[0].get_model_by_name(name).data;
  const out = {};
  const keys = d instanceof Map ? Array.from(d.keys()) : Object.keys(d);
  for (const k of keys) {
    const v = d instanceof Map ? d.get(k) : d[k];
    out[k] = Array.from(v, (e) => (ArrayBuffer.isView(e) ? Array.from(e) : e));
  }
  return out;
}"""


JS_READY = """() => {
  if (!(window.Bokeh && Bokeh.documents.length)) { return false; }
  const fig = Bokeh.documents[0].get_model_by_name('network_figure');
  const view = fig && Bokeh.index.find_one(fig);
  return view != null && view.frame.bbox.width > 0;
}"""


@pytest.fixture
def session(chromium: Any, server_url: str, request: pytest.FixtureRequest) -> Iterator[Session]:
    path = getattr(request, "param", "/")
    page = chromium.new_page(viewport={"width": 1150, "height": 720})
    console: list[str] = []
    page.on("console", lambda m: console.append(f"{m.type}: {m.text}"))
    page.on("pageerror", lambda e: console.append(f"pageerror: {e}"))
    n_before = len(EDITORS)
    with page.expect_console_message(lambda m: WS_OPEN in m.text, timeout=30_000):
        page.goto(server_url + path)
    page.wait_for_function(JS_READY, timeout=15_000)
    assert len(EDITORS) == n_before + 1
    yield Session(page, EDITORS[-1], console)
    page.close()


def test_page_loads_without_console_errors(session: Session) -> None:
    nodes = session.data("network_nodes")
    assert len(nodes["x"]) == 6
    assert session.browser_edges() == {(0, 1), (1, 2), (2, 0), (2, 3), (3, 2), (3, 4), (4, 5)}
    assert session.page.locator(".ne-weights-table .tabulator-row").count() == 7
    session.shot("loaded")
    assert session.errors() == []


@pytest.mark.parametrize("session", ["/dark"], indirect=True)
def test_dark_theme_loads(session: Session) -> None:
    background = session.page.evaluate(
        "() => Bokeh.documents[0].get_model_by_name('network_figure').background_fill_color")
    assert str(background).lower() not in {"#ffffff", "white", "#fff"}
    session.shot("dark")
    assert session.errors() == []


def test_two_taps_toggle_an_edge(session: Session) -> None:
    ed = session.editor
    session.set_mode("add edge")
    assert (4, 0) not in session.browser_edges()
    session.click_node(4)
    session.wait(lambda: ed._pending == 4, "agent 4 pending as source")
    assert session.page.evaluate(
        "() => Array.from(Bokeh.documents[0].get_model_by_name('network_nodes')"
        ".selected.indices)") == [4]
    session.click_node(0)
    session.wait(lambda: (4, 0) in session.browser_edges(), "edge 4 → 0 in the browser")
    assert ed.weights[0, 4] == 1.0 and ed.weights[4, 0] == 0.0
    session.wait(lambda: ed.message == "edge 4 → 0 added", "message")
    session.shot("edge_added")
    session.click_node(4)
    session.wait(lambda: ed._pending == 4, "agent 4 pending again")
    session.click_node(0)
    session.wait(lambda: (4, 0) not in session.browser_edges(), "edge 4 → 0 removed")
    assert ed.weights[0, 4] == 0.0
    assert session.errors() == []


def test_quick_taps_within_the_double_tap_threshold(session: Session) -> None:
    """Bokeh reports a second tap within 300 ms as a double tap; it must still count."""
    ed = session.editor
    session.set_mode("add edge")
    (xa, ya), (xb, yb) = session.node_xy(5), session.node_xy(1)
    session.page.evaluate("""() => { window.__ups = [];
      window.addEventListener('pointerup', (e) => window.__ups.push(e.timeStamp), true); }""")
    gaps = []
    for attempt in range(3):  # each attempt toggles 5 → 1; stop once a double tap happened
        session.page.evaluate("() => { window.__ups.length = 0; }")
        session.page.mouse.click(xa, ya)
        session.page.mouse.click(xb, yb)
        present = attempt % 2 == 0
        session.wait(lambda p=present: ((5, 1) in session.browser_edges()) == p,
                     f"edge 5 → 1 {'added' if present else 'removed'} (attempt {attempt})")
        assert (ed.weights[1, 5] == 1.0) == present
        ups = session.page.evaluate("() => window.__ups")
        gaps.append(ups[-1] - ups[-2])
        if gaps[-1] < 300:
            break
    assert min(gaps) < 300, f"never tapped fast enough for a double tap: gaps {gaps} ms"
    assert session.errors() == []


def test_delete_mode_removes_edge(session: Session) -> None:
    ed = session.editor
    session.set_mode("delete")
    session.click_node(3)
    session.wait(lambda: ed._pending == 3, "agent 3 pending")
    session.click_node(4)
    session.wait(lambda: (3, 4) not in session.browser_edges(), "edge 3 → 4 removed")
    assert ed.weights[4, 3] == 0.0
    assert session.errors() == []


JS_EDGE_POINT = """([s, t, f]) => {
  const doc = Bokeh.documents[0];
  const view = Bokeh.index.find_one(doc.get_model_by_name('network_figure'));
  const d = doc.get_model_by_name('network_edges').data;
  const col = (c) => Array.from(d instanceof Map ? d.get(c) : d[c]);
  const k = col('source').findIndex((v, i) => v == s && col('target')[i] == t);
  const box = view.canvas_view.el.getBoundingClientRect();
  const x = col('x_start')[k] + f * (col('x_end')[k] - col('x_start')[k]);
  const y = col('y_start')[k] + f * (col('y_end')[k] - col('y_start')[k]);
  return [box.left + view.frame.x_scale.compute(x), box.top + view.frame.y_scale.compute(y)];
}"""


def test_clicking_an_arrow_in_delete_mode_removes_it(session: Session) -> None:
    ed = session.editor
    page = session.page
    session.set_mode("add edge")  # outside delete mode a click on an arrow deletes nothing
    x, y = page.evaluate(JS_EDGE_POINT, [3, 4, 0.5])
    page.mouse.click(x, y)
    page.wait_for_timeout(500)
    assert (3, 4) in session.browser_edges() and ed.weights[4, 3] == 1.0
    session.set_mode("delete")
    x, y = page.evaluate(JS_EDGE_POINT, [3, 4, 0.5])
    page.mouse.click(x + 4, y - 3)  # a few pixels beside the line still hits it
    session.wait(lambda: (3, 4) not in session.browser_edges(), "edge 3 → 4 removed")
    assert ed.weights[4, 3] == 0.0
    assert ed.message == "edge 3 → 4 removed"
    # one of a reciprocal pair: the other arrow stays
    x, y = page.evaluate(JS_EDGE_POINT, [2, 3, 0.4])
    page.mouse.click(x, y)
    session.wait(lambda: (2, 3) not in session.browser_edges(), "edge 2 → 3 removed")
    assert (3, 2) in session.browser_edges() and ed.weights[2, 3] == 1.0
    # a click on an agent is a tap on that agent, not on the arrows that meet there
    session.click_node(4)
    session.wait(lambda: ed._pending == 4, "agent 4 pending")
    assert (4, 5) in session.browser_edges()
    assert session.errors() == []


def drag(session: Session, k: int, dx: float, dy: float) -> None:
    x, y = session.node_xy(k)
    mouse = session.page.mouse
    mouse.move(x, y)
    mouse.down()
    mouse.move(x + dx / 2, y + dy / 2, steps=6)
    mouse.move(x + dx, y + dy, steps=6)
    mouse.up()


def test_holding_the_button_before_dragging_still_moves_the_node(session: Session) -> None:
    """Bokeh turns a button held 300 ms without moving into a press, after which it sends no
    pan: the node must follow the pointer anyway."""
    ed = session.editor
    before = ed.positions.copy()
    x0, y0 = session.node_xy(5)
    mouse = session.page.mouse
    mouse.move(x0, y0)
    mouse.down()
    session.page.wait_for_timeout(700)  # held well past Bokeh's 300 ms press threshold
    mouse.move(x0 + 30, y0 + 20, steps=6)
    mouse.move(x0 + 60, y0 + 40, steps=6)
    mouse.up()
    session.wait(lambda: abs(ed.positions[5, 0] - before[5, 0]) > 1e-6, "python positions")
    x1, y1 = session.node_xy(5)
    assert x1 - x0 == pytest.approx(60, abs=3) and y1 - y0 == pytest.approx(40, abs=3)
    np.testing.assert_allclose(ed.positions[:5], before[:5])
    edges = session.data("network_edges")
    k = next(i for i, (s, t) in enumerate(zip(edges["source"], edges["target"], strict=True))
             if (s, t) == (4, 5))
    # the arrow into agent 5 was redrawn to its new place (its shaft ends at the node)
    assert edges["x1"][k] == pytest.approx(ed.positions[5, 0], abs=1e-6)
    assert edges["y1"][k] == pytest.approx(ed.positions[5, 1], abs=1e-6)
    assert ed.message == "agent 5 moved"
    assert session.errors() == []


def test_drag_moves_node_and_its_edges(session: Session) -> None:
    ed = session.editor
    before = ed.positions.copy()
    x0, y0 = session.node_xy(5)
    drag(session, 5, 70, 45)
    session.wait(lambda: abs(ed.positions[5, 0] - before[5, 0]) > 1e-6, "python positions")
    x1, y1 = session.node_xy(5)
    assert x1 - x0 == pytest.approx(70, abs=3) and y1 - y0 == pytest.approx(45, abs=3)
    assert ed.positions[5, 0] > before[5, 0] and ed.positions[5, 1] < before[5, 1]
    np.testing.assert_allclose(ed.positions[:5], before[:5])
    nodes = session.data("network_nodes")
    assert nodes["x"][5] == pytest.approx(ed.positions[5, 0])
    edges = session.data("network_edges")
    k = edges["target"].index(5)
    session.wait(lambda: session.data("network_edges")["x1"][k] == pytest.approx(nodes["x"][5]),
                 "edge 4 → 5 redrawn")
    session.wait(lambda: ed.message == "agent 5 moved", "message")
    session.shot("dragged")
    assert session.errors() == []


def test_drag_after_tap_moves_only_the_dragged_node(session: Session) -> None:
    ed = session.editor
    session.click_node(3)  # move mode: selects agent 3
    session.wait(lambda: ed.selected == 3, "agent 3 selected")
    before = ed.positions.copy()
    drag(session, 5, -50, 30)
    session.wait(lambda: abs(ed.positions[5, 0] - before[5, 0]) > 1e-6, "python positions")
    np.testing.assert_allclose(ed.positions[3], before[3])
    assert session.errors() == []


def test_add_and_delete_node_buttons(session: Session) -> None:
    ed = session.editor
    session.page.locator(".ne-add-node button").click()
    session.wait(lambda: len(session.data("network_nodes")["x"]) == 7, "7 nodes drawn")
    assert ed.weights.shape == (7, 7) and ed.positions.shape == (7, 2)
    session.click_node(6)
    session.wait(lambda: ed.selected == 6, "agent 6 selected")
    session.page.locator(".ne-delete-node button").click()
    session.wait(lambda: len(session.data("network_nodes")["x"]) == 6, "6 nodes drawn")
    np.testing.assert_array_equal(ed.weights, six_node_W())
    session.click_node(0)
    session.wait(lambda: ed.selected == 0, "agent 0 selected")
    session.page.locator(".ne-delete-node button").click()
    session.wait(lambda: len(session.data("network_nodes")["x"]) == 5, "5 nodes drawn")
    assert ed.highlight == [0, 1]
    session.page.locator(".ne-relayout button").click()
    session.wait(lambda: ed.message == "circular layout applied", "re-layout")
    assert session.errors() == []


def edit_weight_cell(session: Session, row: int, text: str) -> None:
    cell = (session.page.locator(".ne-weights-table .tabulator-row").nth(row)
            .locator(".tabulator-cell[tabulator-field=weight]"))
    cell.click()
    editor_input = cell.locator("input")
    editor_input.wait_for(timeout=5_000)
    editor_input.fill(text)
    editor_input.press("Enter")


def test_weight_table_edits(session: Session) -> None:
    ed = session.editor
    edit_weight_cell(session, 0, "2.5")  # row 0: from 0 to 1
    session.wait(lambda: ed.weights[1, 0] == 2.5, "W[1, 0] == 2.5")
    session.wait(lambda: 2.5 in session.data("network_edges")["weight"], "edge weight drawn")
    edit_weight_cell(session, 0, "-1")
    session.wait(lambda: "rejected" in ed.message, "negative weight rejected")
    assert ed.weights[1, 0] == 2.5
    row = session.page.locator(".ne-weights-table .tabulator-row").nth(0)
    session.wait(lambda: "2.5" in row.inner_text(), "table reverted to 2.5")
    session.shot("table_edit")
    assert session.errors() == []


def test_undirected_switch_hides_arrows(session: Session) -> None:
    ed = session.editor
    session.page.locator(".ne-directed input").click()
    session.wait(lambda: ed.directed is False, "undirected")
    session.wait(lambda: not session.page.evaluate(
        "() => Bokeh.documents[0].get_model_by_name('network_arrows').visible"), "arrows hidden")
    np.testing.assert_array_equal(ed.weights, ed.weights.T)
    session.wait(lambda: "symmetrised" in ed.message, "message")
    session.wait(lambda: len(session.data("network_edges")["source"]) == 6, "6 undirected edges")
    session.shot("undirected")
    assert session.errors() == []
