
const get = (d, k) => (d instanceof Map ? d.get(k) : d[k]);
const w = fig.inner_width, h = fig.inner_height;
if (!(w > 0 && h > 0)) { return; }
const d = box.data;
const x0 = get(d, 'x0')[0], x1 = get(d, 'x1')[0], y0 = get(d, 'y0')[0], y1 = get(d, 'y1')[0];
const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
let hx = (x1 - x0) / 2, hy = (y1 - y0) / 2;
if (hx / hy < w / h) { hx = hy * w / h; } else { hy = hx * h / w; }
xr.setv({start: cx - hx, end: cx + hx});
yr.setv({start: cy - hy, end: cy + hy});
