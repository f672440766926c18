"""Presenter mode: large type, thick lines and the graph beside one large plot, for a projector.

Three parts, each doing one thing:

* :func:`presenter_styles` scales the Bokeh figures of :class:`~app.render.figures.TimeFigures`
  (fonts, line widths, marker sizes, heights; CSS cannot reach inside a canvas) and restores
  the exact original values; every renderer is kept.
* ``assets/presenter.css`` holds the page's rules, written for a body with the classes
  ``presenter`` and ``presenter-<plot>``; :class:`PresenterBridge`, a small JS component, sets
  those classes on ``<body>`` and copies the rules that match into every shadow root (Panel
  renders each model in one, where a document stylesheet does not reach).
* :class:`PresenterToggle` is the toggle and the choice of the large plot; ``?presenter=1``
  (:func:`presenter_from_args`) turns it on at load.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Mapping

import panel as pn
import param
from bokeh.models import Glyph, GlyphRenderer
from panel.custom import JSComponent

from app.components.js import read_js
from app.components.widgets import ASSETS, invisible
from app.server.sharing import query_value

log = logging.getLogger(__name__)

__all__ = ["ABOVE_EXTRA", "ABOVE_THE_PLOT", "FONT_SCALE", "LINE_SCALE", "MARKER_SCALE",
           "MIN_PLOT_HEIGHT", "PLOTS", "PRESENTER_CSS", "fit_height", "large_figures",
           "PresenterBridge", "PresenterToggle", "presenter_figures", "presenter_from_args",
           "presenter_plot_from_args", "presenter_styles"]

FONT_SCALE = 1.5
LINE_SCALE = 1.75
MARKER_SCALE = 1.5
HEIGHT_SCALE = 1.45
#: The large plot's height leaves this much of the window (px) to the header, the run's
#: status and the plot's heading above it, so the whole plot is on the first screen.
ABOVE_THE_PLOT = 230
#: ... and this much more for a view with a row of inputs above its figure (the γ list,
#: the replay's player, the graph's mode buttons).
ABOVE_EXTRA = {"comparison": 100, "replay": 110, "relative": 40, "graph": 50}
#: ... but it is never made lower than this (px).
MIN_PLOT_HEIGHT = 200
#: The views one can show large beside the graph: the time plots (CSS class ``block-<plot>``),
#: the comparison, the replay and the theorems (a story step may point at each).
PLOTS = ("errors", "gains", "relative", "effort", "comparison", "replay", "theorem")
#: The figure of a view whose TimeFigures attribute has another name (the theorems: none).
_FIGURE_OF = {"replay": "agents", "theorem": None}
_TRUE = ("1", "true", "yes", "on")
_FONT = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*(px|pt|em|rem)\s*$")
_GLYPH_SLOTS = ("glyph", "selection_glyph", "nonselection_glyph", "hover_glyph", "muted_glyph")
_LEGEND_SIZES = ("glyph_height", "glyph_width", "label_height", "label_width")


def _read(name: str) -> str:
    try:
        return (ASSETS / name).read_text()
    except OSError:
        log.warning("assets/%s is missing: presenter mode scales the plots only", name)
        return ""


#: The page's presenter rules (see the module docstring).
PRESENTER_CSS = _read("presenter.css")


# --------------------------------------------------------------------------- the figures
def presenter_figures(figs, extra: Iterable = ()) -> list:
    """Every figure of a :class:`~app.render.figures.TimeFigures` (relative states included), then
    the ``extra`` ones."""
    out = [figs.gains, figs.errors, figs.effort, figs.comparison, figs.agents]
    out += [fig for fig, _source, _cursor in figs.relative]
    return out + list(extra)


def _font(value, scale: float):
    if isinstance(value, str):
        m = _FONT.match(value)
        if m:
            size = float(m.group(1)) * scale
            return f"{size:.4g}{m.group(2)}"
    return None


def _number(value, scale: float, integral: bool = False):
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return int(round(value * scale)) if integral else float(value * scale)
    return None


def _scaled(model) -> dict:
    """{property: scaled value} of one model (only properties holding plain values)."""
    out = {}
    for name in sorted(model.properties()):
        if not (name.endswith(("text_font_size", "line_width")) or name in _LEGEND_SIZES
                or name == "size"):
            continue
        value = getattr(model, name)
        if name.endswith("text_font_size"):
            new = _font(value, FONT_SCALE)
        elif name.endswith("line_width"):
            new = _number(value, LINE_SCALE)
        elif name == "size" and isinstance(model, Glyph):
            new = _number(value, MARKER_SCALE)
        elif name in _LEGEND_SIZES:
            new = _number(value, FONT_SCALE, integral=True)
        else:
            continue
        if new is not None:
            out[name] = new
    return out


def _models(fig) -> Iterable:
    yield fig
    if fig.title is not None:
        yield fig.title
    yield from fig.axis
    yield from fig.legend
    for renderer in fig.renderers:
        if isinstance(renderer, GlyphRenderer):
            for slot in _GLYPH_SLOTS:
                glyph = getattr(renderer, slot, None)
                if isinstance(glyph, Glyph):
                    yield glyph
    for place in ("center", "above", "below", "left", "right"):
        yield from getattr(fig, place)


def presenter_styles(figs, on: bool, extra: Iterable = ()) -> None:
    """Presenter sizes on every figure of ``figs`` and ``extra`` (more figures, e.g. the
    network editor's) when ``on``, or their own sizes back.

    Fonts ×FONT_SCALE, line widths ×LINE_SCALE, markers ×MARKER_SCALE, and the heights of
    the ``figs`` (not of ``extra``) ×HEIGHT_SCALE.
    The original values are kept on ``figs`` and put back exactly; calling it again with the
    same ``on`` changes nothing, except that figures built since (a new relative-state
    figure) get the presenter sizes too. Renderers are neither added nor removed."""
    saved: dict = figs.__dict__.setdefault("_presenter_saved", {})
    if not on:
        for model, original in saved.values():
            model.update(**original)
        saved.clear()
        return
    # taller: the time plots, not the extra figures (their panes may have a fixed height)
    taller = {id(fig) for fig in presenter_figures(figs)}
    for fig in presenter_figures(figs, extra):
        for model in _models(fig):
            if id(model) in saved:
                continue
            changes = _scaled(model)
            if model is fig and id(fig) in taller and isinstance(fig.height, int):
                changes["height"] = int(round(fig.height * HEIGHT_SCALE))
            if changes:
                saved[id(model)] = (model, {k: getattr(model, k) for k in changes})
                model.update(**changes)


def large_figures(figs, plot: str) -> list:
    """The figures of ``figs`` that presenter mode shows large for ``plot`` (every
    relative-state figure for "relative")."""
    if plot == "relative":
        return [fig for fig, _source, _cursor in figs.relative]
    name = _FIGURE_OF.get(plot, plot)
    return [] if name is None else [getattr(figs, name)]


def _fitted(height: int, window_height: int, extra_above: int) -> int:
    """``height``, lowered to what the window leaves below the view's heading, never under
    :data:`MIN_PLOT_HEIGHT`."""
    above = ABOVE_THE_PLOT + extra_above
    return min(height, max(MIN_PLOT_HEIGHT, window_height - above))


def fit_height(figs, plot: str, window_height: int, extra: Iterable = ()) -> None:
    """Make the large ``plot``'s figures no taller than ``window_height`` (the browser
    window's, CSS px) allows below :data:`ABOVE_THE_PLOT` (and the view's
    :data:`ABOVE_EXTRA`): between :data:`MIN_PLOT_HEIGHT`
    and their presenter height. The ``extra`` figures (the graph's drawing, shown beside or
    below the large plot) get no more than the window less :data:`ABOVE_THE_PLOT` either.
    Call after ``presenter_styles(figs, True, extra)``; presenter off puts the original
    heights back as before."""
    saved: dict = figs.__dict__.get("_presenter_saved", {})
    large = {id(fig) for fig in large_figures(figs, plot)}
    for fig in presenter_figures(figs):
        if id(fig) not in saved or "height" not in saved[id(fig)][1]:
            continue
        full = int(round(saved[id(fig)][1]["height"] * HEIGHT_SCALE))
        height = full
        if window_height > 0 and id(fig) in large:
            height = _fitted(full, window_height, ABOVE_EXTRA.get(plot, 0))
        if fig.height != height:
            fig.height = height
    for fig in extra:
        entry = saved.get(id(fig))
        if entry is None or not isinstance(fig.height, int):
            continue  # presenter_styles saved it: presenter off restores its height
        own = entry[1].setdefault("height", fig.height)
        height = own if window_height <= 0 else _fitted(own, window_height,
                                                         ABOVE_EXTRA["graph"])
        if fig.height != height:
            fig.height = height


# --------------------------------------------------------------------------- the URL flag
def presenter_from_args(args: Mapping | None) -> bool:
    """Whether ``?presenter=1`` (or true / yes / on, or a plot name) asks for presenter mode;
    ``args`` is ``pn.state.session_args`` ({name: [bytes, …]})."""
    value = query_value(args, "presenter")
    return value in _TRUE or value in PLOTS


def presenter_plot_from_args(args: Mapping | None) -> str | None:
    """The large plot a link asks for, ``?presenter=gains`` or ``?plot=gains``; None if none
    (or not one of :data:`PLOTS`)."""
    for key in ("presenter", "plot"):
        value = query_value(args, key)
        if value in PLOTS:
            return value
    return None


# --------------------------------------------------------------------------- the page
class PresenterBridge(JSComponent):
    """Invisible: puts ``presenter`` and ``presenter-<plot>`` on ``<body>`` while ``active``
    and mirrors the rules of ``css`` that match the body into every shadow root."""

    active = param.Boolean(default=False)  # not `on`: model.on() is the JS event API
    plot = param.String(default="errors")
    css = param.String(default="")
    applied = param.String(default="", doc="browser → server: the body's presenter classes")
    window_height = param.Integer(default=0, doc="browser → server: the window's inner height")
    reveal = param.String(default="", doc="server → browser: a figure's name or a CSS selector "
                                          "to scroll whole into sight at each pulse")
    pulse = param.Integer(default=0, doc="server → browser: scroll ``reveal`` into sight now")

    _esm = read_js("presenter_bridge.js")

    def __init__(self, **params):
        super().__init__(**invisible(params, PRESENTER_CSS))


class PresenterToggle(pn.viewable.Viewer):
    """The "Presenter mode" toggle, the choice of the large plot, and what they switch."""

    on = param.Boolean(False, doc="presenter mode is on")
    plot = param.Selector(default="errors", objects=list(PLOTS),
                          doc="the plot shown large beside the graph")

    def __init__(self, figs=None, extra_figures: Iterable = (), **params):
        super().__init__(**params)
        self.figs = figs
        self.extra_figures = list(extra_figures)
        self.toggle = pn.widgets.Toggle.from_param(self.param.on, label="Presenter mode",
                                                   color="primary",
                                                   css_classes=["presenter-toggle"],
                                                   sizing_mode="stretch_width")
        self.plot_select = pn.widgets.Select.from_param(
            self.param.plot, label="Large plot", css_classes=["presenter-plot"],
            sizing_mode="stretch_width")
        self.bridge = PresenterBridge(active=self.on, plot=self.plot)
        self.param.watch(self._on_change, ["on", "plot"])
        self.bridge.param.watch(self._on_change, ["window_height"])
        if self.on:
            self._on_change()

    def __panel__(self):
        return pn.Column(self.toggle, self.plot_select, self.bridge, sizing_mode="stretch_width",
                         css_classes=["presenter-controls"])

    def _on_change(self, *events) -> None:
        try:
            self._style()
        except Exception:  # a view must never break the session
            log.exception("presenter mode could not be switched")
        try:  # the page's classes follow even if the figures could not be restyled
            self.bridge.param.update(active=self.on, plot=self.plot)
        except Exception:
            log.exception("presenter mode could not be switched")

    def _style(self) -> None:
        """The figures' presenter sizes, written as the network editor writes its models:
        Panel runs a click that comes while another change of the page is pending (a
        story picked and started at once, the page's own reports) without the document
        lock, where Bokeh refuses a model's change made outside ``pn.io.unlocked``."""
        if self.figs is None:
            return
        with pn.io.unlocked():
            presenter_styles(self.figs, self.on, self.extra_figures)
            if self.on:
                fit_height(self.figs, self.plot, self.bridge.window_height, self.extra_figures)

    def reveal(self, refused: bool = False, story_step: bool = False) -> None:
        """In presenter mode, scroll into sight the view a ``story_step`` points at (the
        page's ``.story-focus``), else the large plot whole, or the run's status when its
        inputs were ``refused`` (at 150 % zoom the window is 480 px high, and the page kept
        the scroll of the view shown before)."""
        if not self.on:
            return
        figures = ([] if refused or story_step or self.figs is None
                   else large_figures(self.figs, self.plot))
        what = (".story-focus" if story_step else ".status-panel" if refused else
                figures[0].name if figures and figures[0].name else ".theorem-card")
        self.bridge.param.update(reveal=what, pulse=self.bridge.pulse + 1)

    def follow(self, story) -> None:
        """Show large the plot a story's step points at (a step on the graph or the theorems
        keeps the plot shown: the graph is always beside it)."""
        def on_focus(event) -> None:
            if event.new in PLOTS and event.new != self.plot:
                self.plot = event.new
        story.param.watch(on_focus, ["focus"])

    def restyle(self) -> None:
        """Give figures built since (a new relative-state figure) the presenter sizes."""
        if self.on:
            self._style()
