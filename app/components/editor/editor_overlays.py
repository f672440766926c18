"""What the network editor draws over its graph for other views (:class:`Overlays`, owned by
the editor's :class:`~app.components.editor.editor_view.EditorView`):

* node values in [0, 1] (the replay's deviation from the agents' average) as the nodes' fill,
  with a colour bar saying what the colour means;
* root groups (the root strongly connected components of a graph without a spanning tree) as
  one coloured halo per group under its nodes, and a one-line key;
* one highlighted arrow (a story's "delete this edge" step).

Every overlay is a few columns of the editor's own sources (``network_nodes``,
``network_edges``): the halos are a second scatter on the node source and the highlight is
the edge glyph's own colour / width / dash, so both follow a node while it is dragged.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import panel as pn
from bokeh.models import ColorBar, FixedTicker, LinearColorMapper
from bokeh.palettes import Purples256

__all__ = ["DEVIATION_PALETTE", "EDGE_MARK_COLOR", "ROOT_COLORS", "Overlays", "value_color"]

#: Node fill for a value v in [0, 1]: light (v = 0, at the average) to dark purple (v = 1).
#: Purple is none of the editor's other colours (agent blue, leader red, selection amber).
DEVIATION_PALETTE = tuple(reversed(Purples256[:224]))
#: One halo colour per root group (cycled): none is blue, red, amber or purple.
ROOT_COLORS = ("#2ca02c", "#17becf", "#8c564b", "#e377c2", "#bcbd22", "#7f7f7f")
EDGE_MARK_COLOR = "#ff7f0e"
EDGE_MARK_WIDTH = 6.0
HALO_SIZE_EXTRA = 18
DARK_LABEL, LIGHT_LABEL = "white", "#1a1a1a"


def value_color(v: float) -> str:
    """The palette colour of ``v`` as Bokeh's ``LinearColorMapper(low=0, high=1)`` maps it."""
    n = len(DEVIATION_PALETTE)
    k = min(n - 1, max(0, int(math.floor(float(v) * n))))
    return DEVIATION_PALETTE[k]


def _label_color(fill: str) -> str:
    """White on a dark fill, near-black on a light one (relative luminance, sRGB)."""
    r, g, b = (int(fill[i:i + 2], 16) / 255 for i in (1, 3, 5))
    return DARK_LABEL if 0.2126 * r + 0.7152 * g + 0.0722 * b < 0.55 else LIGHT_LABEL


def _bar_alphas(on: bool) -> dict[str, float]:
    a = 1.0 if on else 0.0
    return {"scale_alpha": a, "title_text_alpha": a, "major_label_text_alpha": a,
            "major_tick_line_alpha": a, "bar_line_alpha": 0.0, "border_line_alpha": 0.0,
            "background_fill_alpha": 0.75 * a}


#: The key line names at most this many groups, and this many agents of each.
KEY_GROUPS, KEY_MEMBERS = 6, 6


def _set_text(nodes) -> str:
    nodes = list(nodes)
    if len(nodes) <= KEY_MEMBERS:
        return "{" + ", ".join(str(k) for k in nodes) + "}"
    head = ", ".join(str(k) for k in nodes[:KEY_MEMBERS - 1])
    return f"{{{head}, …, {nodes[-1]}}} ({len(nodes)} agents)"


