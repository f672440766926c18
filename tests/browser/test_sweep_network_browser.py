"""Served to a class (``--address 0.0.0.0``), the server listens on the network with the page's
own port only: after a sweep from the page, none of its Dask cluster's ports (scheduler, its
HTTP server, workers, nannies) faces the network (issue 21, item 4)."""

from __future__ import annotations

import ipaddress
import sys
from pathlib import Path

import psutil
import pytest
from _support import (
    JS_PANE_TEXT,
    REPO,
    free_port,
    open_page,
    start_server,
    stop_server,
    wait_for,
    wait_for_port,
)

pytestmark = pytest.mark.browser

PAGE = Path(__file__).with_name("sweep_page.py")


def listening(pid: int) -> list[tuple[int, str, int]]:
    """(pid, address, port) of the listening inet sockets of process ``pid`` and its children."""
    root = psutil.Process(pid)
    out = []
    for proc in [root, *root.children(recursive=True)]:
        try:
            out += [(proc.pid, c.laddr.ip, c.laddr.port)
                    for c in proc.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        except psutil.Error:
            continue
    return out


def test_only_the_page_port_faces_the_network_after_a_sweep(page):
    port = free_port()
    cmd = [str(Path(sys.executable).with_name("panel")), "serve", str(PAGE), "--port", str(port),
           "--address", "0.0.0.0", "--allow-websocket-origin", f"127.0.0.1:{port}"]
    server = start_server(cmd, cwd=REPO)
    try:
        wait_for_port(port, timeout=120)
        open_page(page, f"http://127.0.0.1:{port}/{PAGE.stem}")
        for css, value in ((".sweep-x-points", "2"), (".sweep-y-points", "1")):
            box = page.locator(f"{css} input")
            box.fill(value)
            box.press("Enter")
        page.wait_for_timeout(300)
        page.locator(".sweep-run button").click()
        wait_for(page, lambda: "Done" in (page.locator(".sweep-status").first.evaluate(
            JS_PANE_TEXT) or ""), "the sweep to finish", 240)
        sockets = listening(server.pid)
    finally:
        log = stop_server(server)
    # the cluster lives on in the server after the sweep: its scheduler and workers were seen
    assert len({pid for pid, _, _ in sockets}) >= 2, (sockets, log[-2000:])
    exposed = [(pid, ip, p) for pid, ip, p in sockets if not ipaddress.ip_address(ip).is_loopback]
    assert exposed == [(server.pid, "0.0.0.0", port)], exposed
