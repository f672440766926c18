"""One fix to Bokeh's painting, installed by an invisible element of the page.

Bokeh 3.9 rewrites the position stylesheet of every renderer (axes, grids, legends, labels,
glyphs) on each paint even when its text is unchanged; each rewrite invalidates the style of
the plot's shadow tree, and the next guide's read of a computed style or a bounding box then
forces a whole style and layout pass. The patch skips a rewrite to the same text, which
changes nothing that is drawn (``app/components/js/paint_patch.js``).
"""

from __future__ import annotations

import param
from panel.custom import JSComponent

from app.components.js import read_js

__all__ = ["PaintPatch"]


class PaintPatch(JSComponent):
    """Invisible; ``patched`` becomes True in the browser once Bokeh's stylesheets are patched."""

    patched = param.Boolean(default=False, doc="browser → server: the patch is installed")

    _esm = read_js("paint_patch.js")

    def __init__(self, **params):
        params.setdefault("visible", False)  # still rendered, never laid out
        super().__init__(**params)
