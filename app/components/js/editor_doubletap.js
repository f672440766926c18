
const get = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
const nx = get(nodes.data, 'x'), ny = get(nodes.data, 'y');
const kx = fig.inner_width / (xr.end - xr.start), ky = fig.inner_height / (yr.end - yr.start);
let hit = null, best = radius;
for (let k = 0; k < nx.length; k++) {
  const d = Math.hypot((nx[k] - cb_obj.x) * kx, (ny[k] - cb_obj.y) * ky);
  if (d <= best) { best = d; hit = k; }
}
if (hit === null) {
  if (!pd.active) { nodes.selected.indices = []; }
} else {
  nodes.selected.indices = [hit];
  if (pd.active) { nodes.selected.indices = []; }
}