class Overlays:
    """The overlays' state (node values, root groups, the marked edge), their two models (the
    colour bar and the key line) and the source columns they add; the view patches them in."""

    def __init__(self) -> None:
        self.values: np.ndarray | None = None
        self.label = ""
        self.groups: tuple[tuple[int, ...], ...] = ()
        self._groups_of: tuple = ((), None)  # (groups, directed) the key line shows
        self.edge_mark: tuple[int, int] | None = None
        self._mark_seen = False
        mapper = LinearColorMapper(palette=list(DEVIATION_PALETTE), low=0.0, high=1.0)
        # top left: the legend's corner, and the legend is hidden while values are shown
        self.color_bar = ColorBar(color_mapper=mapper, location="top_left",
                                  orientation="horizontal", width=150, height=8,
                                  title="", title_text_font_size="10px",
                                  title_text_font_style="normal",
                                  major_label_text_font_size="9px", padding=4,
                                  ticker=FixedTicker(ticks=[0, 0.5, 1]),
                                  name="node_value_colorbar", **_bar_alphas(False))
        # stretched to the card (its own width would be the unwrapped line's)
        self.root_key = pn.pane.HTML("", visible=False, css_classes=["ne-root-groups"],
                                     margin=(0, 10), sizing_mode="stretch_width",
                                     styles={"font-size": "0.85em"})

    def draw_on(self, fig, nodes, node_size: int) -> None:
        """Add the halos (a second scatter on the node source) and the colour bar to ``fig``."""
        halo = fig.scatter("x", "y", source=nodes, size=node_size + HALO_SIZE_EXTRA,
                           fill_color="halo_color", fill_alpha="halo_alpha",
                           line_color="halo_color", line_alpha="halo_alpha", line_width=3,
                           name="root_halo_renderer", level="underlay")
        halo.selection_glyph = halo.glyph
        halo.nonselection_glyph = halo.glyph
        fig.add_layout(self.color_bar)

    # ------------------------------------------------------------------ state changes
    def set_values(self, values: Any, label: str, n: int) -> bool:
        """Take node values in [0, 1] (``None``: none); False when nothing changed. Values of
        another length than ``n`` (a result of an earlier graph) count as none."""
        if values is not None:
            values = np.clip(np.asarray(values, dtype=float).ravel(), 0.0, 1.0)
            if len(values) != n or not np.any(np.isfinite(values)):
                values = None
        old = self.values
        if values is None and old is None:
            return False
        if values is not None and old is not None and old.shape == values.shape \
                and np.array_equal(old, values, equal_nan=True) and label == self.label:
            return False
        self.values, self.label = values, label
        return True

    def set_groups(self, groups: Any, directed: bool) -> bool:
        """Take the root groups (tuples of node indices); False when nothing changed."""
        groups = tuple(tuple(int(k) for k in g) for g in (groups or ()))
        if (groups, directed) == self._groups_of:
            return False
        self.groups, self._groups_of = groups, (groups, directed)
        self.root_key.param.update(object=self._key_html(directed), visible=bool(groups))
        return True

    def set_mark(self, edge: tuple[int, int] | None) -> bool:
        """Take the edge to draw marked (None: none); False when nothing changed."""
        mark = None if edge is None else (int(edge[0]), int(edge[1]))
        if mark == self.edge_mark:
            return False
        self.edge_mark, self._mark_seen = mark, False
        return True

    # ------------------------------------------------------------------ columns
    def node_columns(self, n: int, normal_fill: list[str]) -> dict[str, list]:
        values = self.values
        if values is not None and len(values) != n:
            values = None
        fill = list(normal_fill)
        shown = [math.nan] * n
        if values is not None:
            for k, v in enumerate(values):
                if np.isfinite(v):
                    fill[k], shown[k] = value_color(v), float(v)
        halo, alpha, group = ["#ffffff"] * n, [0.0] * n, [-1] * n
        for g, members in enumerate(self.groups):
            for k in members:
                if 0 <= k < n:
                    halo[k], alpha[k], group[k] = ROOT_COLORS[g % len(ROOT_COLORS)], 0.45, g
        return {"fill_color": fill, "label_color": [_label_color(c) for c in fill],
                "value": shown, "halo_color": halo, "halo_alpha": alpha, "root_group": group}

    def edge_columns(self, pairs: list[tuple[int, int]], base_width: np.ndarray,
                     edge_color: str, directed: bool) -> dict[str, Any]:
        """The edges' style columns; a marked edge that was drawn and is gone ends the mark."""
        mark = self.edge_mark
        hit = [False] * len(pairs)
        if mark is not None:
            keys = {mark} if directed else {mark, mark[::-1]}
            hit = [p in keys for p in pairs]
            if any(hit):
                self._mark_seen = True
            elif self._mark_seen:  # it was drawn and has been deleted: done
                self.edge_mark, self._mark_seen = None, False
        return {"line_color": [EDGE_MARK_COLOR if h else edge_color for h in hit],
                "line_dash": ["dashed" if h else "solid" for h in hit],
                "line_width": np.where(hit, EDGE_MARK_WIDTH, base_width).astype(float)
                if len(pairs) else base_width,
                "head_size": [18 if h else 12 for h in hit],
                "highlighted": hit}

    def _key_html(self, directed: bool) -> str:
        if not self.groups:
            return ""
        chips = ", ".join(
            f'<span style="white-space:nowrap"><span style="display:inline-block;width:0.8em;'
            f'height:0.8em;border-radius:50%;background:{ROOT_COLORS[g % len(ROOT_COLORS)]};'
            f'margin-right:3px;vertical-align:-1px"></span>{_set_text(members)}</span>'
            for g, members in enumerate(self.groups[:KEY_GROUPS]))
        more = len(self.groups) - KEY_GROUPS
        if more > 0:
            chips += f" and {more} more"
        what, why = (("root groups", "no arrow enters a group from outside it") if directed
                     else ("separate components", "no link joins two of them"))
        return (f'<div class="root-groups-line"><b>{what}:</b> {chips} '
                f'<span style="color:#666">(no spanning tree: {why})</span></div>')
