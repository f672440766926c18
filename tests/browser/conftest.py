"""Browser-test infrastructure: Debian's Chromium (never `playwright install`) and the app server.

* ``browser_type_launch_args`` points pytest-playwright at /usr/bin/chromium with the flags of
  shared/notes/browser-testing.md (no background networking on this closed network).
* ``app_server`` serves ``create_app`` with ``pn.serve(..., threaded=True)`` on a free port, once
  per test session, after warming the numba kernels the way ``app/app_hooks.py`` does; each
  browser page is a new session whose server-side ``Dashboard`` is kept in ``app_server.sessions``
  so tests can wait on it deterministically.
* The server's event loop carries the lag monitor (``app/server/lag_monitor.py``, installed with the
  first session, as ``app_hooks.on_session_created`` does): every browser test fails when the
  loop stalled for more than :data:`MAX_STALL` seconds computing while it ran (a compile, a
  simulation, a theorem check, our own code on the loop), and says where the loop was.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from _support import ARTIFACTS, free_port, wait_for_port

CHROMIUM = Path("/usr/bin/chromium")
#: s: the longest the server's event loop may stall during a browser test.
MAX_STALL = 1.0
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
    from app.components.dashboard import create_app
    from app.components.page import use_local_panel_dist
    from app.server import lag_monitor, pull
    from app.state.warmup import KERNELS

    app_hooks.on_server_loaded(None)  # compile / load the kernels before the first page
    pull.install()  # as on_server_loaded does for a served app: a page's pull off the loop
    KERNELS.wait()
    port = free_port()
    server = AppServer(f"http://127.0.0.1:{port}/app", port)

    def session():
        lag_monitor.install()  # this runs on the server's event loop (once per loop)
        # as app/main.py: a session built for a late websocket must not name Panel's CDN
        use_local_panel_dist(pn.state.curdoc)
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


@pytest.fixture(autouse=True)
def event_loop_never_stalls(request):
    """Fail the test if a served event loop stalled over MAX_STALL while it ran computing (a
    compile, a simulation, a SARE or theorem check on the loop, any of our own code), saying
    where the loop was. Longer stalls inside Bokeh/Panel's own document work (building,
    serialising, re-indexing a page: done on the loop for every session, not ours to move)
    are reported as warnings; the bench measures them."""
    from app.server import lag_monitor

    since = time.monotonic()
    yield
    long = [s for s in lag_monitor.stalls(since) if s.seconds > MAX_STALL]
    ongoing = lag_monitor.worst_stall(time.monotonic())  # still stalled now
    if ongoing is not None and ongoing.seconds > MAX_STALL:
        long.append(ongoing)
    for stall in (s for s in long if not lag_monitor.computing(s.stack)):
        last = [line.strip() for line in stall.stack.splitlines() if line.strip()][-2:]
        request.node.warn(pytest.PytestWarning(
            f"Bokeh/Panel document work stalled the event loop for {stall.seconds:.2f} s "
            f"(in {' / '.join(last)})"))
    bad = [s for s in long if lag_monitor.computing(s.stack)]
    if bad:
        worst = max(bad, key=lambda s: s.seconds)
        pytest.fail(f"the server's event loop stalled for {worst.seconds:.2f} s during this "
                    f"test (at most {MAX_STALL:g} s) computing; the loop was in:\n"
                    f"{worst.stack}", pytrace=False)


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
