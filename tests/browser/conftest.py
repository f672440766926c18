"""Browser-test infrastructure: Debian's Chromium (never `playwright install`) and the app server.

* ``browser_type_launch_args`` points pytest-playwright at /usr/bin/chromium with the flags of
  shared/notes/browser-testing.md (no background networking on this closed network).
* ``app_server`` serves ``create_app`` with ``pn.serve(..., threaded=True)`` on a free port, once
  per test session, after warming the numba kernels the way ``app/app_hooks.py`` does; each
  browser page is a new session whose server-side ``Dashboard`` is kept in ``app_server.sessions``
  so tests can wait on it deterministically.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from _support import ARTIFACTS, free_port, wait_for_port

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):  # pytest-playwright hook
    if not CHROMIUM.exists():
        # A failure, not a skip: the browser tests are part of the suite CI must pass.
        pytest.fail("the browser tests need Debian's /usr/bin/chromium: run `make chromium` "
                    "(or `make test`, which installs it)", pytrace=False)
    return {**browser_type_launch_args, "executable_path": str(CHROMIUM),
            "args": CHROMIUM_FLAGS}


@pytest.fixture(scope="session")
def browser_context_args(browser_context_args):  # pytest-playwright hook
    return {**browser_context_args, "viewport": {"width": 1600, "height": 1000}}


class AppServer:
    """The running test server: its URL and the dashboards of the sessions it served."""

    def __init__(self, url: str, port: int):
        self.url, self.port = url, port
        self.sessions: list = []

    def latest(self, timeout: float = 30.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.sessions:
                return self.sessions[-1]
            time.sleep(0.05)
        raise TimeoutError("no session was created")


@pytest.fixture(scope="session")
def app_server() -> Iterator[AppServer]:
    import panel as pn

    from app import app_hooks
    from app.dashboard import create_app

    app_hooks.on_server_loaded(None)  # compile / load the kernels before the first page
    port = free_port()
    server = AppServer(f"http://127.0.0.1:{port}/app", port)

    def session():
        template = create_app()
        server.sessions.append(template.dashboard)
        return template

    handle = pn.serve({"app": session}, port=port, address="127.0.0.1", threaded=True,
                      show=False, websocket_origin=[f"127.0.0.1:{port}", f"localhost:{port}"])
    wait_for_port(port)
    yield server
    for dash in server.sessions:
        dash.state.close()
    handle.stop()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
