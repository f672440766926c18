"""The export buttons: which figures they hand to the browser, under which file names, and the
JavaScript callback the page receives (its figure references by id)."""

from __future__ import annotations

import re

import numpy as np
import panel as pn
import pytest
from bokeh.document import Document
from bokeh.models import CustomJS
from bokeh.plotting import figure

from app.components.editor.graph_layout import circular_positions
from app.components.editor.network_editor import NetworkEditor
from app.components.export_panel import EXPORT_JS, FORMATS, ExportPanel, file_stems, name_figures
from app.components.presenter import presenter_figures
from app.render.figures import TimeFigures


@pytest.fixture
def figs() -> TimeFigures:
    figs = TimeFigures()
    figs.ensure_components(2)
    return figs


@pytest.fixture
def editor() -> NetworkEditor:
    return NetworkEditor(weights=np.ones((4, 4)) - np.eye(4), positions=circular_positions(4))


def _exporter_json(panel: ExportPanel) -> tuple[dict, dict]:
    """The page's JSON of the exporter CustomJS and of the PNG button's click callback."""
    doc = Document()
    doc.add_root(pn.panel(panel).get_root(doc))
    models = {m["id"]: m for m in _walk(doc.to_json(deferred=False)["roots"])}
    exporter = next(m for m in models.values()
                    if m.get("name") == "CustomJS" and m["attributes"].get("code") == EXPORT_JS)
    click = next(m for m in models.values() if m.get("name") == "CustomJS"
                 and "exporter.execute" in m["attributes"].get("code", "")
                 and "'png'" in m["attributes"]["code"])
    return exporter, click


def _walk(node):
    """Every serialized model object under ``node`` (Bokeh 3 JSON: {"type": "object", ...})."""
    if isinstance(node, dict):
        if node.get("type") == "object" and "id" in node:
            yield node
        for value in node.values():
            yield from _walk(value)
    elif isinstance(node, list | tuple):
        for value in node:
            yield from _walk(value)


def test_every_dashboard_figure_is_exported_under_its_name(figs, editor):
    given = presenter_figures(figs, [editor.figure])
    panel = ExportPanel(given)
    assert panel.figures == given and len(given) == 8
    assert panel.stems == ["consensus-gains", "consensus-errors", "consensus-effort",
                           "consensus-comparison", "consensus-agents",
                           "consensus-relative-states-x1", "consensus-relative-states-x2",
                           "consensus-network"]
    args = panel.callback.args
    assert args["figures"] == given and args["stems"] == panel.stems
    assert args["hidpi"] is True and args["zip_name"] == "consensus-figures"
    assert args["status"] is panel.status and panel.status.render_as_text


def test_the_page_gets_the_figures_by_id_and_one_button_per_format(figs, editor):
    given = [figs.gains, figs.errors, figs.comparison, figs.agents, editor.figure]
    panel = ExportPanel(given, prefix="run 7")
    exporter, click = _exporter_json(panel)
    entries = dict(exporter["attributes"]["args"]["entries"])  # a dict is sent as a "map"
    assert [ref["id"] for ref in entries["figures"]] == [fig.id for fig in given]
    assert entries["stems"] == ["run-7-gains", "run-7-errors", "run-7-comparison",
                                "run-7-agents", "run-7-network"]
    # the PNG button calls this exporter with its own format and the zip box's state
    click_entries = dict(click["attributes"]["args"]["entries"])
    assert click_entries["exporter"]["id"] == exporter["id"]
    assert "format: 'png'" in click["attributes"]["code"]
    assert [fmt for fmt, _label in FORMATS] == ["png", "svg"] == list(panel.buttons)
    assert panel.buttons["svg"].label == "Export all figures: SVG"


def test_figures_without_a_name_get_a_stable_one_and_file_names_are_unique():
    titled, bare, twin = figure(title="Phase <portrait> & more"), figure(), figure()
    twin.name = titled.name = None
    name_figures([titled, bare, twin])
    assert (titled.name, bare.name, twin.name) == ("phase_portrait_more_figure", "figure_2",
                                                   "figure_3")
    named = figure(name="gains_figure")
    again = figure(name="gains_figure")
    stems = file_stems([named, again, titled], prefix="consensus")
    assert stems == ["consensus-gains", "consensus-gains-2", "consensus-phase-portrait-more"]
    assert all(re.fullmatch(r"[a-z0-9-]+", s) for s in stems)
    assert file_stems([named], prefix="") == ["gains"]


def test_a_callable_is_asked_again_on_refresh(figs, editor):
    panel = ExportPanel(lambda: presenter_figures(figs, [editor.figure]))
    assert len(panel.figures) == 8
    code_before = panel.callback.args
    panel.refresh()  # nothing new: the callback's args stay as they are (no message sent)
    assert panel.callback.args is code_before
    figs.ensure_components(3)
    panel.refresh()
    assert panel.stems[-2:] == ["consensus-relative-states-x3", "consensus-network"]
    assert panel.callback.args["figures"][-2] is figs.relative[2][0]


def test_the_exporter_uses_bokehjs_export_and_sends_nothing_to_the_server():
    assert "view.export(fmt, hidpi).to_blob()" in EXPORT_JS
    assert "index.find_one(figures[k])" in EXPORT_JS
    for word in ("fetch(", "XMLHttpRequest", "innerHTML", "WebSocket"):
        assert word not in EXPORT_JS
    assert isinstance(ExportPanel([]).callback, CustomJS)
