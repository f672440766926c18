"""app/components/js/paint_patch.js answers '' for Bokeh's --bk-* CSS lookups of line, fill,
text and hatch values: the same answer as the lookup only while nothing the page loads defines
such a variable. Checked here on the app's own CSS and code, and in tests/browser/
test_paint_patch_browser.py on a served page; and the dashboard's results carry the patch."""

from __future__ import annotations

import re
from pathlib import Path

from app.components.paint_patch import PaintPatch

REPO = Path(__file__).resolve().parents[2]
#: A custom property of Bokeh's visuals (``--bk-`` + prefix + ``line-color`` etc.) being set.
BK_VARIABLE = re.compile(r"--bk-[A-Za-z0-9_-]*\s*:")


def _sources():
    yield from sorted((REPO / "assets").rglob("*.css"))
    for ext in ("*.py", "*.js", "*.css", "*.html"):
        yield from sorted((REPO / "app").rglob(ext))


def test_nothing_in_the_app_defines_a_bokeh_css_variable():
    files = list(_sources())
    assert any(f.suffix == ".css" for f in files) and len(files) > 20
    found = [f"{f.relative_to(REPO)}: {m.group(0)}" for f in files
             for m in BK_VARIABLE.finditer(f.read_text(encoding="utf-8"))]
    assert found == []


def test_the_pattern_finds_a_definition():
    assert BK_VARIABLE.search(":host { --bk-axis-label-text-color: red; }")
    assert not BK_VARIABLE.search('const global_css_prefix = "--bk-";')


def test_the_page_carries_the_patch_in_a_root_before_every_figure():
    """Bokeh renders a page's roots in order: the patch, in a root before any figure's, is
    installed before the first paint (in the results panel, the page's first paints of the
    editor's figure and the time plots went through the unpatched lookups)."""
    import panel as pn
    from bokeh.document import Document
    from bokeh.models import Plot
    from panel.io.state import set_curdoc

    from app.components.dashboard import create_app

    doc = Document()
    with set_curdoc(doc):
        template = create_app()
        template.server_doc(doc)
    try:
        def holds(root, kind) -> bool:
            return any(isinstance(m, kind) for m in root.references())

        patch_model = next(m for m in doc.models  # the ReactiveESM model of the patch's module
                           if "patchCssLookups" in str(getattr(m, "esm", "")))
        first_patch = next(k for k, r in enumerate(doc.roots) if patch_model in r.references())
        first_plot = next(k for k, r in enumerate(doc.roots) if holds(r, Plot))
        assert first_patch < first_plot, (first_patch, first_plot)
        assert sum(isinstance(o, PaintPatch) for o in template.dashboard.main_items[0]) == 1
        assert pn.state.curdoc is not doc
    finally:
        template.dashboard.state.close()
