"""The network editor's Bokeh drawing: the figure, its sources and widgets, how they are
refreshed from the editor's parameters and written safely from any callback (a mixin of
:class:`~app.components.editor.network_editor.NetworkEditor`, which declares the parameters)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pandas as pd
import panel as pn
import param
from bokeh.models import (
    Arrow,
    ColumnDataSource,
    CustomJS,
    HoverTool,
    Legend,
    LegendItem,
    PointDrawTool,
    Range1d,
    TapTool,
    VeeHead,
)
from bokeh.plotting import figure

from app.components.editor.graph_layout import (
    _DOUBLETAP_JS,
    _DRAG_EDGES_JS,
    _EDGE_TAP_JS,
    _FIT_VIEW_JS,
    _PRESS_DRAG_JS,
    _TAP_JS,
    AGENT_COLOR,
    DIRECTED_CAPTION,
    EDGE_COLOR,
    EDGE_HIT_PX,
    LEADER_COLOR,
    NODE_SIZE,
    SELECTED_COLOR,
    UNDIRECTED_CAPTION,
    _view_box,
    circular_positions,
    edge_geometry,
    edge_list,
)
from app.render.text import as_markdown

__all__ = ["EditorView"]


class EditorView:
    """Figure, sources, widgets and their refresh (mixed into ``NetworkEditor``)."""

    def _build_plot(self) -> None:
        self._init_overlays()
        self._box = ColumnDataSource(name="network_view_box", data=_view_box(self.positions))
        self._nodes = ColumnDataSource(name="network_nodes", data=self._node_data())
        self._edges = ColumnDataSource(name="network_edges", data=self._edge_data())
        b = self._box.data
        xr = Range1d(b["x0"][0], b["x1"][0])
        yr = Range1d(b["y0"][0], b["y1"][0])
        fig = figure(height=360, sizing_mode="stretch_width", x_range=xr, y_range=yr,
                     toolbar_location=None, min_border=8, name="network_figure")
        fig.axis.visible = False
        fig.grid.visible = False
        fig.outline_line_alpha = 0.25

        edge_r = fig.segment("x0", "y0", "x1", "y1", source=self._edges, line_color="line_color",
                             line_width="line_width", line_dash="line_dash", line_alpha=0.85,
                             name="edge_renderer")
        # a clicked arrow's row is selected only until Python has removed it: no restyling
        edge_r.selection_glyph = edge_r.glyph
        edge_r.nonselection_glyph = edge_r.glyph
        self._arrows = Arrow(source=self._edges, x_start="x_start", y_start="y_start",
                             x_end="x_end", y_end="y_end", line_alpha=0.0,
                             end=VeeHead(size="head_size", fill_color="line_color",
                                         line_color="line_color"),
                             name="network_arrows")
        fig.add_layout(self._arrows)
        node_r = fig.scatter("x", "y", source=self._nodes, size=NODE_SIZE,
                             fill_color="fill_color", line_color="line_color",
                             line_width="line_width",
                             selection_line_color=SELECTED_COLOR, selection_line_width=5,
                             name="node_renderer")
        node_r.nonselection_glyph = None
        label_r = fig.text("x", "y", text="label", source=self._nodes, text_color="label_color",
                           text_font_size="11px", text_font_style="bold", text_align="center",
                           text_baseline="middle")
        label_r.nonselection_glyph = None
        label_r.selection_glyph = None
        self._node_renderer = node_r
        self._build_overlays(fig, node_r, NODE_SIZE)

        self._point_draw = PointDrawTool(renderers=[node_r], add=False, drag=True)
        self._tap = TapTool(renderers=[node_r])
        hover_nodes = HoverTool(renderers=[node_r], tooltips=[
            ("agent", "@label"), ("receives from", "@receives_from"), ("sends to", "@sends_to")])
        hover_edges = HoverTool(renderers=[edge_r],
                                tooltips=[("edge", "@text"), ("weight", "@weight{0.[000]}")])
        fig.add_tools(self._point_draw, self._tap, hover_nodes, hover_edges)

        self._legend = Legend(items=[], location="top_left", label_text_font_size="11px",
                              glyph_height=14, glyph_width=14, padding=4, spacing=2,
                              background_fill_alpha=0.6, border_line_alpha=0.0)
        fig.add_layout(self._legend)

        fit = CustomJS(args={"fig": fig, "xr": xr, "yr": yr, "box": self._box}, code=_FIT_VIEW_JS)
        fig.js_on_change("inner_width", fit)
        fig.js_on_change("inner_height", fit)
        self._box.js_on_change("data", fit)
        drag = CustomJS(args={"nodes": self._nodes, "edges": self._edges, "box": self._box},
                        code=_DRAG_EDGES_JS)
        fig.js_on_event("pan", drag)
        fig.js_on_event("panend", drag)
        hit = {"nodes": self._nodes, "edges": self._edges, "pd": self._point_draw, "fig": fig,
               "xr": xr, "yr": yr, "radius": NODE_SIZE / 2 + 2, "tolerance": EDGE_HIT_PX}
        fig.js_on_event("tap", CustomJS(args=hit, code=_TAP_JS + _EDGE_TAP_JS))
        fig.js_on_event("doubletap", CustomJS(args=hit, code=_DOUBLETAP_JS + _EDGE_TAP_JS))
        fig.js_on_event("press", CustomJS(args={**hit, "box": self._box}, code=_PRESS_DRAG_JS))

        self._nodes.on_change("data", self._on_nodes_data)
        self._nodes.selected.on_change("indices", self._on_node_selection)
        self._edges.selected.on_change("indices", self._on_edge_selection)
        self._figure = fig

    def _build_widgets(self) -> None:
        self._mode_widget = pn.widgets.RadioButtonGroup.from_param(
            self.param.mode, width=240, css_classes=["ne-mode"])
        self._directed_widget = pn.widgets.Checkbox.from_param(
            self.param.directed, label="directed", width=90, align="center",
            css_classes=["ne-directed"])
        self._add_button = pn.widgets.Button(label="Add node", width=95,
                                             css_classes=["ne-add-node"])
        self._delete_button = pn.widgets.Button(label="Delete node", width=105,
                                                css_classes=["ne-delete-node"])
        self._layout_widget = pn.widgets.Select.from_param(
            self.param.layout, label="", width=100, css_classes=["ne-layout"])
        self._relayout_button = pn.widgets.Button(label="Re-layout", width=95,
                                                  css_classes=["ne-relayout"])
        self._add_button.on_click(lambda _e: self._guard(self.add_node))
        self._delete_button.on_click(lambda _e: self._guard(self.delete_node))
        self._relayout_button.on_click(lambda _e: self._guard(self.relayout))
        self._table = pn.widgets.Tabulator(
            self._table_frame(), show_index=False, width=250, height=360, layout="fit_data_stretch",
            editors={"from": None, "to": None,
                     "weight": {"type": "number", "min": 0, "step": 0.1}},
            selectable=False, sortable=False, css_classes=["ne-weights-table"])
        self._table.param.watch(self._on_table_value, "value")
        self._plot_pane = pn.pane.Bokeh(self._figure, sizing_mode="stretch_width", height=360,
                                        css_classes=["ne-figure"])
        self._caption = pn.pane.Markdown(DIRECTED_CAPTION, css_classes=["ne-caption"],
                                         margin=(0, 10), styles={"font-size": "0.85em"})
        self._message_pane = pn.pane.Markdown(pn.bind(as_markdown, self.param.message),
                                              css_classes=["ne-message"], margin=(0, 10))
        self._layout = pn.Column(
            pn.FlexBox(self._mode_widget, self._directed_widget, self._add_button,
                       self._delete_button, self._layout_widget, self._relayout_button,
                       align_items="center"),
            pn.Row(self._plot_pane, self._table, sizing_mode="stretch_width"),
            self._root_key,
            self._caption,
            self._message_pane,
            sizing_mode="stretch_width",
            css_classes=["network-editor"],
        )

    def __panel__(self) -> pn.viewable.Viewable:
        return self._layout

    # ------------------------------------------------------------------ data for the models
    def _normal_fill(self) -> list[str]:
        """The nodes' fill outside a replay: the leader colour for the leader set."""
        lead = {int(k) for k in self.highlight}
        return [LEADER_COLOR if k in lead else AGENT_COLOR for k in range(self.n_agents)]

    def _node_data(self) -> dict[str, Any]:
        n = self.n_agents
        lead = {int(k) for k in self.highlight}
        W = self.weights
        pos = self.positions if len(self.positions) == n else circular_positions(n)
        def names(ks: np.ndarray) -> str:
            return ", ".join(str(k) for k in ks) or "—"
        return {
            "x": pos[:, 0].copy(), "y": pos[:, 1].copy(),
            "index": np.arange(n),
            "label": [str(k) for k in range(n)],
            "role": ["leader" if k in lead else "agent" for k in range(n)],
            "line_color": [self._outline(k)[0] for k in range(n)],
            "line_width": [self._outline(k)[1] for k in range(n)],
            "receives_from": [names(np.flatnonzero(W[k] > 0)) for k in range(n)],
            "sends_to": [names(np.flatnonzero(W[:, k] > 0)) for k in range(n)],
            **self._overlay_node_columns(n, self._normal_fill()),
        }

    def _edge_data(self, box: dict[str, list[float]] | None = None) -> dict[str, Any]:
        box = box if box is not None else self._box.data
        W = self.weights
        pairs = edge_list(W, self.directed)
        src = np.array([p[0] for p in pairs], dtype=int)
        tgt = np.array([p[1] for p in pairs], dtype=int)
        if self.directed:
            recip = np.array([W[s, t] > 0 for s, t in pairs], dtype=bool)
        else:
            recip = np.zeros(len(pairs), dtype=bool)
        offsets = np.where(recip, box["offset"][0], 0.0).astype(float)
        weight = np.array([W[t, s] if self.directed else max(W[t, s], W[s, t])
                           for s, t in pairs], dtype=float)
        wmax = weight.max() if len(weight) else 1.0
        arrow = "→" if self.directed else "↔"
        geo = edge_geometry(self.positions, src, tgt, offsets, box["gap"][0])
        width = 1.5 + 2.0 * weight / wmax if len(weight) else weight
        return {"source": src, "target": tgt, "weight": weight, "offset": offsets,
                "text": [f"{s} {arrow} {t}" for s, t in pairs], **geo,
                **self._overlay_edge_columns(pairs, width, EDGE_COLOR)}

    def _table_frame(self) -> pd.DataFrame:
        pairs = edge_list(self.weights, self.directed)
        W = self.weights
        return pd.DataFrame({
            "from": pd.Series([s for s, _ in pairs], dtype=int),
            "to": pd.Series([t for _, t in pairs], dtype=int),
            "weight": pd.Series([float(W[t, s]) for s, t in pairs], dtype=float),
        })

    # ------------------------------------------------------------------ syncing
    def _refresh(self, *, refit: bool = True, push_nodes: bool = True) -> None:
        """Push the current params into the Bokeh models and the table."""
        with self._editing_models():
            if refit or self._outside_view():
                self._box.data = _view_box(self.positions)
            if push_nodes:
                self._nodes.data = self._node_data()
            self._edges.data = self._edge_data()
            self._arrows.visible = bool(self.directed)
            self._update_legend()
        self._caption.object = DIRECTED_CAPTION if self.directed else UNDIRECTED_CAPTION
        self._refresh_table()

    def _refresh_table(self) -> None:
        self._syncing = True
        try:
            self._table.value = self._table_frame()
        finally:
            self._syncing = False

    def _outside_view(self) -> bool:
        if len(self.positions) == 0:
            return False
        b = self._box.data
        x, y = self.positions[:, 0], self.positions[:, 1]
        return bool(np.any(x < b["x0"][0]) or np.any(x > b["x1"][0])
                    or np.any(y < b["y0"][0]) or np.any(y > b["y1"][0]))

    def _update_legend(self) -> None:
        n = self.n_agents
        lead = [int(k) for k in self.highlight if 0 <= k < n]
        follow = [k for k in range(n) if k not in set(lead)]
        key = (lead[:1], follow[:1])
        if key == self._legend_key:
            return
        self._legend_key = key
        items = []
        if lead:
            if follow:
                items.append(LegendItem(label="agent", renderers=[self._node_renderer],
                                        index=follow[0]))
            items.append(LegendItem(label="leader set V_l", renderers=[self._node_renderer],
                                    index=lead[0]))
        self._legend.items = items
        self._legend.visible = bool(items) and self._node_values is None  # a replay: its bar

    # ------------------------------------------------------------------ writing the models
    @contextmanager
    def _editing_models(self) -> Iterator[None]:
        """Write Bokeh models safely from any Panel or Bokeh callback; mute our own watchers.

        Panel runs some callbacks (e.g. Tabulator edits) without the document lock;
        ``pn.io.unlocked`` holds the document and dispatches the changes itself.
        """
        was = self._syncing
        self._syncing = True
        try:
            with pn.io.unlocked():
                yield
        finally:
            self._syncing = was

    def _sync_selection(self, indices: list[int]) -> None:
        with self._editing_models():
            self._nodes.selected.indices = list(indices)

    def _apply_mode(self) -> None:
        tb = self._figure.toolbar
        with self._editing_models():
            if self.mode == "move":
                tb.active_tap = None
                tb.active_multi = self._point_draw
            else:
                tb.active_multi = None
                tb.active_tap = self._tap
            self._edges.tags = ["delete"] if self.mode == "delete" else []
        self._pending = None
        self._sync_selection([])
        self._set_selected(None)
        hints = {"move": "move: drag agents; tap one to select it",
                 "add edge": "add edge: tap the sending agent, then the receiving one",
                 "delete": "delete: click an arrow, or tap the sending agent, then the "
                           "receiving one"}
        self._say(hints[self.mode])

    def _set_selected(self, index: int | None) -> None:
        """Set ``selected`` and outline that node (a patch: x, y stay untouched mid-drag)."""
        old = self.selected
        with param.edit_constant(self):
            self.selected = index
        nodes = getattr(self, "_nodes", None)
        if nodes is None or old == index:
            return
        n = len(nodes.data["x"])
        rows = [k for k in (old, index) if k is not None and 0 <= k < n]
        if rows:
            with self._editing_models():
                nodes.patch({"line_color": [(k, self._outline(k)[0]) for k in rows],
                             "line_width": [(k, self._outline(k)[1]) for k in rows]})

    def _outline(self, k: int) -> tuple[str, float]:
        if k == self.selected:
            return SELECTED_COLOR, 5.0
        return (LEADER_COLOR if k in {int(j) for j in self.highlight} else AGENT_COLOR), 2.0
