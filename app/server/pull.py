"""A page's pull, serialised off the server's event loop.

Bokeh answers a browser's PULL-DOC-REQ (a page's first message) by serialising the whole
document on the event loop while it holds the session's document lock: for a page of about
700 models that was the longest stall left in a scripted session (RESULTS.md, section 10).
Here the lock is held just the same, so nothing changes the document meanwhile (a served
document is changed under that lock: Bokeh's callbacks, the browser's events, Panel's updates
from other threads, which it schedules as callbacks); only the serialising runs on
:data:`PULLS`, and the loop goes on serving the other pages.
"""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

from bokeh.server.session import ServerSession, _needs_document_lock

__all__ = ["PULLS", "install"]

#: One pull at a time: two would only share the GIL.
PULLS = ThreadPoolExecutor(max_workers=1, thread_name_prefix="page-pull")
_INSTALLED = "_consensus_pull_off_loop"


def install() -> None:
    """Make ``ServerSession``'s pull handler serialise on :data:`PULLS` (once)."""
    if getattr(ServerSession._handle_pull, _INSTALLED, False):
        return
    reply = ServerSession._handle_pull.__wrapped__  # Bokeh's body, without its lock wrapper

    async def handle_pull(self, message, connection):
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(PULLS, reply, self, message, connection)

    locked = _needs_document_lock(handle_pull)
    setattr(locked, _INSTALLED, True)
    ServerSession._handle_pull = locked
