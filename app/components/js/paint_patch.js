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

// A re-layout (LayoutDOMView.update_layout, run for a root on any child's text, visible or
// class change) clears every view's :host sheet and writes it again: two writes per sheet even
// when the text ends the same, each dirtying the style of its shadow tree. During one
// update_layout the sheets' writes are kept, and at its end only a changed text is written.
// Nothing inside update_layout measures the DOM (compute_layout, after it, does).
export function patchLayoutWrites() {
  const dom = window.Bokeh && window.Bokeh.require && window.Bokeh.require('core/dom');
  const mod = window.Bokeh && window.Bokeh.require('models/layouts/layout_dom');
  const sheet = dom && dom.InlineStyleSheet && dom.InlineStyleSheet.prototype;
  const view = mod && mod.LayoutDOMView && mod.LayoutDOMView.prototype;
  if (!sheet || !view || sheet._update_unpatched === undefined) { return false; }
  if (view._update_layout_unbatched === undefined) {
    const css = Object.getOwnPropertyDescriptor(sheet, 'css');
    const held = new Map();  // sheet -> its text at the end of the layout so far
    let depth = 0;
    const write = sheet._update;  // the same-text skip above
    sheet._update = function (text) {
      if (depth > 0) { held.set(this, text); } else { write.call(this, text); }
    };
    Object.defineProperty(sheet, 'css', {
      configurable: true,
      get() { return held.has(this) ? held.get(this) : css.get.call(this); },
    });
    const update = view.update_layout;
    view._update_layout_unbatched = update;
    view.update_layout = function () {
      depth++;
      try { update.call(this); } finally {
        if (--depth === 0) {
          const writes = [...held];
          held.clear();
          for (const [s, text] of writes) { write.call(s, text); }
        }
      }
    };
    view._unbatch = () => {
      view.update_layout = update; sheet._update = write;
      Object.defineProperty(sheet, 'css', css);
      delete view._update_layout_unbatched;
    };
  }
  return true;
}

// FilePond (the scenario drop zone's library) starts a frame loop when its script loads and
// keeps it for the page's life, so an idle page repaints 60 times a second. Its loop is parked
// here until a drop zone is put on the page (the share card's button calls resume()).
export function parkFilePond() {
  if (window.__consensusFilePond !== undefined) { return true; }
  const raf = window.requestAnimationFrame.bind(window);
  const seen = new WeakMap();
  const isPainter = (cb) => {  // FilePond's tick: it runs the painter's readers and writers
    if (typeof cb !== 'function') { return false; }
    let known = seen.get(cb);
    if (known === undefined) {
      const text = Function.prototype.toString.call(cb);
      known = text.includes('readers') && text.includes('writers');
      seen.set(cb, known);
    }
    return known;
  };
  const filepond = {on: false, parked: null};
  filepond.resume = () => {
    filepond.on = true;
    if (filepond.parked) { const cb = filepond.parked; filepond.parked = null; raf(cb); }
  };
  window.__consensusFilePond = filepond;
  window.requestAnimationFrame = function (cb) {
    if (!filepond.on && isPainter(cb)) { filepond.parked = cb; return 0; }
    return raf(cb);
  };
  return true;
}

// At import: the module loads with the page's first root, before any figure has painted.
const installedAtImport = patchStyleSheets() && patchCssLookups() && patchLayoutWrites()
  && parkFilePond();

export function render({ model }) {
  model.patched = installedAtImport
    || (patchStyleSheets() && patchCssLookups() && patchLayoutWrites() && parkFilePond());
  const el = document.createElement('span');
  el.className = 'paint-patch';
  return el;
}
