
export function render({ model }) {
  const inner = new CSSStyleSheet();   // the matching rules, for every shadow root
  const outer = new CSSStyleSheet();   // the whole file, for the document
  const roots = new Set();
  const observers = [];
  let pending = false;
  const classes = () => model.active ? ['presenter', 'presenter-' + model.plot] : [];
  // "body.a.b X, body.c Y" -> "X" when the body has a and b (the rules a shadow root needs)
  const keep = (rules, have) => {
    const out = [];
    for (const rule of rules) {
      if (rule.media && rule.cssRules) {  // @media: the matching rules inside it
        const nested = keep(rule.cssRules, have);
        if (nested.length) {
          out.push('@media ' + rule.conditionText + ' {' + nested.join('\n') + '}');
        }
        continue;
      }
      if (!rule.selectorText) { continue; }
      const kept = [];
      for (const sel of rule.selectorText.split(',')) {
        const m = sel.trim().match(/^body((?:\.[\w-]+)*)\s+(.+)$/);
        if (!m) { continue; }
        const need = m[1].split('.').filter((c) => c);
        if (need.every((c) => have.has(c))) { kept.push(m[2]); }
      }
      if (kept.length) { out.push(kept.join(', ') + ' {' + rule.style.cssText + '}'); }
    }
    return out;
  };
  const rewrite = () => {
    const parsed = new CSSStyleSheet();
    parsed.replaceSync(model.css || '');
    inner.replaceSync(keep(parsed.cssRules, new Set(classes())).join('\n'));
  };
  const adopt = (root) => {
    if (!root.adoptedStyleSheets.includes(inner)) {
      root.adoptedStyleSheets = [...root.adoptedStyleSheets, inner];
    }
  };
  const walk = () => {
    pending = false;
    const queue = [document];
    while (queue.length) {
      const root = queue.shift();
      for (const el of root.querySelectorAll('*')) {
        const sr = el.shadowRoot;
        if (sr && !roots.has(sr)) {
          roots.add(sr);
          adopt(sr);
          const ob = new MutationObserver(schedule);
          ob.observe(sr, { childList: true, subtree: true });
          observers.push(ob);
        }
        if (sr) { queue.push(sr); }
      }
    }
  };
  function schedule() {
    if (!pending && model.active) { pending = true; requestAnimationFrame(walk); }
  }
  const measure = () => {
    if (model.window_height !== window.innerHeight) { model.window_height = window.innerHeight; }
  };
  let resizeTimer = null;
  const onResize = () => { clearTimeout(resizeTimer); resizeTimer = setTimeout(measure, 200); };
  window.addEventListener('resize', onResize);
  const apply = () => {
    for (const c of Array.from(document.body.classList)) {
      if (c === 'presenter' || c.startsWith('presenter-')) { document.body.classList.remove(c); }
    }
    for (const c of classes()) { document.body.classList.add(c); }
    outer.replaceSync(model.css || '');
    if (!document.adoptedStyleSheets.includes(outer)) {
      document.adoptedStyleSheets = [...document.adoptedStyleSheets, outer];
    }
    rewrite();
    if (model.active) { walk(); }
    measure();
    window.dispatchEvent(new Event('resize'));  // Bokeh re-lays out the figures
    model.applied = classes().join(' ');
    // a story step that switches the large view scrolled to it while it was still hidden
    // (and again while the shown card is laid out: its first layout moves it)
    if (model.active) { [50, 300, 900].forEach((ms) => setTimeout(refocus, ms)); }
  };
  // only the main area scrolls (scrollIntoView also scrolled the window: the sidebar, with
  // the story's buttons, went up out of sight)
  const scroller = (el) => {
    for (let n = el.parentNode || el.host; n; n = n.parentNode || n.host) {
      if (n === document.body || n === document.documentElement) { return null; }
      if (n instanceof Element && n.scrollHeight > n.clientHeight + 1
          && /(auto|scroll)/.test(getComputedStyle(n).overflowY)) {
        return n;
      }
    }
    return null;
  };
  const scrollTo = (el) => {
    const n = scroller(el);
    if (n) { n.scrollTop += el.getBoundingClientRect().top - n.getBoundingClientRect().top - 6; }
  };
  // the least scroll that puts el whole in sight (its top first when it is taller)
  const reveal = (el) => {
    const n = scroller(el);
    if (!n) { return; }
    const box = el.getBoundingClientRect();
    const view = n.getBoundingClientRect();
    const bottom = Math.min(view.bottom, window.innerHeight);
    let by = box.bottom > bottom ? box.bottom - bottom + 6 : 0;
    if (box.top - by < view.top) { by = box.top - view.top - 6; }
    n.scrollTop += by;
  };
  // the first element matching selector that is laid out, through every shadow root
  // (StoryFocus's own zero-size element may carry .story-focus too)
  const laidOut = (selector) => {
    const queue = [document];
    while (queue.length) {
      const root = queue.shift();
      const el = Array.from(root.querySelectorAll(selector))
        .find((e) => e.getBoundingClientRect().height > 0);
      if (el) { return el; }
      for (const e of root.querySelectorAll('*')) { if (e.shadowRoot) queue.push(e.shadowRoot); }
    }
    return null;
  };
  // model.reveal: a figure's name, or a CSS selector (starting with '.'), found through every
  // shadow root
  const target = () => {
    const what = model.reveal;
    if (!what) { return null; }
    if (!what.startsWith('.')) {
      const doc = window.Bokeh && Bokeh.documents[0];
      const m = doc && doc.get_model_by_name(what);
      const v = m && Bokeh.index.find_one(m);
      return v ? v.el : null;
    }
    return laidOut(what);
  };
  const revealTarget = () => {
    const el = model.active && target();
    if (el) { reveal(el); }
  };
  const refocus = () => {
    const el = laidOut('.story-focus');
    if (el) { scrollTo(el); }
  };
  const bodyObserver = new MutationObserver(schedule);
  bodyObserver.observe(document.body, { childList: true, subtree: true });
  model.on('active', apply);
  model.on('plot', apply);
  model.on('css', apply);
  // again while the page lays out what the run brought (an alert, the figure's new height)
  model.on('pulse', () => [0, 150, 500, 1200].forEach((ms) => setTimeout(revealTarget, ms)));
  model.on('remove', () => {
    bodyObserver.disconnect();
    window.removeEventListener('resize', onResize);
    observers.forEach((ob) => ob.disconnect());
  });
  setTimeout(apply, 0);
  const el = document.createElement('span');
  el.className = 'presenter-bridge';
  return el;
}
