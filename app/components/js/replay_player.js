// The agents' replay, played in the page: each animation frame draws the sample path sent
// once in the `replay_path` / `replay_times` sources (the agents' plane, the time cursors,
// the graph's node colours) with {sync: false}, so no frame goes to the server. Only a
// pause, a step button, a scrub's release or the end sets `model.value` (one message).

const TRAIL = 40;  // records behind the point, as app.render.plots.agent_snapshot draws them
// while playing, the graph's node colours are redrawn at most every GRAPH_EVERY frames: a
// colour change repaints the whole graph (its edges, nodes and labels), the costliest paint
// of a frame; a stop draws the exact colours of the record it rests on
const GRAPH_EVERY = 2;

export function render({ model, view }) {
  const style = document.createElement('style');
  style.textContent = `
    .rp { display: flex; flex-direction: column; gap: 4px; font-family: inherit; }
    .rp-title { font-size: 0.95em; min-height: 1.2em; padding-left: 4px; }
    .rp-buttons { display: flex; gap: 3px; }
    .rp-buttons button { min-width: 34px; height: 28px; border: 1px solid #bbb; border-radius: 4px;
                         background: #fff; cursor: pointer; font-size: 13px; font-weight: bold; }
    .rp-buttons button:hover { background: #f0f0f0; }
    .rp-buttons button.on { background: #e0e8f5; border-color: #4a7bd0; }
    .rp-scrub { width: 100%; }`;
  const root = document.createElement('div');
  root.className = 'rp';
  const title = document.createElement('div');
  title.className = 'pn-player-title rp-title';
  const scrub = document.createElement('input');
  scrub.type = 'range';
  scrub.className = 'rp-scrub';
  scrub.min = '0';
  scrub.step = '1';
  scrub.setAttribute('aria-label', 'replayed time');
  const bar = document.createElement('div');
  bar.className = 'rp-buttons';
  const buttons = {};
  // glyphs every font has (Chromium's headless fonts lack the media-control ones)
  for (const [cls, text, tip] of [['first', '|◀◀', 'first record'], ['previous', '◀|', 'one record back'],
      ['reverse', '◀', 'play backwards'], ['pause', '||', 'pause'], ['play', '▶', 'play'],
      ['next', '|▶', 'one record on'], ['last', '▶▶|', 'last record']]) {
    const b = document.createElement('button');
    b.className = cls;
    b.type = 'button';
    b.textContent = text;
    b.title = tip;
    b.setAttribute('aria-label', tip);
    bar.appendChild(b);
    buttons[cls] = b;
  }
  root.append(style, title, scrub, bar);

  // ---------------------------------------------------------------- the page's models
  const doc = () => view.model.document;
  // the models a frame draws, looked up once (a lookup walks the document's models); a model
  // no longer in the page's document is looked up again
  const models = new Map();
  const named = (name) => {
    const d = doc();
    if (d == null) { return null; }
    const m = models.get(name);
    if (m != null && m.document === d) { return m; }
    let found = null;
    try { found = d.get_model_by_name(name); } catch (e) { found = null; }
    if (found != null) { models.set(name, found); } else { models.delete(name); }
    return found;
  };
  const col = (src, c) => { const d = src.data; return d instanceof Map ? d.get(c) : d[c]; };
  const setColumns = (src, cols) => {
    const d = src.data;
    let out;
    if (d instanceof Map) {
      out = new Map(d);
      for (const k of Object.keys(cols)) { out.set(k, cols[k]); }
    } else {
      out = Object.assign({}, d, cols);
    }
    src.setv({ data: out }, { sync: false });
  };
  // A frame's columns of the same length go into the source's own data, with one change
  // signal: its renderers redraw, and its view's indices (the rows) are not recomputed.
  const fillColumns = (src, cols) => {
    const d = src.data;
    for (const k of Object.keys(cols)) {
      if (d instanceof Map) { d.set(k, cols[k]); } else { d[k] = cols[k]; }
    }
    stats.changes = (stats.changes || 0) + 1;
    src.change.emit();
  };
  // The time cursors, each with its figure's element: while playing, only the cursors of
  // figures on screen move (each moved cursor repaints its figure's overlay canvas), and a
  // figure scrolled into view gets its cursor at once; a stop moves them all.
  let cursorList = null;  // [[span, element, figure view], ...], found again after a stop
  const onScreen = new WeakMap();
  const observer = typeof IntersectionObserver === 'undefined' ? null
    : new IntersectionObserver((entries) => {
      for (const e of entries) { onScreen.set(e.target, e.isIntersecting); }
      if (playing) { moveCursors(lastCursor, false); }
    });
  const cursors = () => {
    if (cursorList != null) { return cursorList; }
    const d = doc();
    cursorList = [];
    if (d == null) { return cursorList; }
    for (const m of d.all_models) {
      if (!Array.isArray(m.center)) { continue; }
      for (const span of m.center) {
        if (span.name !== 'time_cursor') { continue; }
        const v = window.Bokeh && window.Bokeh.index ? window.Bokeh.index.find_one(m) : null;
        const el = v != null ? v.el : null;
        if (el != null && observer != null) { observer.observe(el); }
        cursorList.push([span, el, v]);
      }
    }
    return cursorList;
  };
  let lastCursor = null;  // [t, visible] of the last frame
  function moveCursors(at, all) {
    if (at == null) { return; }
    for (const [span, el] of cursors()) {
      if (all || el == null || onScreen.get(el) !== false) {
        span.setv({ location: at[0], visible: at[1] }, { sync: false });
      }
    }
  }
  // Bokeh paints a changed figure through a throttle (at most once per 1/60 s, in the
  // animation frame after the request): a frame drawn in one animation frame was painted in
  // the next, and the next frame's request then found the throttle closed, so a figure was
  // painted every other frame. While playing, the player paints the figures it drives at
  // the end of the frame that changed them, once each.
  const held = new Map();  // a figure's PlotView -> its own throttled_paint
  const dirty = new Set();
  const holdPaint = (v) => {
    if (v == null || held.has(v) || typeof v.throttled_paint !== 'function'
        || typeof v.repaint !== 'function') { return; }
    held.set(v, v.throttled_paint);
    v.throttled_paint = () => { dirty.add(v); return Promise.resolve(); };
  };
  // a figure whose overlay only changed (the agents, a time cursor) cannot have changed its
  // layout: it is painted without the layout check (which measures every axis's tick labels)
  const overlayOnly = (v) => !v._invalidate_all && v._invalidated_painters instanceof Set
    && Array.from(v._invalidated_painters).every((r) => r.model.level === 'overlay');
  const flushPaints = () => {
    for (const v of dirty) {
      if (v.is_destroyed) { continue; }
      if (typeof v.paint === 'function' && overlayOnly(v)) { v.paint(); } else { v.repaint(); }
    }
    dirty.clear();
  };
  const releasePaints = () => {
    for (const [v, own] of held) { v.throttled_paint = own; }
    held.clear();
    flushPaints();
  };
  const viewOf = (m) => (m != null && window.Bokeh && window.Bokeh.index
    ? window.Bokeh.index.find_one(m) : null);
  const holdPaints = () => {
    holdPaint(viewOf(named('agents_figure')));
    holdPaint(viewOf(named('network_figure')));
    for (const [, , v] of cursors()) { holdPaint(v); }
  };
  const legendOf = (fig) => (fig == null ? null
    : fig.center.find((m) => m.constructor.__name__ === 'Legend') || null);

  // ---------------------------------------------------------------- one frame
  const fmt = (v) => v.toFixed(2);
  const records = () => model.end + 1;

  function drawNodes(r, show) {
    const nodes = named('network_nodes');
    if (nodes == null) { return false; }
    const N = model.agents;
    const n = col(nodes, 'x').length;
    const normal = model.normal_fill, normalLabel = model.normal_label;
    if (normal.length !== n) { return false; }
    const dev = col(named('replay_path'), 'dev');
    let values = null;
    if (show && n === N && (r + 1) * N <= dev.length) {
      values = [];
      for (let i = 0; i < N; i++) {
        const v = dev[r * N + i];
        values.push(Number.isFinite(v) ? Math.min(1, Math.max(0, v)) : NaN);
      }
      if (!values.some(Number.isFinite)) { values = null; }
    }
    const pal = model.palette, labels = model.palette_label, m = pal.length;
    const fill = [], label = [], shown = [];
    for (let k = 0; k < n; k++) {
      const v = values == null ? NaN : values[k];
      if (Number.isFinite(v)) {
        const j = Math.min(m - 1, Math.max(0, Math.floor(v * m)));
        fill.push(pal[j]); label.push(labels[j]); shown.push(v);
      } else {
        fill.push(normal[k]); label.push(normalLabel[k]); shown.push(NaN);
      }
    }
    // while playing, the graph is repainted only when a node's colour changes (its colour
    // bar's layout is measured on every repaint); a stop draws the exact values
    const same = (a, b) => b != null && a.length === b.length && a.every((c, i) => c === b[i]);
    if (playing && same(fill, col(nodes, 'fill_color')) && same(label, col(nodes, 'label_color'))) {
      return false;
    }
    setColumns(nodes, { fill_color: fill, label_color: label, value: shown });
    const on = values != null;
    const cb = named('node_value_colorbar');
    if (cb != null) { cb.setv({ title: model.value_label, ...(on ? model.bar_on : model.bar_off) }, { sync: false }); }
    const legend = legendOf(named('network_figure'));
    if (legend != null) {
      const items = legendHeld != null && legendHeld[0] === legend ? legendHeld[1] : legend.items;
      legend.setv({ visible: items.length > 0 && !on }, { sync: false });
    }
    return true;
  }

  let legendHeld = null;  // while playing: [the graph's legend, its items, the empty list]
  // what the last frame drew (a record's nodes and trails are drawn once)
  const drawn = { nodes: null, trails: null, points: null };

  // p: a fractional record while it plays (points and cursor between two records), a whole
  // record when it stops (then exactly what the server draws for that record)
  function drawAt(p) {
    const path = named('replay_path'), times = named('replay_times');
    if (path == null || times == null) { return false; }
    const t = col(times, 't'), px = col(path, 'px'), py = col(path, 'py');
    const N = model.agents, R = records(), k = model.sound;
    if (t.length !== R || px.length !== R * N || R < 1) { return false; }
    const r = Math.max(0, Math.min(R - 1, Math.floor(p)));
    const f = r + 1 < R ? Math.max(0, p - r) : 0;
    const lerp = (a, b) => (f > 0 && Number.isFinite(a) && Number.isFinite(b) ? a + f * (b - a) : a);
    const points = named('agent_points'), trails = named('agent_trails');
    if (points != null && col(points, 'x').length === N) {
      const key = `${p} ${px.length}`;
      if (key !== drawn.points) {
        drawn.points = key;
        const x = new Array(N), y = new Array(N);
        for (let i = 0; i < N; i++) {
          const a = r * N + i, b = Math.min(R - 1, r + 1) * N + i;
          x[i] = lerp(px[a], px[b]);
          y[i] = lerp(py[a], py[b]);
        }
        fillColumns(points, { x, y });
      }
    }
    const trailKey = `${r} ${px.length}`;
    if (trails != null && col(trails, 'xs').length === N && trailKey !== drawn.trails) {
      drawn.trails = trailKey;
      const lo = Math.max(0, r - TRAIL), hi = Math.min(r + 1, k);
      const xs = [], ys = [];
      for (let i = 0; i < N; i++) {
        const m = Math.max(0, hi - lo), tx = new Float64Array(m), ty = new Float64Array(m);
        for (let j = 0; j < m; j++) { tx[j] = px[(lo + j) * N + i]; ty[j] = py[(lo + j) * N + i]; }
        xs.push(tx); ys.push(ty);
      }
      fillColumns(trails, { xs, ys });
    }
    const tr = lerp(t[r], t[Math.min(R - 1, r + 1)]);
    const show = 0 < p && p < R - 1;
    lastCursor = [tr, show];
    moveCursors(lastCursor, !playing);
    const label = named('agents_time_label');
    // a new text re-lays the agents' figure out: while playing the time is in the title only
    if (label != null) {
      label.setv(playing ? { visible: false } : { text: `t = ${fmt(tr)}`, visible: true },
                 { sync: false });
    }
    const text = `t = ${fmt(tr)} of ${fmt(t[R - 1])}`;
    if (title.textContent !== text) { title.textContent = text; }
    const key = `${r} ${0 < r && r < R - 1} ${px.length}`;
    const graphDue = !playing || ticks - graphTick >= GRAPH_EVERY;
    if (key !== drawn.nodes && graphDue && drawNodes(r, 0 < r && r < R - 1)) {
      drawn.nodes = key;
      graphTick = ticks;
    }
    if (scrub.value !== String(r)) { scrub.value = String(r); }
    return true;
  }

  // ---------------------------------------------------------------- the clock
  let playing = 0;  // +1 forwards, -1 backwards, 0 stopped
  let pos = model.value;  // the record (fractional while playing) the page shows
  let p0 = 0, t0 = 0, raf = null;
  let ticks = 0, graphTick = -GRAPH_EVERY;  // frames played, and the last that drew the graph
  const stats = window.replayStats = window.replayStats || {};
  const perMs = () => model.end / Math.max(1e-9, model.seconds) / 1000;
  const mark = () => {
    buttons.play.classList.toggle('on', playing > 0);
    buttons.reverse.classList.toggle('on', playing < 0);
  };

  function tick(now) {
    if (!playing) { return; }
    const p = p0 + playing * Math.max(0, now - t0) * perMs();
    if ((playing > 0 && p >= model.end) || (playing < 0 && p <= 0)) {
      pos = playing > 0 ? model.end : 0;
      stats.ended = performance.now();
      stop();
      return;
    }
    pos = p;
    ticks += 1;
    const d0 = performance.now();
    if (drawAt(p)) { stats.frames += 1; }
    const d1 = performance.now();
    flushPaints();
    stats.draw_ms += d1 - d0;
    stats.paint_ms += performance.now() - d1;
    if (stats.last != null) { stats.max_gap_ms = Math.max(stats.max_gap_ms, now - stats.last); }
    stats.last = now;
    raf = requestAnimationFrame(tick);
  }

  // The graph's legend re-renders its DOM on every change of the node source it refers to
  // (and it is hidden while the nodes are coloured): while playing it holds no items.
  const holdLegend = () => {
    const legend = legendOf(named('network_figure'));
    if (legend == null || legendHeld != null || legend.items.length === 0) { return; }
    const empty = [];
    legendHeld = [legend, legend.items, empty];
    legend.setv({ items: empty }, { sync: false });
  };
  const releaseLegend = () => {
    if (legendHeld == null) { return; }
    const [legend, items, empty] = legendHeld;
    legendHeld = null;
    if (legend.items === empty) { legend.setv({ items }, { sync: false }); }  // else: the server's
  };

  function play(direction) {
    if (model.end < 1) { return; }
    if (direction > 0 && pos >= model.end) { pos = 0; }
    if (direction < 0 && pos <= 0) { pos = model.end; }
    cancelAnimationFrame(raf);
    playing = direction;
    p0 = pos;
    t0 = performance.now();
    Object.assign(stats, { started: t0, from: pos, direction, seconds: model.seconds,
                           end: model.end, frames: 0, ended: null, last: null,
                           draw_ms: 0, paint_ms: 0, max_gap_ms: 0 });
    mark();
    holdLegend();
    holdPaints();
    raf = requestAnimationFrame(tick);
  }

  function settle(r) {  // stop on record r and tell the server (one message)
    releasePaints();
    releaseLegend();
    cursorList = null;
    pos = Math.max(0, Math.min(model.end, r));
    drawAt(pos);
    if (model.value !== pos) { model.value = pos; }
  }

  function stop() {
    cancelAnimationFrame(raf);
    playing = 0;
    mark();
    settle(Math.round(pos));
  }

  const halt = () => { cancelAnimationFrame(raf); playing = 0; mark(); releasePaints(); };
  const go = (r) => { if (playing) { halt(); } settle(r); };
  buttons.play.addEventListener('click', () => play(1));
  buttons.reverse.addEventListener('click', () => play(-1));
  buttons.pause.addEventListener('click', () => { if (playing) { stop(); } });
  buttons.first.addEventListener('click', () => go(0));
  buttons.last.addEventListener('click', () => go(model.end));
  buttons.previous.addEventListener('click', () => go(Math.round(pos) - 1));
  buttons.next.addEventListener('click', () => go(Math.round(pos) + 1));
  scrub.addEventListener('input', () => {  // drawn in the page while the thumb moves
    if (playing) { halt(); }
    pos = Number(scrub.value);
    drawAt(pos);
  });
  scrub.addEventListener('change', () => settle(Number(scrub.value)));

  // ---------------------------------------------------------------- the server's changes
  const rebase = () => { p0 = pos; t0 = performance.now(); };
  model.on('value', () => {  // set by Python (a test, a story): show it, keep playing from it
    if (Math.round(pos) === model.value && !playing) { return; }
    if (model.value !== Math.round(pos)) {
      pos = model.value;
      if (playing) { rebase(); } else { drawAt(pos); }
    }
  });
  model.on('seconds', () => { if (playing) { rebase(); stats.seconds = model.seconds; } });
  model.on('end', () => {
    cursorList = null;  // a new result: its figures may be new
    scrub.max = String(model.end);
    if (pos > model.end) { pos = model.end; if (playing) { rebase(); } }
  });
  model.on('label', () => { if (!playing) { title.textContent = model.label; } });
  model.on('remove', () => { if (playing) { halt(); } });
  scrub.max = String(model.end);
  scrub.value = String(model.value);
  title.textContent = model.label;
  return root;
}
