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

export function render({ model }) {
  model.patched = patchStyleSheets();
  const el = document.createElement('span');
  el.className = 'paint-patch';
  return el;
}
