
const get = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
const nd = nodes.data, ed = edges.data;
const nx = get(nd, 'x'), ny = get(nd, 'y');
const S = get(ed, 'source'), T = get(ed, 'target'), off = get(ed, 'offset');
const c = {};
for (const k of ['x0', 'y0', 'x1', 'y1', 'x_start', 'y_start', 'x_end', 'y_end']) {
  c[k] = get(ed, k);
}
const gap = get(box.data, 'gap')[0];
for (let k = 0; k < S.length; k++) {
  const s = S[k], t = T[k];
  if (s >= nx.length || t >= nx.length) { continue; }
  const dx = nx[t] - nx[s], dy = ny[t] - ny[s];
  const L = Math.max(Math.hypot(dx, dy), 1e-12);
  const ux = dx / L, uy = dy / L;
  const px = -uy * off[k], py = ux * off[k];
  const ax = nx[s] + px, ay = ny[s] + py, bx = nx[t] + px, by = ny[t] + py;
  const g = Math.min(gap, 0.45 * L);
  c.x0[k] = ax; c.y0[k] = ay; c.x1[k] = bx; c.y1[k] = by;
  c.x_start[k] = ax; c.y_start[k] = ay; c.x_end[k] = bx - ux * g; c.y_end[k] = by - uy * g;
}
edges.change.emit();
