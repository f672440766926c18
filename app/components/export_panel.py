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

__all__ = ["FORMATS", "ExportPanel", "file_stems", "name_figures"]

#: The formats the browser can draw a figure in, as (format, button label).
FORMATS = (("png", "Export all figures: PNG"), ("svg", "Export all figures: SVG"))

#: The exporter, run in the browser with ``cb_data = {format, zip}``. The ``args`` are
#: ``figures`` (the Bokeh figures), ``stems`` (their file names without the extension), ``zip_name``
#: (the archive's name without the extension), ``hidpi`` and ``status`` (a Div rendering text,
#: never markup). A figure without a view on this page, or drawn 0 px wide (hidden), is skipped
#: and named in the status line.
EXPORT_JS = r"""
const fmt = cb_data.format;
const as_zip = Boolean(cb_data.zip);
const button = cb_obj;
const index = (cb_context != null && cb_context.index != null) ? cb_context.index : Bokeh.index;

const CRC_TABLE = new Uint32Array(256);
for (let n = 0; n < 256; n++) {
  let c = n;
  for (let k = 0; k < 8; k++) { c = (c & 1) ? (0xEDB88320 ^ (c >>> 1)) : (c >>> 1); }
  CRC_TABLE[n] = c >>> 0;
}
const crc32 = (bytes) => {
  let c = 0xFFFFFFFF;
  for (let i = 0; i < bytes.length; i++) { c = CRC_TABLE[(c ^ bytes[i]) & 0xFF] ^ (c >>> 8); }
  return (c ^ 0xFFFFFFFF) >>> 0;
};
// A zip archive with every entry stored (method 0): local headers, data, central directory.
const make_zip = (files) => {
  const enc = new TextEncoder();
  const now = new Date();
  const time = (now.getHours() << 11) | (now.getMinutes() << 5) | (now.getSeconds() >> 1);
  const date = ((now.getFullYear() - 1980) << 9) | ((now.getMonth() + 1) << 5) | now.getDate();
  const parts = [], central = [];
  let offset = 0;
  for (const {name, bytes} of files) {
    const fname = enc.encode(name);
    const crc = crc32(bytes);
    const local = new DataView(new ArrayBuffer(30));
    local.setUint32(0, 0x04034b50, true);
    local.setUint16(4, 20, true);
    local.setUint16(10, time, true);
    local.setUint16(12, date, true);
    local.setUint32(14, crc, true);
    local.setUint32(18, bytes.length, true);
    local.setUint32(22, bytes.length, true);
    local.setUint16(26, fname.length, true);
    parts.push(local, fname, bytes);
    const entry = new DataView(new ArrayBuffer(46));
    entry.setUint32(0, 0x02014b50, true);
    entry.setUint16(4, 20, true);
    entry.setUint16(6, 20, true);
    entry.setUint16(12, time, true);
    entry.setUint16(14, date, true);
    entry.setUint32(16, crc, true);
    entry.setUint32(20, bytes.length, true);
    entry.setUint32(24, bytes.length, true);
    entry.setUint16(28, fname.length, true);
    entry.setUint32(42, offset, true);
    central.push(entry, fname);
    offset += 30 + fname.length + bytes.length;
  }
  const size = central.reduce((s, p) => s + p.byteLength, 0);
  const end = new DataView(new ArrayBuffer(22));
  end.setUint32(0, 0x06054b50, true);
  end.setUint16(8, files.length, true);
  end.setUint16(10, files.length, true);
  end.setUint32(12, size, true);
  end.setUint32(16, offset, true);
  return new Blob([...parts, ...central, end], {type: "application/zip"});
};
const save = (blob, filename) => {
  const url = URL.createObjectURL(blob);
  const link = document.createElement("a");
  link.href = url;
  link.download = filename;
  link.style.display = "none";
  document.body.appendChild(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60000);
};
const pause = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

return (async () => {
  const saved = [], skipped = [], files = [];
  button.disabled = true;
  status.text = `Exporting ${figures.length} figures as ${fmt.toUpperCase()} ...`;
  try {
    for (let k = 0; k < figures.length; k++) {
      const filename = `${stems[k]}.${fmt}`;
      const view = index.find_one(figures[k]);
      if (view == null || !(view.bbox.width > 0 && view.bbox.height > 0)) {
        skipped.push(filename);
        continue;
      }
      const blob = await view.export(fmt, hidpi).to_blob();
      if (as_zip) {
        files.push({name: filename, bytes: new Uint8Array(await blob.arrayBuffer())});
      } else {
        if (saved.length > 0) { await pause(250); }  // one download at a time
        save(blob, filename);
      }
      saved.push(filename);
    }
    let text;
    if (as_zip && files.length > 0) {
      const archive = `${zip_name}-${fmt}.zip`;
      save(make_zip(files), archive);
      text = `Saved ${saved.length} figures as ${fmt.toUpperCase()} in ${archive}.`;
    } else {
      text = `Saved ${saved.length} figures as ${fmt.toUpperCase()}` +
             (saved.length > 0 ? `: ${saved.join(", ")}.` : ".");
    }
    if (skipped.length > 0) {
      text += ` Not on screen, so not exported: ${skipped.join(", ")}.`;
    }
    status.text = text;
  } catch (err) {
    console.error(err);
    status.text = `Export failed after ${saved.length} figures: ${err}`;
  } finally {
    button.disabled = false;
  }
  return saved;
})();
"""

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
