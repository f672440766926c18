"""A class on one server: a closed page or browser stops its runs at once, one client cannot
take every place, and an idle page gives its place back.

The first two drive the in-process server of ``app_server`` (its dashboards are reachable, so
the tests read the run's cancel flag and wait for its thread); the others serve
`panel serve app` with CONSENSUS_* variables, and tell clients apart by the proxy header the
operator trusts there (every page here comes from 127.0.0.1).
"""

from __future__ import annotations

import time

import pytest
from _support import WS_OPEN, open_page, panel_serve, wait_for
from test_dashboard import JS_PANE_TEXT

import engine
from app.server.serving import gate
from app.server.sharing import QUERY_KEY, encode_view

pytestmark = pytest.mark.browser

#: The issue's run: 60,000 paths of the paper's scenario (minutes on two cores).
BIG = engine.Scenario(n_paths=60_000)


def _start_big_run(browser, app_server):
    """A page on the big scenario, once its run has drawn a first result and goes on;
    (page, dashboard, that run's cancel token)."""
    page = browser.new_page()
    open_page(page, f"{app_server.url}?{QUERY_KEY}={encode_view(BIG)}")
    dash = app_server.latest()
    runner = dash.state.runs.runner

    def run_going():  # a result drawn (the coarse one, or a partial one) and more to come
        return runner.busy and dash.state.result is not None

    wait_for(page, run_going, "a first result of the big run", timeout=180)
    assert not dash.state.result.complete or dash.state.result.scenario != BIG
    seen: list[float] = []
    gate.on_disconnect(dash._session_id, lambda: seen.append(time.monotonic()))
    dash.seen_closed = seen
    return page, dash, runner._cancel


def _stops(dash, token) -> str:
    """When every run of the page had returned (its thread finished), after the server saw
    the connection close. Bokeh would destroy the session, and stop the runs that way, only
    15-32 s after the close: within 10 s means the close itself stopped them."""
    assert dash.state.wait_idle(10), "the page's run went on after its connection closed"
    done = time.monotonic()
    assert token.is_set() and dash.seen_closed
    return f"{done - dash.seen_closed[0]:.2f} s after the server saw the close"


def test_closing_the_page_stops_its_run_inside_the_kernel(browser, app_server):
    page, dash, token = _start_big_run(browser, app_server)
    assert not token.is_set()
    page.close()
    print(f"closed page: every run returned {_stops(dash, token)}")


def test_closing_the_browser_stops_its_run_inside_the_kernel(browser_type,
                                                             browser_type_launch_args,
                                                             app_server):
    other = browser_type.launch(**browser_type_launch_args)  # a student's own browser
    try:
        _page, dash, token = _start_big_run(other, app_server)
        assert not token.is_set()
    finally:
        other.close()
    print(f"closed browser: every run returned {_stops(dash, token)}")


# ---------------------------------------------------------------- `panel serve app` limits
def _serve(**limits):
    return panel_serve("app", "--static-dirs", "assets=./assets",
                       "--check-unused-sessions", "500", "--unused-session-lifetime", "500",
                       env={f"CONSENSUS_{k.upper()}": str(v) for k, v in limits.items()})


def _open_as(browser, port: int, client: str | None):
    """A page requested as ``client`` (the trusted proxy header), once its websocket opens;
    (page, its console)."""
    headers = {"X-Forwarded-For": f"172.16.0.1, {client}"} if client else {}
    context = browser.new_context(extra_http_headers=headers)
    page = context.new_page()
    console: list[str] = []
    page.on("console", lambda m: console.append(m.text))
    page.goto(f"http://127.0.0.1:{port}/app", timeout=240_000, wait_until="commit")
    wait_for(page, lambda: any(WS_OPEN in t for t in console), "the websocket", timeout=240)
    return page, console


def _refusal(page) -> str:
    """The refusal's text for a page turned away, "" for the dashboard."""
    def either():
        if page.locator(".refused").count():
            return page.locator(".refused").first.inner_text()
        return "" if page.locator(".run-status").count() else None

    deadline = time.monotonic() + 240  # a page's first render on a loaded 2-core machine
    while (text := either()) is None:
        assert time.monotonic() < deadline, "neither the dashboard nor a refusal appeared"
        page.wait_for_timeout(100)
    return text


def test_one_client_at_its_cap_does_not_lock_out_another(browser):
    with _serve(max_pages_per_client=2, max_sessions=10, pages_per_minute=1000,
                trusted_proxy_header="X-Forwarded-For") as port:
        pages = []
        try:
            for _ in range(2):
                pages.append(_open_as(browser, port, "10.0.0.66")[0])
                assert _refusal(pages[-1]) == ""
            pages.append(_open_as(browser, port, "10.0.0.66")[0])
            reason = _refusal(pages[-1])
            assert "limit per client (2)" in reason and "reload" in reason
            assert "busy" in pages[-1].title()
            pages.append(_open_as(browser, port, "10.0.0.7")[0])   # another student
            assert _refusal(pages[-1]) == ""
        finally:
            for page in pages:
                page.context.close()


def test_an_idle_page_is_told_and_gives_its_place_to_the_next(browser):
    # 9 s (checked every 2.25 s). A render slower than that on a loaded machine still passes:
    # the page has its document (pulled at the websocket's open) and shows the notice after it
    with _serve(idle_minutes=0.15, max_sessions=1, pages_per_minute=1000) as port:
        first, console = _open_as(browser, port, None)
        try:
            assert _refusal(first) == ""
            notice = first.locator(".notice-alert").first

            def shown() -> str:  # the pane's text sits in its shadow root
                return notice.evaluate(JS_PANE_TEXT) if notice.is_visible() else ""

            wait_for(first, lambda: "was idle" in shown(), "the idle notice", timeout=300)
            assert "Reload the page to reconnect" in shown()
            wait_for(first, lambda: any("Lost websocket" in t for t in console),
                     "the closed websocket", timeout=30)
            # its place is free once Bokeh discards the session (unused lifetime 0.5 s here,
            # checked every 0.5 s)
            first.wait_for_timeout(2000)
            second, _ = _open_as(browser, port, None)
            assert _refusal(second) == ""
            second.context.close()
        finally:
            first.context.close()
