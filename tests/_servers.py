"""Test servers in subprocesses, for every tests directory (tests/ is on ``sys.path`` through
tests/conftest.py, as for ``_graphs``): free ports, waiting for a server to listen, and a
server whose log goes to a temporary file."""

from __future__ import annotations

import socket
import subprocess
import tempfile
import time


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for_port(port: int, timeout: float = 60.0, proc: subprocess.Popen | None = None,
                  poll: float = 0.1) -> None:
    """Block until something accepts connections on 127.0.0.1:``port``; fail at once when the
    server ``proc`` (if given) has exited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the server exited with {proc.returncode} before it listened "
                                 f"on port {port}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(poll)
    raise TimeoutError(f"nothing listens on port {port} after {timeout:.0f} s")


def start_server(cmd: list, **kwargs) -> subprocess.Popen:
    """Start a server whose output (stdout and stderr) goes to a temporary file, read back by
    :func:`stop_server`. Not a pipe: nobody reads a pipe while the test runs, and once a loaded
    server has logged 64 KiB (its event-loop stall warnings carry stacks) its next log call
    blocks and the server hangs."""
    log = tempfile.TemporaryFile(mode="w+", encoding="utf-8")
    proc = subprocess.Popen([str(c) for c in cmd], stdout=log, stderr=subprocess.STDOUT,
                            text=True, **kwargs)
    proc.log_file = log
    return proc


def stop_server(proc: subprocess.Popen, timeout: float = 20.0) -> str:
    """Terminate a server started by :func:`start_server` (killed if it has not stopped after
    ``timeout`` s); its log."""
    proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    with proc.log_file as log:
        log.seek(0)
        return log.read()
