
export function render({ model }) {
  const sheet = new CSSStyleSheet();
  sheet.replaceSync(model.css || '');
  model.on('css', () => sheet.replaceSync(model.css || ''));
  // breadth first, so the outermost match wins; Panel renders every model in a shadow root
  const find = (selector) => {
    const queue = [document];
    while (queue.length) {
      const root = queue.shift();
      const hit = root.querySelector(selector);
      if (hit) { return [hit, root]; }
      for (const el of root.querySelectorAll('*')) { if (el.shadowRoot) queue.push(el.shadowRoot); }
    }
    return [null, null];
  };
  const adopt = (root) => {
    if (!root.adoptedStyleSheets.includes(sheet)) {
      root.adoptedStyleSheets = [...root.adoptedStyleSheets, sheet];
    }
  };
  let current = null;
  let timer = null;
  const apply = (tries) => {
    clearTimeout(timer);
    if (current) { current.classList.remove('story-focus'); current = null; }
    const selector = model.target;
    if (!selector) { return; }
    const [el, root] = find(selector);
    if (!el) {  // not rendered yet (a new layout): look again shortly
      if (tries > 0) { timer = setTimeout(() => apply(tries - 1), 250); }
      return;
    }
    adopt(root);
    el.classList.add('story-focus');
    el.scrollIntoView({ behavior: 'smooth', block: 'start' });
    current = el;
    model.found = model.pulse + ' ' + selector;
  };
  model.on('target', () => apply(20));
  model.on('pulse', () => apply(20));
  model.on('remove', () => {
    clearTimeout(timer);
    if (current) { current.classList.remove('story-focus'); }
  });
  setTimeout(() => apply(20), 0);
  const el = document.createElement('span');
  el.className = 'story-focus-bridge';
  return el;
}
