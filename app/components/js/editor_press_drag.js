
if (!pd.active) { return; }
const view = Bokeh.index.find_one(fig);
if (view == null) { return; }
const g = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
const fx = view.frame.x_scale, fy = view.frame.y_scale;
const px = g(nodes.data, 'x'), py = g(nodes.data, 'y');
let hit = null, best = radius;
for (let k = 0; k < px.length; k++) {
  const d = Math.hypot(fx.compute(px[k]) - cb_obj.sx, fy.compute(py[k]) - cb_obj.sy);
  if (d <= best) { best = d; hit = k; }
}
if (hit === null) { return; }
const redraw_edges = () => {

/* editor_drag_edges.js */

};
const canvas = view.canvas_view.el;
const move = (e) => {
  const r = canvas.getBoundingClientRect();
  const xs = g(nodes.data, 'x'), ys = g(nodes.data, 'y');
  xs[hit] = fx.invert(e.clientX - r.left);
  ys[hit] = fy.invert(e.clientY - r.top);
  nodes.change.emit();
  redraw_edges();
};
const up = (e) => {
  document.removeEventListener('pointermove', move, true);
  document.removeEventListener('pointerup', up, true);
  move(e);
  const d = nodes.data;
  const copy = d instanceof Map ? new Map(d) : Object.assign({}, d);
  for (const k of ['x', 'y']) {
    const c = g(d, k);
    const fresh = Array.from(c);
    if (copy instanceof Map) { copy.set(k, fresh); } else { copy[k] = fresh; }
  }
  nodes.data = copy;
};
document.addEventListener('pointermove', move, true);
document.addEventListener('pointerup', up, true);
