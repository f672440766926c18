"""Hostile input through every path a visitor has: nothing executes, the text shows literally.

Each case puts script-bearing markup into one input path (link fields, uploaded files and their
keys, the matrix and γ text boxes) and asserts that no dialog opens and that the page shows the
markup as text. The served command itself (`panel serve app`) is checked for its headers, its
websocket Origin rule and its session limits.
"""

from __future__ import annotations

import base64
import json
import re
import socket
import time
import urllib.request
import zlib

import pytest
from _support import panel_serve, upload_input
from test_dashboard import LOAD_TIMEOUT, WS_OPEN, open_app

import engine

PAYLOAD = "<img src=x onerror=alert(document.domain)>"


def link(scenario_changes: dict | None = None, **extra) -> str:
    """A ``?s=`` query built by hand, so it can carry fields no valid scenario has."""
    scenario = engine.presets.paper_directed(n_paths=20, T=1.0).to_dict()
    scenario.update(scenario_changes or {})
    payload = {"v": 1, "scenario": scenario, **extra}
    raw = zlib.compress(json.dumps(payload).encode())
    return "?s=" + base64.urlsafe_b64encode(raw).rstrip(b"=").decode()


def watch_dialogs(page) -> list[str]:
    dialogs: list[str] = []

    def on_dialog(dialog) -> None:
        dialogs.append(dialog.message)
        dialog.dismiss()

    page.on("dialog", on_dialog)
    return dialogs


def shows_literally(app, css: str, literal: str = PAYLOAD) -> None:
    app.wait(lambda: app.page.locator(css).first.is_visible(), f"the message in {css}", 30)
    app.wait(lambda: literal in app.text(css), f"the literal markup in {css}", 30)
    # no element was made from the markup: the pane holds text, not an <img>
    count = app.page.locator(css).first.evaluate(
        "(el) => { let n = 0; const walk = (root) => { n += root.querySelectorAll("
        "'img[src=x]').length; root.querySelectorAll('*').forEach((e) => e.shadowRoot && "
        "walk(e.shadowRoot)); }; walk(el); return n; }")
    assert count == 0


# the γ list's message quotes the first bad entry: "'<img' is not a number"
GAMMA_LITERAL = "'<img' is not a number"


@pytest.mark.parametrize("query, css, literal", [
    (link({"protocol": PAYLOAD}), ".notice-alert", PAYLOAD),
    (link({"scheme": PAYLOAD}), ".notice-alert", PAYLOAD),
    (link({PAYLOAD: 1}), ".notice-alert", PAYLOAD),
    (link(gammas=PAYLOAD), ".compare-error", GAMMA_LITERAL),
], ids=["link-protocol", "link-scheme", "link-unknown-key", "link-gammas"])
def test_markup_in_a_link_is_shown_as_text(page, app_server, query, css, literal):
    dialogs = watch_dialogs(page)
    app = open_app(page, app_server, query, wait_result=False)
    shows_literally(app, css, literal)
    page.wait_for_timeout(500)  # an onerror handler would have fired by now
    assert dialogs == []


@pytest.mark.parametrize("changes", [
    {"protocol": PAYLOAD}, {"scheme": PAYLOAD}, {PAYLOAD: 1}, {"noise": PAYLOAD},
], ids=["protocol", "scheme", "unknown-key", "noise"])
def test_markup_in_an_uploaded_file_is_shown_as_text(page, app_server, tmp_path, changes):
    dialogs = watch_dialogs(page)
    app = open_app(page, app_server)
    data = engine.presets.paper_directed(n_paths=20).to_dict()
    data.update(changes)
    path = tmp_path / "hostile.json"
    path.write_text(json.dumps(data))
    before = app.state.scenario
    upload_input(page).set_input_files(str(path))
    shows_literally(app, ".upload-error")
    assert app.state.scenario == before
    page.wait_for_timeout(500)
    assert dialogs == []


@pytest.mark.parametrize("css, widget, literal", [
    (".matrix-error-A", ".matrix-A input", "'<img' (row 1, entry 1)"),
    (".compare-error", ".compare-gammas input", GAMMA_LITERAL),
], ids=["A-box", "gamma-list"])
def test_markup_typed_into_a_text_box_is_shown_as_text(page, app_server, css, widget,
                                                      literal):
    dialogs = watch_dialogs(page)
    app = open_app(page, app_server)
    if widget.startswith(".matrix"):
        page.locator(".advanced-card .card-header").click()
    box = page.locator(widget).first
    box.scroll_into_view_if_needed()
    box.fill(PAYLOAD)
    box.press("Enter")
    shows_literally(app, css, literal)
    page.wait_for_timeout(500)
    assert dialogs == []


def test_a_link_beyond_the_servers_limits_says_why_and_loads_the_default(page, app_server):
    app = open_app(page, app_server, link({"n_paths": 200_000, "T": 10.0}), wait_result=False)
    app.wait(lambda: "agent-path-steps" in app.text(".notice-alert"), "the refusal", 30)
    assert "it would fit with at most" in app.text(".notice-alert")
    assert app.state.scenario.n_paths == engine.presets.paper_directed().n_paths
    app.wait_idle()
    assert app.errors() == []


