"""app/components/js/paint_patch.js: Bokeh stops rewriting a stylesheet to the text it holds
and skips the --bk-* CSS lookups that nothing on the page defines.

Bokeh 3.9 rewrites each renderer's position stylesheet on every paint; each rewrite dirties
the shadow tree's style, and the next guide's computed-style read forces a style and layout
pass. Asserted on the DOM (which <style> texts a repaint rewrote), not on timings: with the
patch a repaint with unchanged geometry rewrites none, without it (taken off in the same
page) the same repaint rewrites them, and a changed text is still written.
"""

from __future__ import annotations

import pytest
from _latency import count_paints, paints, serve_app, unpatch

pytestmark = pytest.mark.browser

#: Observes every shadow root for rewritten <style> texts; ``window.__restyled`` counts those
#: of the guides (axes, grids, legend, title, toolbar), not of a glyph, whose box follows
#: its data.
JS_WATCH_STYLES = """() => {
  window.__restyled = 0;
  const roots = [document];
  const walk = (r) => { for (const el of r.querySelectorAll('*')) {
    if (el.shadowRoot) { roots.push(el.shadowRoot); walk(el.shadowRoot); } } };
  walk(document);
  const isStyle = (n) => n != null && n.nodeName === 'STYLE';
  for (const r of roots) {
    if (r.host && r.host.classList.contains('bk-GlyphRenderer')) { continue; }
    new MutationObserver((ms) => { for (const m of ms) {
      if (isStyle(m.target) || isStyle(m.target.parentNode)) { window.__restyled++; } } })
      .observe(r, {childList: true, subtree: true, characterData: true});
  }
  return roots.length;
}"""

#: New y values in the fixed ranges (the geometry of every guide stays), then two frames.
JS_REDRAW = """(k) => new Promise((done) => {
  const src = Bokeh.documents[0].get_model_by_name('patch_probe');
  const x = [0, 0.25, 0.5, 0.75, 1];
  src.data = {x, y: x.map((v) => 0.5 + 0.4 * Math.sin(3 * v + k))};
  requestAnimationFrame(() => requestAnimationFrame(() => done(window.__restyled)));
})"""


def _app():
    import panel as pn
    from bokeh.models import ColumnDataSource, Range1d
    from bokeh.plotting import figure

    from app.components.paint_patch import PaintPatch

    src = ColumnDataSource({"x": [0.0, 1.0], "y": [0.2, 0.8]}, name="patch_probe")
    fig = figure(height=250, width=400, x_range=Range1d(0, 1), y_range=Range1d(0, 1),
                 title="probe", name="patch_probe_figure")
    fig.line("x", "y", source=src, legend_label="a line")
    return pn.Column(PaintPatch(), pn.pane.Bokeh(fig))


@pytest.fixture(scope="module")
def url():
    with serve_app(_app, "patch") as u:
        yield u


def _open(page, url):
    page.goto(url)
    page.wait_for_function(
        "() => window.Bokeh && Bokeh.documents.length"
        " && Bokeh.documents[0].get_model_by_name('patch_probe')"
        " && Bokeh.require('core/dom').InlineStyleSheet.prototype._update_unpatched"
        " !== undefined", timeout=60_000)
    page.wait_for_timeout(300)  # the first layout's paints are over


def test_a_repaint_with_unchanged_geometry_rewrites_no_stylesheet(page, url):
    _open(page, url)
    assert count_paints(page)
    assert page.evaluate(JS_WATCH_STYLES) > 1  # the figure's shadow trees are watched
    for k in range(3):
        assert page.evaluate(JS_REDRAW, k) == 0
    assert sum(v["n"] for v in paints(page).values()) >= 3  # it did repaint
    # the same page with the patch off: the same repaints rewrite the position sheets
    assert unpatch(page)
    count_paints(page)
    restyled = page.evaluate(JS_REDRAW, 5)
    assert restyled > 0
    assert sum(v["n"] for v in paints(page).values()) >= 1


#: Every custom property named --bk-* that any element (shadow trees included) computes.
JS_BK_VARIABLES = """() => {
  const found = new Set(); let n = 0;
  const walk = (root) => { for (const el of root.querySelectorAll('*')) {
    n++;
    for (const name of getComputedStyle(el)) {
      if (name.startsWith('--bk-')) { found.add(name); } }
    if (el.shadowRoot) { walk(el.shadowRoot); } } };
  walk(document);
  return {n, found: [...found]};
}"""


