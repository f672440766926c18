"""One click exports every figure of the page as PNG or SVG, drawn by the browser itself.

Nothing runs on the server: each figure's BokehJS view paints itself onto an off-screen canvas
layer of the chosen backend (``PlotView.export("png" | "svg", hidpi)`` returns a
``CanvasLayer``; its ``to_blob()`` gives ``image/png`` from a ``<canvas>`` or ``image/svg+xml``
from Bokeh's canvas-to-SVG context). It is what the figures' own *Save* tool does for one PNG
(``SaveToolView._export`` in BokehJS 3), for all of them and in either format. No Selenium, no
``bokeh.io.export_png``, no extra JavaScript library: the optional ``.zip`` is written by a few
lines below (entries *stored*: a PNG is compressed already).

The files are named from the figures' ``name``: ``gains_figure`` becomes
``consensus-gains.png`` (prefix ``consensus-``, the word ``_figure`` dropped, anything but
``[a-z0-9]`` turned into ``-``), so a file name never holds text typed by a user.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import panel as pn
from bokeh.models import CustomJS, Div

from app.components.js import read_js

__all__ = ["FORMATS", "ExportPanel", "file_stems", "name_figures"]

#: The formats the browser can draw a figure in, as (format, button label).
FORMATS = (("png", "Export all figures: PNG"), ("svg", "Export all figures: SVG"))

#: The exporter, run in the browser with ``cb_data = {format, zip}``. The ``args`` are
#: ``figures`` (the Bokeh figures), ``stems`` (their file names without the extension), ``zip_name``
#: (the archive's name without the extension), ``hidpi`` and ``status`` (a Div rendering text,
#: never markup). A figure without a view on this page, or drawn 0 px wide (hidden), is skipped
#: and named in the status line.
EXPORT_JS = read_js("export_figures.js")

#: The buttons' own callback: the shared exporter with this button's format.
_CLICK_JS = "exporter.execute(source, {format: FORMAT, zip: as_zip.active});"


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _title_text(fig) -> str:
    title = getattr(fig, "title", None)
    text = getattr(title, "text", title)
    return text if isinstance(text, str) else ""


def name_figures(figures: Sequence) -> None:
    """Give each figure without a ``name`` a stable one, in place: ``<title>_figure`` from its
    title's text, else ``figure_<k>`` (its place in the list, from 1).

    Every figure of :class:`~app.render.figures.TimeFigures` and the network editor's already has
    one (``gains_figure``, ..., ``network_figure``), so this only names figures added later.
    """
    for k, fig in enumerate(figures, start=1):
        if not fig.name:
            stem = _slug(_title_text(fig)).replace("-", "_")
            fig.name = f"{stem}_figure" if stem else f"figure_{k}"


def file_stems(figures: Sequence, prefix: str = "consensus") -> list[str]:
    """One file name (no extension) per named figure, unique in the list:
    ``prefix-<name less the word _figure>``, only ``[a-z0-9-]``; a repeated one gets ``-2``,
    ``-3``."""
    stems: list[str] = []
    for k, fig in enumerate(figures, start=1):
        base = re.sub(r"_figure(?=_|$)", "", fig.name or f"figure_{k}")
        stem = "-".join(s for s in (_slug(prefix), _slug(base) or f"figure-{k}") if s)
        candidate, n = stem, 1
        while candidate in stems:
            n += 1
            candidate = f"{stem}-{n}"
        stems.append(candidate)
    return stems


class ExportPanel(pn.viewable.Viewer):
    """Buttons that download every given figure as PNG or SVG, drawn in the browser.

    Parameters
    ----------
    figures : sequence of bokeh figures, or a callable returning one
        What to export, in this order. A callable is asked again by :meth:`refresh`
        (figures built later, e.g. one more relative-state plot, are then included).
        Figures without a ``name`` get one (:func:`name_figures`); the file names follow
        from the names (:func:`file_stems`).
    prefix : str
        Start of every file name (``consensus`` gives ``consensus-gains.png``).
    as_zip : bool
        Initial state of the *one .zip file* box: one archive instead of one download per
        figure (browsers ask once before a page downloads several files).
    hidpi : bool
        PNGs at the screen's pixel density (``devicePixelRatio`` × the figure's size on the
        page); False gives exactly the size on the page.

    A figure not shown on the page (no view, or 0 px wide) is skipped and named in the
    status line. Only the browser works: a click sends nothing to the server.
    """

    def __init__(self, figures: Sequence | Callable[[], Iterable], *, prefix: str = "consensus",
                 as_zip: bool = True, hidpi: bool = True, **params: Any):
        super().__init__(**params)
        self._source = figures
        self.prefix = prefix
        self.hidpi = bool(hidpi)
        self.figures: list = []
        self.stems: list[str] = []
        self.status = Div(text="", render_as_text=True, name="export_status",
                          css_classes=["export-status"], sizing_mode="stretch_width",
                          styles={"font-size": "12px"})  # the theme's colour (dark too)
        self.callback = CustomJS(args={}, code=EXPORT_JS)
        self.zip_box = pn.widgets.Checkbox(label="One .zip file", value=bool(as_zip),
                                           css_classes=["export-zip"])
        self.buttons = {}
        for fmt, label in FORMATS:
            button = pn.widgets.Button(label=label, css_classes=[f"export-{fmt}"],
                                       sizing_mode="stretch_width")
            button.js_on_click(args={"exporter": self.callback, "as_zip": self.zip_box},
                               code=_CLICK_JS.replace("FORMAT", repr(fmt)))
            self.buttons[fmt] = button
        self.refresh()
        self._layout = pn.Column(*self.buttons.values(), self.zip_box,
                                 pn.pane.Bokeh(self.status, sizing_mode="stretch_width"),
                                 sizing_mode="stretch_width", css_classes=["export-panel"])

    def refresh(self) -> None:
        """Take the figures again (from the callable, if one was given), name the unnamed ones
        and hand them, with their file names, to the browser's exporter (a message to the page
        only when the list changed). Call it when figures are added or dropped."""
        source = self._source() if callable(self._source) else self._source
        figures = list(source)
        name_figures(figures)
        stems = file_stems(figures, self.prefix)
        if [id(f) for f in figures] == [id(f) for f in self.figures] and stems == self.stems:
            return
        self.figures, self.stems = figures, stems
        self.callback.args = {"figures": figures, "stems": stems, "hidpi": self.hidpi,
                              "zip_name": "-".join(s for s in (_slug(self.prefix), "figures")
                                                   if s),
                              "status": self.status}

    def __panel__(self):
        return self._layout
