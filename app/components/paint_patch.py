"""Fixes to Bokeh's painting (and one to FilePond's), installed by an invisible element in the
page's first root, so before any figure paints (``app/components/js/paint_patch.js``):

* Bokeh 3.9 rewrites the position stylesheet of every renderer on each paint even when its
  text is unchanged, and each rewrite forces a style and layout pass at the next read: a
  rewrite to the same text is skipped;
* its ``--bk-*`` CSS lookups of line, fill, text and hatch values answer ``''``, what they
  return while nothing on the page defines such a variable (tests/app/test_paint_patch.py);
* a re-layout's stylesheet writes are held and only changed text is written at its end;
* FilePond's frame loop (the scenario drop zone's library) is parked until the drop zone is
  asked for, so an idle page requests no animation frames.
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