def test_the_css_lookups_the_patch_skips_are_empty_on_the_page(page, url):
    # the patch answers '' for every --bk-* lookup of a line, fill, text or hatch value:
    # what the unpatched lookup returns, as long as nothing defines such a variable
    _open(page, url)
    out = page.evaluate(JS_BK_VARIABLES)
    assert out["n"] > 50 and out["found"] == []
    skipped = page.evaluate("""() => {
      const v = Bokeh.require('core/visuals/visual').VisualProperties.prototype;
      return [v._get_css_value.call({}, 'line-color'),
              v._get_css_value_unpatched !== undefined];
    }""")
    assert skipped == ["", True]


#: Re-lays out the page's first root (what a child's new text, visible or class does), then
#: two frames; the <style> writes of that re-layout (JS_WATCH_STYLES counts them).
JS_RELAYOUT = """() => new Promise((done) => {
  window.__restyled = 0;
  const root = Bokeh.documents[0].roots()[0];
  Bokeh.index.find_one(root).invalidate_layout();
  requestAnimationFrame(() => requestAnimationFrame(() => done(window.__restyled)));
})"""


def test_a_relayout_with_unchanged_geometry_rewrites_no_stylesheet(page, url):
    _open(page, url)
    assert page.evaluate(JS_WATCH_STYLES) > 1
    assert page.evaluate(JS_RELAYOUT) == 0
    # a changed text inside a re-layout still lands: the probe's figure gets a new height
    grown = page.evaluate("""() => new Promise((done) => {
      const fig = Bokeh.documents[0].get_model_by_name('patch_probe_figure');
      fig.height = 321;
      requestAnimationFrame(() => requestAnimationFrame(() => done(
        Math.round(Bokeh.index.find_one(fig).el.getBoundingClientRect().height))));
    })""")
    assert grown == 321
    # the same re-layout with the batching off writes the sheets (cleared, then refilled)
    page.evaluate("() => Bokeh.require('models/layouts/layout_dom').LayoutDOMView"
                  ".prototype._unbatch()")
    assert page.evaluate(JS_RELAYOUT) > 0


def test_a_changed_stylesheet_text_is_still_written(page, url):
    _open(page, url)
    out = page.evaluate("""() => {
      const dom = Bokeh.require('core/dom');
      const sheet = new dom.InlineStyleSheet('p { color: red; }');
      const node = sheet.el.firstChild;
      sheet.replace('p { color: red; }');
      const same = sheet.el.firstChild === node;
      sheet.replace('p { color: blue; }');
      return {same, text: sheet.el.textContent, cleared: (sheet.clear(), sheet.el.textContent)};
    }""")
    assert out == {"same": True, "text": "p { color: blue; }", "cleared": ""}


#: Before any page script runs: when Bokeh arrives, count every --bk-* lookup that goes
#: through Bokeh's own (unpatched) function, i.e. every lookup made before the patch.
JS_COUNT_UNPATCHED = """(() => {
  window.__unpatched_lookups = 0;
  let bokeh;
  Object.defineProperty(window, 'Bokeh', {configurable: true, get: () => bokeh, set: (v) => {
    bokeh = v;
    const proto = v && v.require && v.require('core/visuals/visual').VisualProperties.prototype;
    if (proto && !proto.__counted) {
      const own = proto._get_css_value;
      proto._get_css_value = function (...args) {
        window.__unpatched_lookups++; return own.apply(this, args); };
      proto.__counted = true;
    }
  }});
})()"""


def test_the_dashboard_paints_nothing_before_the_patch(page, app_server):
    # the patch sits in the page's first root: the editor's figure and the time plots paint
    # their first frames through it too (from the results panel, the first paints did not)
    from _support import JS_PANE_TEXT, open_page

    page.add_init_script(JS_COUNT_UNPATCHED)
    open_page(page, app_server.url)
    status = page.locator(".run-status").first
    page.wait_for_function(
        "() => window.Bokeh && Bokeh.documents.length"
        " && Bokeh.documents[0].get_model_by_name('gain_mean')"
        " && Bokeh.require('core/visuals/visual').VisualProperties.prototype"
        "._get_css_value_unpatched !== undefined", timeout=120_000)
    deadline = 120
    while not status.evaluate(JS_PANE_TEXT).startswith("Done") and deadline > 0:
        page.wait_for_timeout(100)
        deadline -= 0.1
    page.wait_for_timeout(500)  # the result's paints are over
    assert page.evaluate("() => Bokeh.require('core/visuals/visual').VisualProperties"
                         ".prototype.__counted") is True  # the counter was installed
    assert page.evaluate("() => window.__unpatched_lookups") == 0
