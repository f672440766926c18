"""Small pieces every view uses: the stylesheet, HTML panes, alerts and the error boundary."""

from __future__ import annotations

import functools
import logging

import panel as pn

from app.render.text import as_markdown
from app.server.resources import ASSETS

log = logging.getLogger(__name__)

__all__ = ["ASSETS", "CSS", "alert", "callback", "html_pane", "invisible", "set_alert"]


def _read_css() -> str:
    try:
        return (ASSETS / "style.css").read_text()
    except OSError:
        return ""


#: The project's stylesheet; given to every HTML pane (each renders in its own shadow root).
CSS = _read_css()


def html_pane(obj: str = "", **kwargs) -> pn.pane.HTML:
    """An HTML pane for markup *we* write; user text goes through
    ``app.render.text.as_html`` first."""
    return pn.pane.HTML(obj, stylesheets=[CSS], **kwargs)


def invisible(params: dict, css: str) -> dict:
    """``params`` of a zero-size bridge component (a JSComponent that only runs its script),
    with the stylesheet ``css`` it applies unless one is given."""
    return {"css": css, "width": 0, "height": 0, "margin": 0, **params}


def alert(kind: str, css: str, **kwargs) -> pn.pane.Alert:
    return pn.pane.Alert("", alert_type=kind, visible=False, css_classes=[css],
                         sizing_mode="stretch_width", margin=(4, 10), **kwargs)


def set_alert(pane: pn.pane.Alert, text: str, kind: str | None = None) -> None:
    """Show plain ``text`` (escaped: it may quote user input) or hide the alert when empty;
    ``kind`` changes its type ("info", "success", "warning", "danger")."""
    # one update, so the browser re-lays out once (text and visibility together)
    changes = {"object": as_markdown(text) if text else "", "visible": bool(text)}
    if kind is not None:
        changes["alert_type"] = kind
    pane.param.update(**changes)


def callback(method):
    """The one error boundary of a view's callback: log the traceback, tell the page in plain
    words (``state.ui_error``), never raise into the server."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except Exception as exc:  # a callback must never break the session
            log.exception("%s.%s failed", type(self).__name__, method.__name__)
            self.state.ui_error = (f"Something went wrong in the page ({type(exc).__name__}: "
                                   f"{exc}); the server log has the details. The inputs are "
                                   "kept: try again or reload the page.")
    return wrapper
