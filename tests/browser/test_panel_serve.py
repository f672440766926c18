"""The command users run, `panel serve app` from the repository root, in its own process.

Its own module: the module-scoped server of test_dashboard.py is shut down before this one
starts, so the two do not share the cores (CI once saw no plot data here within 120 s)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
from _support import REPO, WS_OPEN, free_port, start_server, stop_server, wait_for_port
from test_dashboard import JS_COLUMN

from app.server import lag_monitor
from app.server.lag_monitor import parse_log

pytestmark = pytest.mark.browser

#: s: a fresh process loads (or, with a cold cache, compiles: ~22 s idle) the numba kernels
SERVE_TIMEOUT = 240.0
#: The status line's span (its class names the kind; another span is "status-message").
STATUS = ", ".join(f"span.status-{k}" for k in ("running", "done", "failed", "stopped", "invalid"))


def _status_text(page) -> str:
    """The status line's text (its span sits in a pane's shadow root, which locators pierce)."""
    try:
        return page.locator(STATUS).first.inner_text(timeout=2000)
    except Exception as exc:  # a diagnostic only: never the failure itself
        return f"(unreadable: {type(exc).__name__})"


def _check_page(page, port: int, console: list[tuple[str, str]]) -> None:
    page.goto(f"http://127.0.0.1:{port}/app", timeout=SERVE_TIMEOUT * 1000)
    deadline = time.monotonic() + SERVE_TIMEOUT
    while True:
        opened = any(WS_OPEN in t for _k, t in console)
        xs = page.evaluate(JS_COLUMN, ["gain_mean", "xs"]) if opened else None
        if xs:
            break
        if time.monotonic() >= deadline:
            status = _status_text(page) if opened else ""
            pytest.fail(f"no plot data after {SERVE_TIMEOUT:g} s (websocket open: {opened}; "
                        f"status: {status!r}); console: {console}")
        page.wait_for_timeout(100)
    assert len(xs) == 6
    # the verdict's text can land a moment after the first plotted result
    headline = page.locator(".theorem-panel .theorem-headline")
    while not headline.inner_text().strip():
        assert time.monotonic() < deadline, "no theorem headline"
        page.wait_for_timeout(100)
    assert page.request.get(f"http://127.0.0.1:{port}/assets/style.css").ok
    errors = [t for k, t in console if k in ("error", "pageerror")]
    assert errors == []


def test_panel_serve_command_serves_the_app(browser):
    port = free_port()
    exe = Path(sys.executable).with_name("panel")
    cmd = [str(exe), "serve", "app", "--port", str(port), "--address", "127.0.0.1",
           "--allow-websocket-origin", f"127.0.0.1:{port}", "--static-dirs", "assets=./assets"]
    proc = start_server(cmd, cwd=REPO)
    failure = page = None
    try:
        wait_for_port(port, timeout=120)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        console: list[tuple[str, str]] = []
        page.on("console", lambda m: console.append((m.type, m.text)))
        page.on("pageerror", lambda e: console.append(("pageerror", str(e))))
        _check_page(page, port, console)
    except (Exception, pytest.fail.Exception) as exc:
        failure = exc  # reported below with the server's log
    finally:
        if page is not None:
            page.close()
        out = stop_server(proc)
    assert failure is None, f"{failure}\n--- server log ---\n{out[-3000:]}"
    assert "Traceback" not in out, out[-3000:]
    # the server's lag monitor logs every stall over 250 ms with its stack: none computing on
    # the loop (a compile, a simulation, a theorem check) may reach a second
    stalls = parse_log(out)
    computing = [(t, stack) for t, stack in stalls if t > 1.0 and lag_monitor.computing(stack)]
    assert computing == [], computing[0][1]
