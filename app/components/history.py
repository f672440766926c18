"""Browser history for the page: one entry per settled change, Back/Forward reported back.

Panel's ``pn.state.location`` pushes a history entry for every change of its ``search`` and
does not listen to ``popstate``, so Back would change the address bar and nothing else. This
small component does both halves: :meth:`HistoryBridge.record` pushes (or replaces) an entry,
and when the user steps through history the entry's query arrives in ``popped``.
"""

from __future__ import annotations

import itertools

import param
from panel.custom import JSComponent

from app.components.js import read_js

__all__ = ["HistoryBridge"]

_counter = itertools.count()


class HistoryBridge(JSComponent):
    """An invisible element that owns the page's history entries."""

    command = param.String(default="", doc="server → browser: 'push|replace <n> ?query'")
    popped = param.String(default="", doc="browser → server: '<n> ?query' after Back/Forward")

    _esm = read_js("history_bridge.js")

    def __init__(self, **params):
        params.setdefault("visible", False)  # still rendered and listening, never laid out
        super().__init__(**params)

    def record(self, query: str, *, push: bool = True) -> None:
        """Make ``query`` (``?s=…``) the address: a new entry (``push``) or the current one."""
        self.command = f"{'push' if push else 'replace'} {next(_counter)} {query}"

    @property
    def popped_query(self) -> str:
        """The query of the entry Back/Forward reached ('' before any)."""
        return self.popped.split(" ", 1)[1] if " " in self.popped else ""
