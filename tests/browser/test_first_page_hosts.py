"""The first page asks no other host for anything: Panel's stylesheets come from this server.

`panel serve app` with a 100 ms unused-session lifetime: the session made for the page's
request expires before its websocket connects, and Bokeh builds a new one for the websocket.
Panel renders no HTML for that one, so without ``app.components.page.use_local_panel_dist``
its models name cdn.holoviz.org (Panel issue #7073): the CSP blocks hundreds of stylesheet
loads, and a closed network could not serve them anyway. A busy server meets the same with its
default lifetime.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from _support import (
    REPO,
    WS_OPEN,
    free_port,
    our_tracebacks,
    start_server,
    stop_server,
    wait_for_port,
)
from test_dashboard import JS_COLUMN

pytestmark = pytest.mark.browser

TIMEOUT = 240.0


def test_the_page_makes_no_request_to_another_host(browser):
    port = free_port()
    exe = Path(sys.executable).with_name("panel")
    cmd = [str(exe), "serve", "app", "--port", str(port), "--address", "127.0.0.1",
           "--allow-websocket-origin", f"127.0.0.1:{port}", "--static-dirs", "assets=./assets",
           "--unused-session-lifetime", "100", "--check-unused-sessions", "50"]
    proc = start_server(cmd, cwd=REPO)
    page = failure = None
    elsewhere: list[str] = []
    blocked: list[str] = []
    local: list[str] = []
    try:
        wait_for_port(port, timeout=120)
        page = browser.new_page()
        console: list[str] = []

        def on_request(request) -> None:
            url = urlsplit(request.url)
            if url.scheme in ("blob", "data"):  # made in the page (Bokeh's workers, icons)
                return
            here = url.netloc == f"127.0.0.1:{port}"
            (local if here else elsewhere).append(request.url)

        def on_console(message) -> None:
            console.append(message.text)
            if "Content Security Policy" in message.text:  # a blocked load is no request
                blocked.append(message.text[:200])

        page.on("request", on_request)
        page.on("console", on_console)
        page.goto(f"http://127.0.0.1:{port}/app", timeout=TIMEOUT * 1000)
        deadline = time.monotonic() + TIMEOUT
        while not (any(WS_OPEN in t for t in console)
                   and page.evaluate(JS_COLUMN, ["gain_mean", "xs"])):
            assert time.monotonic() < deadline, "no plotted result"
            page.wait_for_timeout(100)
        page.wait_for_timeout(1000)  # stylesheets of parts drawn after the first result
    except (Exception, pytest.fail.Exception) as exc:
        failure = exc
    finally:
        if page is not None:
            page.close()
        out = stop_server(proc)
    assert failure is None, f"{failure}\n--- server log ---\n{out[-3000:]}"
    assert not our_tracebacks(out), out[-3000:]
    assert elsewhere == []
    assert blocked == []
    # Panel's theme and widget stylesheets were asked for, from this server
    theme = [u for u in local if "/static/extensions/panel/bundled/theme/" in u]
    assert any(u.split("?")[0].endswith("/fast.css") for u in theme), theme
    assert any("/static/extensions/panel/css/" in u for u in local)
