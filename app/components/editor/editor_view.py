"""The network editor's Bokeh drawing: the figure, its sources and widgets, how they are
refreshed from the editor's parameters and written safely from any callback.

:class:`EditorView` is owned by a :class:`~app.components.editor.network_editor.NetworkEditor`:
the view reads the editor's parameters (its model) and hands the browser's events to the
editor's handlers; the editor tells the view when to redraw. The view owns the
:class:`~app.components.editor.editor_overlays.Overlays` it draws."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pandas as pd
import panel as pn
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

from app.components.editor.editor_overlays import Overlays, _bar_alphas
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
    """Figure, sources, widgets and their refresh, for one ``NetworkEditor``."""

    def __init__(self, editor: Any) -> None:
        self._editor = editor
        #: True while the view writes its Bokeh models (the editor's handlers ignore the echo)
        self.syncing = False
        self.overlays = Overlays()
        self._legend_key: tuple | None = None
        self._build_plot()
        self._build_widgets()

    def _build_plot(self) -> None:
        ed = self._editor
        self.box = ColumnDataSource(name="network_view_box", data=_view_box(ed.positions))
        self.nodes = ColumnDataSource(name="network_nodes", data=self._node_data())
        self.edges = ColumnDataSource(name="network_edges", data=self._edge_data())
        b = self.box.data
        xr = Range1d(b["x0"][0], b["x1"][0])
        yr = Range1d(b["y0"][0], b["y1"][0])
        fig = figure(height=360, sizing_mode="stretch_width", x_range=xr, y_range=yr,
                     toolbar_location=None, min_border=8, name="network_figure")
        fig.axis.visible = False
        fig.grid.visible = False
        fig.outline_line_alpha = 0.25

        edge_r = fig.segment("x0", "y0", "x1", "y1", source=self.edges, line_color="line_color",
                             line_width="line_width", line_dash="line_dash", line_alpha=0.85,
                             name="edge_renderer")
        # a clicked arrow's row is selected only until Python has removed it: no restyling
        edge_r.selection_glyph = edge_r.glyph
        edge_r.nonselection_glyph = edge_r.glyph
        self.arrows = Arrow(source=self.edges, x_start="x_start", y_start="y_start",
                            x_end="x_end", y_end="y_end", line_alpha=0.0,
                            end=VeeHead(size="head_size", fill_color="line_color",
                                        line_color="line_color"),
                            name="network_arrows")
        fig.add_layout(self.arrows)
        node_r = fig.scatter("x", "y", source=self.nodes, size=NODE_SIZE,
                             fill_color="fill_color", line_color="line_color",
                             line_width="line_width",
                             selection_line_color=SELECTED_COLOR, selection_line_width=5,
                             name="node_renderer")
        node_r.nonselection_glyph = None
        label_r = fig.text("x", "y", text="label", source=self.nodes, text_color="label_color",
                           text_font_size="11px", text_font_style="bold", text_align="center",
                           text_baseline="middle")
        label_r.nonselection_glyph = None
        label_r.selection_glyph = None
        self.node_renderer = node_r
        self.overlays.draw_on(fig, self.nodes, NODE_SIZE)

        self.point_draw = PointDrawTool(renderers=[node_r], add=False, drag=True)
        self.tap = TapTool(renderers=[node_r])
        hover_nodes = HoverTool(renderers=[node_r], tooltips=[
            ("agent", "@label"), ("receives from", "@receives_from"), ("sends to", "@sends_to")])
        hover_edges = HoverTool(renderers=[edge_r],
                                tooltips=[("edge", "@text"), ("weight", "@weight{0.[000]}")])
        fig.add_tools(self.point_draw, self.tap, hover_nodes, hover_edges)

        # two items made once and shown or hidden: new items on a preset switch would change
        # the document's model graph, and Bokeh then walks every model of the page
        self.legend_items = (LegendItem(label="agent", renderers=[node_r], index=0,
                                        visible=False),
                             LegendItem(label="leader set V_l", renderers=[node_r], index=0,
                                        visible=False))
        self.legend = Legend(items=list(self.legend_items), location="top_left",
                             label_text_font_size="11px",
                             glyph_height=14, glyph_width=14, padding=4, spacing=2,
                             background_fill_alpha=0.6, border_line_alpha=0.0)
        fig.add_layout(self.legend)

        fit = CustomJS(args={"fig": fig, "xr": xr, "yr": yr, "box": self.box}, code=_FIT_VIEW_JS)
        fig.js_on_change("inner_width", fit)
        fig.js_on_change("inner_height", fit)
        self.box.js_on_change("data", fit)
        drag = CustomJS(args={"nodes": self.nodes, "edges": self.edges, "box": self.box},
                        code=_DRAG_EDGES_JS)
        fig.js_on_event("pan", drag)
        fig.js_on_event("panend", drag)
        hit = {"nodes": self.nodes, "edges": self.edges, "pd": self.point_draw, "fig": fig,
               "xr": xr, "yr": yr, "radius": NODE_SIZE / 2 + 2, "tolerance": EDGE_HIT_PX}
        fig.js_on_event("tap", CustomJS(args=hit, code=_TAP_JS + _EDGE_TAP_JS))
        fig.js_on_event("doubletap", CustomJS(args=hit, code=_DOUBLETAP_JS + _EDGE_TAP_JS))
        fig.js_on_event("press", CustomJS(args={**hit, "box": self.box}, code=_PRESS_DRAG_JS))

        self.nodes.on_change("data", ed._on_nodes_data)
        self.nodes.selected.on_change("indices", ed._on_node_selection)
        self.edges.selected.on_change("indices", ed._on_edge_selection)
        self.figure = fig

    def _build_widgets(self) -> None:
        ed = self._editor
        mode = pn.widgets.RadioButtonGroup.from_param(ed.param.mode, width=240,
                                                      css_classes=["ne-mode"])
        directed = pn.widgets.Checkbox.from_param(ed.param.directed, label="directed", width=90,
                                                  align="center", css_classes=["ne-directed"])
        add = pn.widgets.Button(label="Add node", width=95, css_classes=["ne-add-node"])
        delete = pn.widgets.Button(label="Delete node", width=105,
                                   css_classes=["ne-delete-node"])
        layout = pn.widgets.Select.from_param(ed.param.layout, label="", width=100,
                                              css_classes=["ne-layout"])
        relayout = pn.widgets.Button(label="Re-layout", width=95, css_classes=["ne-relayout"])
        add.on_click(lambda _e: ed._guard(ed.add_node))
        delete.on_click(lambda _e: ed._guard(ed.delete_node))
        relayout.on_click(lambda _e: ed._guard(ed.relayout))
        self.table = pn.widgets.Tabulator(
            self._table_frame(), show_index=False, width=250, height=360, layout="fit_data_stretch",
            editors={"from": None, "to": None,
                     "weight": {"type": "number", "min": 0, "step": 0.1}},
            selectable=False, sortable=False, css_classes=["ne-weights-table"])
        self.table.param.watch(ed._on_table_value, "value")
        plot_pane = pn.pane.Bokeh(self.figure, sizing_mode="stretch_width", height=360,
                                  css_classes=["ne-figure"])
        self.caption = pn.pane.Markdown(DIRECTED_CAPTION, css_classes=["ne-caption"],
                                        margin=(0, 10), styles={"font-size": "0.85em"})
        message = pn.pane.Markdown(pn.bind(as_markdown, ed.param.message),
                                   css_classes=["ne-message"], margin=(0, 10))
        self.layout = pn.Column(
            pn.FlexBox(mode, directed, add, delete, layout, relayout, align_items="center"),
            pn.Row(plot_pane, self.table, sizing_mode="stretch_width"),
            self.overlays.root_key,
            self.caption,
            message,
            sizing_mode="stretch_width",
            css_classes=["network-editor"],
        )

    # ------------------------------------------------------------------ data for the models
    def normal_fill(self) -> list[str]:
        """The nodes' fill outside a replay: the leader colour for the leader set."""
        ed = self._editor
        lead = {int(k) for k in ed.highlight}
        return [LEADER_COLOR if k in lead else AGENT_COLOR for k in range(ed.n_agents)]

    def _node_data(self) -> dict[str, Any]:
        ed = self._editor
        n = ed.n_agents
        lead = {int(k) for k in ed.highlight}
        W = ed.weights
        pos = ed.positions if len(ed.positions) == n else circular_positions(n)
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
            **self.overlays.node_columns(n, self.normal_fill()),
        }

    def _edge_data(self, box: dict[str, list[float]] | None = None) -> dict[str, Any]:
        ed = self._editor
        box = box if box is not None else self.box.data
        W, directed = ed.weights, ed.directed
        pairs = edge_list(W, directed)
        src = np.array([p[0] for p in pairs], dtype=int)
        tgt = np.array([p[1] for p in pairs], dtype=int)
        if directed:
            recip = np.array([W[s, t] > 0 for s, t in pairs], dtype=bool)
        else:
            recip = np.zeros(len(pairs), dtype=bool)
        offsets = np.where(recip, box["offset"][0], 0.0).astype(float)
        weight = np.array([W[t, s] if directed else max(W[t, s], W[s, t])
                           for s, t in pairs], dtype=float)
        wmax = weight.max() if len(weight) else 1.0
        arrow = "→" if directed else "↔"
        geo = edge_geometry(ed.positions, src, tgt, offsets, box["gap"][0])
        width = 1.5 + 2.0 * weight / wmax if len(weight) else weight
        return {"source": src, "target": tgt, "weight": weight, "offset": offsets,
                "text": [f"{s} {arrow} {t}" for s, t in pairs], **geo,
                **self.overlays.edge_columns(pairs, width, EDGE_COLOR, directed)}

    def _table_frame(self) -> pd.DataFrame:
        ed = self._editor
        pairs = edge_list(ed.weights, ed.directed)
        W = ed.weights
        return pd.DataFrame({
            "from": pd.Series([s for s, _ in pairs], dtype=int),
            "to": pd.Series([t for _, t in pairs], dtype=int),
            "weight": pd.Series([float(W[t, s]) for s, t in pairs], dtype=float),
        })

    # ------------------------------------------------------------------ syncing
    def refresh(self, *, refit: bool = True, push_nodes: bool = True) -> None:
        """Push the editor's current params into the Bokeh models and the table."""
        ed = self._editor
        with self.editing():
            if refit or self._outside_view():
                self.box.data = _view_box(ed.positions)
            if push_nodes:
                self.nodes.data = self._node_data()
            self.edges.data = self._edge_data()
            self.arrows.visible = bool(ed.directed)
            self._update_legend()
        self.caption.object = DIRECTED_CAPTION if ed.directed else UNDIRECTED_CAPTION
        self.refresh_table()

    def refresh_table(self) -> None:
        self.syncing = True
        try:
            self.table.value = self._table_frame()
        finally:
            self.syncing = False

    def _outside_view(self) -> bool:
        P = self._editor.positions
        if len(P) == 0:
            return False
        b = self.box.data
        x, y = P[:, 0], P[:, 1]
        return bool(np.any(x < b["x0"][0]) or np.any(x > b["x1"][0])
                    or np.any(y < b["y0"][0]) or np.any(y > b["y1"][0]))

    def _update_legend(self) -> None:
        ed = self._editor
        n = ed.n_agents
        lead = [int(k) for k in ed.highlight if 0 <= k < n]
        follow = [k for k in range(n) if k not in set(lead)]
        key = (lead[:1], follow[:1])
        if key == self._legend_key:
            return
        self._legend_key = key
        agent, leader = self.legend_items
        agent.update(visible=bool(lead and follow), index=follow[0] if follow else 0)
        leader.update(visible=bool(lead), index=lead[0] if lead else 0)
        self.legend.visible = self.legend_shown() and self.overlays.values is None  # a replay

    def legend_shown(self) -> bool:
        """Whether the legend has an item to show (agents and leaders told apart)."""
        return any(item.visible for item in self.legend_items)

    # ------------------------------------------------------------------ overlays
    def show_node_values(self, values: Any, label: str) -> None:
        if not self.overlays.set_values(values, label, self._editor.n_agents):
            return
        self._patch_nodes(("fill_color", "label_color", "value"))
        with self.editing():
            # the bar is shown by its alphas: a ColorBar made visible later is laid out in
            # the wrong place (seen in Chromium with Bokeh 3.9)
            self.overlays.color_bar.update(title=label,
                                           **_bar_alphas(self.overlays.values is not None))
            self.legend.visible = self.legend_shown() and self.overlays.values is None

    def show_root_groups(self, groups: Any) -> None:
        if self.overlays.set_groups(groups, bool(self._editor.directed)):
            self._patch_nodes(("halo_color", "halo_alpha", "root_group"))

    def highlight_edge(self, edge: tuple[int, int] | None) -> None:
        if self.overlays.set_mark(edge):
            with self.editing():
                self.edges.data = self._edge_data()

    def _patch_nodes(self, columns: tuple[str, ...]) -> None:
        """Replace only ``columns`` of the node source (x, y stay untouched mid-drag)."""
        n = len(self.nodes.data["x"])
        if n != self._editor.n_agents:
            return
        cols = self.overlays.node_columns(n, self.normal_fill())
        with self.editing():
            self.nodes.patch({c: [(slice(0, n), cols[c])] for c in columns})

    # ------------------------------------------------------------------ writing the models
    @contextmanager
    def editing(self) -> Iterator[None]:
        """Write Bokeh models safely from any Panel or Bokeh callback; mute our own watchers.

        Panel runs some callbacks (e.g. Tabulator edits) without the document lock;
        ``pn.io.unlocked`` holds the document and dispatches the changes itself.
        """
        was = self.syncing
        self.syncing = True
        try:
            with pn.io.unlocked():
                yield
        finally:
            self.syncing = was

    def select(self, indices: list[int]) -> None:
        """Set the node source's selection (the pending source of an edge tap)."""
        with self.editing():
            self.nodes.selected.indices = list(indices)

    def clear_edge_selection(self) -> None:
        with self.editing():
            self.edges.selected.indices = []

    def apply_mode(self, mode: str) -> None:
        """Activate the mode's tool: drag in "move", tap otherwise."""
        tb = self.figure.toolbar
        with self.editing():
            if mode == "move":
                tb.active_tap = None
                tb.active_multi = self.point_draw
            else:
                tb.active_multi = None
                tb.active_tap = self.tap
            self.edges.tags = ["delete"] if mode == "delete" else []

    def outline_rows(self, rows: list[int | None]) -> None:
        """Redraw the outline of ``rows`` (a patch: x, y stay untouched mid-drag)."""
        n = len(self.nodes.data["x"])
        rows = [k for k in rows if k is not None and 0 <= k < n]
        if rows:
            with self.editing():
                self.nodes.patch({"line_color": [(k, self._outline(k)[0]) for k in rows],
                                  "line_width": [(k, self._outline(k)[1]) for k in rows]})

    def _outline(self, k: int) -> tuple[str, float]:
        ed = self._editor
        if k == ed.selected:
            return SELECTED_COLOR, 5.0
        return (LEADER_COLOR if k in {int(j) for j in ed.highlight} else AGENT_COLOR), 2.0
