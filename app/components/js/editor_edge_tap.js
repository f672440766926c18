
if (edges.tags.includes('delete')) {
  const g = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
  const px = g(nodes.data, 'x'), py = g(nodes.data, 'y');
  const sx = fig.inner_width / (xr.end - xr.start), sy = fig.inner_height / (yr.end - yr.start);
  const tx = cb_obj.x, ty = cb_obj.y;
  let on_node = false;
  for (let k = 0; k < px.length; k++) {
    if (Math.hypot((px[k] - tx) * sx, (py[k] - ty) * sy) <= radius) { on_node = true; }
  }
  const ed = edges.data;
  const x0 = g(ed, 'x_start'), y0 = g(ed, 'y_start'), x1 = g(ed, 'x_end'), y1 = g(ed, 'y_end');
  let best = null, dmin = tolerance;
  for (let k = 0; !on_node && k < x0.length; k++) {
    const ax = x0[k] * sx, ay = y0[k] * sy, bx = x1[k] * sx, by = y1[k] * sy;
    const qx = tx * sx, qy = ty * sy, dx = bx - ax, dy = by - ay;
    const L2 = dx * dx + dy * dy;
    const u = L2 > 0 ? Math.max(0, Math.min(1, ((qx - ax) * dx + (qy - ay) * dy) / L2)) : 0;
    const d = Math.hypot(qx - ax - u * dx, qy - ay - u * dy);
    if (d <= dmin) { dmin = d; best = k; }
  }
  if (best !== null) { edges.selected.indices = [best]; }
}
