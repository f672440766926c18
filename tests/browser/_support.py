"""Helpers shared by the browser tests: free ports, waiting for a server, Bokeh probes."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from _servers import free_port, start_server, stop_server, wait_for_port

__all__ = ["ARTIFACTS", "JS_NODE_XY", "JS_PANE_TEXT", "JS_TOOLS_FOR_MODE", "REPO", "WS_OPEN",
           "free_port", "open_page", "our_tracebacks", "panel_serve", "readme_image",
           "start_server", "stop_server", "upload_input", "wait_for", "wait_for_port"]

REPO = Path(__file__).resolve().parents[2]
#: Screenshots of the browser tests (git-ignored).
ARTIFACTS = REPO / "test-artifacts"
#: What Bokeh logs in the browser's console once the page's websocket is open.
WS_OPEN = "Websocket connection 0 is now open"

#: True when the network editor's tools for ``mode`` are active in the browser.
JS_TOOLS_FOR_MODE = """(mode) => {
  const tb = Bokeh.documents[0].get_model_by_name('network_figure').toolbar;
  const on = (t) => t != null && t != 'auto' && t.active;
  return mode == 'move' ? on(tb.active_multi) && !on(tb.active_tap)
                        : on(tb.active_tap) && !on(tb.active_multi);
}"""

#: Page pixel position of node k of the network editor.
JS_NODE_XY = """(k) => {
  const doc = Bokeh.documents[0];
  const view = Bokeh.index.find_one(doc.get_model_by_name('network_figure'));
  const d = doc.get_model_by_name('network_nodes').data;
  const col = (c) => (d instanceof Map ? d.get(c) : d[c]);
  const box = view.canvas_view.el.getBoundingClientRect();
  return [box.left + view.frame.x_scale.compute(col('x')[k]),
          box.top + view.frame.y_scale.compute(col('y')[k])];
}"""


@contextlib.contextmanager
def panel_serve(target: str | Path, *options: str, env: dict | None = None) -> Iterator[int]:
    """``panel serve target *options`` from the repository, on a free port of 127.0.0.1 (its
    own origin allowed), in a subprocess; yields the port once it listens. When it has
    stopped, its log must hold no traceback of ours."""
    port = free_port()
    exe = Path(sys.executable).with_name("panel")
    cmd = [str(exe), "serve", str(target), *options, "--port", str(port),
           "--address", "127.0.0.1", "--allow-websocket-origin", f"127.0.0.1:{port}"]
    proc = start_server(cmd, cwd=REPO, env={**os.environ, **(env or {})})
    try:
        wait_for_port(port, timeout=120)
        yield port
    finally:
        out = stop_server(proc)
    assert not our_tracebacks(out), out[-3000:]


def wait_for(page, predicate, what: str, timeout: float = 120.0):
    """Poll ``predicate`` (every 100 ms) until it is truthy; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        page.wait_for_timeout(100)


def open_page(page, url: str) -> list[str]:
    """Load ``url`` and wait for its websocket; the list of dialogs the page opens (each
    dismissed: markup that ran script would show up there)."""
    console: list[str] = []
    dialogs: list[str] = []
    page.on("console", lambda m: console.append(m.text))
    page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
    page.goto(url, timeout=120_000)
    wait_for(page, lambda: any(WS_OPEN in t for t in console), "the websocket")
    return dialogs


def upload_input(page):
    """The scenario drop zone's file input, once the share card's "Open a scenario file…"
    button has added the drop zone to the page (as a user does)."""
    box = page.locator(".upload-scenario input[type=file]")
    if not box.count():
        page.locator(".open-upload button").click()
        box.first.wait_for(state="attached", timeout=30_000)
    return box.first


def our_tracebacks(log: str) -> list[str]:
    """Tracebacks in a server log, less two upstream notes that are harmless and not ours:
    Tornado's that a page closed while a message was on its way to it (WebSocketClosedError,
    StreamClosedError), and a Dask worker's heartbeat that met the scheduler already closed
    while the terminated server shut its sweep cluster down (CommClosedError in heartbeat)."""
    blocks = log.split("Traceback (most recent call last):")[1:]
    return [b for b in blocks if "WebSocketClosedError" not in b
            and "StreamClosedError" not in b
            and not ("CommClosedError" in b and "in heartbeat" in b)]


#: Visible text of a Panel pane (its content sits in the element's shadow root).
JS_PANE_TEXT = """(e) => {
  const root = e.shadowRoot;
  if (!root) { return e.innerText; }
  return Array.from(root.children)
    .filter((c) => !['STYLE', 'LINK'].includes(c.tagName))
    .map((c) => c.innerText).join('\\n');
}"""


def readme_image(shot: Path, name: str) -> None:
    """Copy the screenshot ``shot`` to the README's picture assets/``name`` when
    ``UPDATE_SCREENSHOT`` is set (``make screenshots``) or the picture is missing: a plain
    test run leaves the tracked pictures alone."""
    target = REPO / "assets" / name
    if os.environ.get("UPDATE_SCREENSHOT") or not target.exists():
        target.parent.mkdir(exist_ok=True)
        target.write_bytes(shot.read_bytes())
