// Bokeh 3.9 rewrites each renderer's position <style> on every paint, unchanged or not; each
// rewrite re-parses the sheet and dirties its shadow tree's style, so every guide's next
// getComputedStyle / getBoundingClientRect forces a style and layout pass. Same text: no write.
export function patchStyleSheets() {
  const dom = window.Bokeh && window.Bokeh.require && window.Bokeh.require('core/dom');
  const proto = dom && dom.InlineStyleSheet && dom.InlineStyleSheet.prototype;
  if (!proto) { return false; }
  if (proto._update_unpatched === undefined) {
    const update = proto._update;
    proto._update_unpatched = update;
    proto._update = function (css) {
      if (this.el.textContent !== css) { update.call(this, css); }
    };
  }
  return true;
}

// Every line, fill, text and hatch value a guide paints is first looked up as a --bk-* CSS
// variable (a getComputedStyle per value). This page defines none (tests/app/test_paint_patch
// checks the app's CSS, and neither Bokeh's nor Panel's defines one): the lookup is always ''.
export function patchCssLookups() {
  const visual = window.Bokeh && window.Bokeh.require && window.Bokeh.require('core/visuals/visual');
  const proto = visual && visual.VisualProperties && visual.VisualProperties.prototype;
  if (!proto) { return false; }
  if (proto._get_css_value_unpatched === undefined) {
    proto._get_css_value_unpatched = proto._get_css_value;
    proto._get_css_value = function () { return ''; };
  }
  return true;
}

// At import: the module loads with the page's first root, before any figure has painted.
const installedAtImport = patchStyleSheets() && patchCssLookups();

export function render({ model }) {
  model.patched = installedAtImport || (patchStyleSheets() && patchCssLookups());
  const el = document.createElement('span');
  el.className = 'paint-patch';
  return el;
}
