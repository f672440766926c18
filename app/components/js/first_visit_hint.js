
const KEY = 'consensus-explorer-hint-closed';
export function render({ model }) {
  // (Panel's own container of this component has the class first-visit-hint)
  const host = document.createElement('div');
  const el = document.createElement('div');
  host.appendChild(el);
  let closed = false;
  try { closed = window.localStorage.getItem(KEY) === '1'; } catch (e) { /* no storage */ }
  if (closed) { el.className = 'hint-box closed'; return host; }
  el.className = 'hint-box';
  el.innerHTML = '<b>New here?</b> Drag a slider on the left (γ, the noise) and the plots ' +
    'below follow while you drag. Edit the graph: <i>delete</i>, then click an arrow. ' +
    'Or pick a <i>Story</i> at the top left for a guided tour.';
  const close = document.createElement('button');
  close.className = 'hint-close';
  close.title = 'Close this hint';
  close.textContent = '×';
  close.addEventListener('click', () => {
    try { window.localStorage.setItem(KEY, '1'); } catch (e) { /* no storage */ }
    el.className = 'hint-box closed';
  });
  el.appendChild(close);
  return host;
}
