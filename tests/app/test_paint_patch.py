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


def test_the_results_panel_carries_the_patch():
    from app.components.dashboard import create_app

    dash = create_app().dashboard
    try:
        patches = [o for o in dash.results.layout.objects if isinstance(o, PaintPatch)]
        assert len(patches) == 1
    finally:
        dash.state.close()