def test_an_upload_above_the_size_cap_is_refused_in_the_page(page, app_server, tmp_path):
    from app.server.serving import LIMITS

    app = open_app(page, app_server)
    path = tmp_path / "huge.json"
    path.write_text(" " * int(LIMITS.upload_mb * 1.5e6) + "{}")
    before = app.state.scenario
    upload_input(page).set_input_files(str(path))
    # the drop zone says the file is too large; nothing reaches the server
    page.locator(".upload-scenario").get_by_text(re.compile("too large", re.I)).first.wait_for(
        timeout=20_000)
    page.wait_for_timeout(500)
    assert app.state.scenario == before
    assert app.page.evaluate("() => Bokeh.documents.length") == 1  # the page still answers
    app.state.set(gamma=0.3)
    app.wait_idle()


# ---------------------------------------------------------------- the served command
def _serve(**limits):
    """`panel serve app` as `make run` starts it, with ``limits`` as CONSENSUS_* variables."""
    return panel_serve("app", "--static-dirs", "assets=./assets",
                       # closed pages are destroyed within a second (Bokeh's default is 15 s)
                       "--check-unused-sessions", "500", "--unused-session-lifetime", "500",
                       env={f"CONSENSUS_{k.upper()}": str(v) for k, v in limits.items()})


@pytest.fixture(scope="module")
def served():
    """A session cap of 3 (and no rate limit in reach)."""
    with _serve(max_sessions=3, pages_per_minute=1000) as port:
        yield port


@pytest.fixture(scope="module")
def served_rate():
    """A rate limit of 2 new pages a minute (and no session cap in reach): its own server, so
    that no earlier page of a slow run has to stay inside the minute."""
    with _serve(max_sessions=50, pages_per_minute=2) as port:
        yield port


def _handshake(port: int, origin: str | None) -> str:
    """The status line the server answers a websocket upgrade with."""
    headers = ["GET /app/ws HTTP/1.1", f"Host: 127.0.0.1:{port}", "Upgrade: websocket",
               "Connection: Upgrade", "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==",
               "Sec-WebSocket-Version: 13", "Sec-WebSocket-Protocol: bokeh, token"]
    if origin is not None:
        headers.append(f"Origin: {origin}")
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(("\r\n".join(headers) + "\r\n\r\n").encode())
        return sock.recv(4096).decode(errors="replace").split("\r\n")[0]


def test_the_served_page_sends_the_security_headers(served):
    with urllib.request.urlopen(f"http://127.0.0.1:{served}/assets/style.css") as response:
        headers = response.headers
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"]
    assert "connect-src 'self'" in headers["Content-Security-Policy"]
    assert headers["X-Content-Type-Options"] == "nosniff"
    assert headers["X-Frame-Options"] == "DENY"


def test_the_websocket_requires_an_allowed_origin(served):
    assert " 403 " in _handshake(served, None)
    assert " 403 " in _handshake(served, "http://evil.example")


def _goto(browser, port: int):
    """A new page of the served app, requested (the server counts it when it is requested);
    returns (page, console)."""
    page = browser.new_page()
    console: list[str] = []
    page.on("console", lambda m: console.append(m.text))
    page.goto(f"http://127.0.0.1:{port}/app", timeout=LOAD_TIMEOUT, wait_until="commit")
    return page, console


def _ready(opened):
    """Wait until the page's websocket is open; the page."""
    page, console = opened
    deadline = time.monotonic() + LOAD_TIMEOUT / 1000
    while not any(WS_OPEN in t for t in console):
        assert time.monotonic() < deadline, console[-5:]
        page.wait_for_timeout(100)
    return page


def _open(browser, port: int):
    """A new page of the served app, once its websocket is open."""
    return _ready(_goto(browser, port))


def _refusal(page) -> str:
    """The refusal text of a page turned away, "" for an admitted page (the dashboard)."""
    deadline = time.monotonic() + 240  # a page's first render on a loaded 2-core machine
    while time.monotonic() < deadline:
        if page.locator(".refused").count():
            return page.locator(".refused").first.inner_text()
        if page.locator(".run-status").count():
            return ""
        page.wait_for_timeout(100)
    raise AssertionError("neither the dashboard nor a refusal appeared")


def test_a_page_beyond_the_session_cap_is_refused_until_one_closes(served, browser):
    pages = [_open(browser, served) for _ in range(3)]  # one by one: each must stay open
    try:
        fourth = _open(browser, served)
        assert "its limit of 3 open pages" in _refusal(fourth)
        assert "busy" in fourth.title()
        fourth.close()
        pages.pop().close()
        time.sleep(3.0)  # a closed page is destroyed, freeing its place
        again = _open(browser, served)
        pages.append(again)
        assert _refusal(again) == ""
    finally:
        for page in pages:
            if not page.is_closed():
                page.close()


def test_pages_beyond_the_rate_limit_are_refused(served_rate, browser):
    # requested back to back: all three inside the minute however slow the machine
    opened = [_goto(browser, served_rate) for _ in range(3)]
    pages = [_ready(o) for o in opened]
    try:
        assert _refusal(pages[0]) == "" and _refusal(pages[1]) == ""
        assert "Too many pages" in _refusal(pages[2])  # the 3rd in the minute, over 2
    finally:
        for page in pages:
            page.close()
