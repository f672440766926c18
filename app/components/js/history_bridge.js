
export function render({ model }) {
  const apply = () => {
    const parts = (model.command || '').split(' ');
    if (parts.length < 3) { return; }
    const query = parts.slice(2).join(' ');
    if (query === window.location.search) { return; }
    const url = window.location.pathname + query + window.location.hash;
    if (parts[0] === 'push') { window.history.pushState({consensus: true}, '', url); }
    else { window.history.replaceState({consensus: true}, '', url); }
  };
  model.on('command', apply);
  apply();
  let n = 0;
  const onpop = () => { n += 1; model.popped = n + ' ' + window.location.search; };
  window.addEventListener('popstate', onpop);
  model.on('remove', () => window.removeEventListener('popstate', onpop));
  const el = document.createElement('span');
  el.className = 'history-bridge';
  return el;
}
