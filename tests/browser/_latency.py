"""Slider → plot latency probes, shared by tests/browser/test_latency_probe.py and
benchmarks/app_latency.py (which loads this file by path; the JS lives only here).

The browser records everything in its own clock (``performance.now()``), so the Playwright
round trips and polling never enter a measurement:

* ``keys``: the time of every keydown (a capture listener on ``window``);
* ``thumbs``: every value the slider thumb shows (a MutationObserver on the handle's
  ``aria-valuetext``), read exactly from noUiSlider (``target.noUiSlider.get(true)``);
* ``changes``: for every change of the ``source`` or ``info`` model (``data`` replaced,
  streamed or patched; caught with ``Document.on_change``), the time of the change, the time of
  the next ``requestAnimationFrame`` (the repaint), and, at that frame, ``info[column][0]`` (the
  value the plotted data belongs to) and the value under the thumb.

Page-level helpers take a Playwright (sync API) ``Page``; ``trivial_app``/``serve_trivial``
are the floor to compare against: one FloatSlider whose ``value`` watcher redraws one line.
"""

from __future__ import annotations

import contextlib
import math
import socket
import statistics
import time
from collections.abc import Iterator
from typing import Any

CHROMIUM = "/usr/bin/chromium"
#: As in tests/browser/conftest.py (shared/notes/browser-testing.md): no background networking.
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]
VIEWPORT = {"width": 1600, "height": 1000}

TRIVIAL_HANDLE = ".slider-trivial .noUi-handle"
TRIVIAL_SOURCE = "trivial_line"  # the line's source also carries the value it was drawn for
TRIVIAL_COLUMN = "value"

#: True once the page's Bokeh document holds the named models.
JS_READY = """(names) => {
  if (!window.Bokeh || !Bokeh.documents || !Bokeh.documents.length) { return false; }
  return names.every((n) => Bokeh.documents.some((d) => d.get_model_by_name(n) != null));
}"""

#: Installs ``window.__lat`` (see the module docstring); idempotent per page.
JS_INSTALL = """({handle, source, info, column}) => {
  if (window.__lat) { return true; }
  const L = window.__lat = {keys: [], thumbs: [], changes: [], last: performance.now()};
  const model = (n) => { for (const d of Bokeh.documents) { const m = d.get_model_by_name(n);
                                                            if (m) { return m; } } return null; };
  const target = handle.closest('.noUi-target');
  const thumb = () => {
    if (target && target.noUiSlider) { const v = target.noUiSlider.get(true);
                                       return Number(Array.isArray(v) ? v[0] : v); }
    return parseFloat(handle.getAttribute('aria-valuetext'));
  };
  const plotted = () => {
    const m = model(info); if (!m) { return null; }
    const d = m.data; const c = d instanceof Map ? d.get(column) : d[column];
    return (c == null || c.length == 0) ? null : Number(c[0]);
  };
  const range = () => { const o = target && target.noUiSlider && target.noUiSlider.options;
                        return o ? [Number(o.range.min), Number(o.range.max)] : [null, null]; };
  L.thumb = thumb; L.plotted = plotted; L.range = range;
  window.addEventListener('keydown', () => { L.keys.push(performance.now()); }, true);
  new MutationObserver(() => { L.thumbs.push({t: performance.now(), v: thumb()}); })
    .observe(handle, {attributes: true, attributeFilter: ['aria-valuetext']});
  for (const doc of Bokeh.documents) {
    doc.on_change((ev) => {
      const m = ev.model; if (m == null || (m.name !== source && m.name !== info)) { return; }
      if (ev.attr !== undefined && ev.attr !== 'data') { return; }
      const rec = {name: m.name, t: performance.now(), frame: null, plotted: null, thumb: null};
      L.changes.push(rec); L.last = rec.t;
      requestAnimationFrame(() => { rec.frame = performance.now(); rec.plotted = plotted();
                                    rec.thumb = thumb(); });
    });
  }
  return true;
}"""

#: Where the records stand now (taken just before an action).
JS_MARK = """() => ({k: __lat.keys.length, c: __lat.changes.length, h: __lat.thumbs.length,
                     now: performance.now(), thumb: __lat.thumb(), range: __lat.range()})"""

#: For the key pressed after ``mark``: null until the ``source`` model has changed since and a
#: repainted change shows ``info[column]`` equal to the value now under the thumb; then the
#: latencies (ms) from keydown to that change and to its repaint.
JS_STEP_DONE = """({mark, source, rtol}) => {
  const L = window.__lat;
  if (L.keys.length <= mark.k) { return null; }
  const t0 = L.keys[mark.k]; const v = L.thumb();
  const near = (a, b) => a != null
    && Math.abs(a - b) <= rtol * Math.max(1, Math.abs(a), Math.abs(b));
  let src = false;
  for (let i = mark.c; i < L.changes.length; i++) {
    const r = L.changes[i];
    if (r.t < t0) { continue; }
    src = src || r.name === source;
    if (r.frame == null) { return null; }
    if (src && near(r.plotted, v)) {
      return {change_ms: r.t - t0, paint_ms: r.frame - t0, value: v};
    }
  }
  return null;
}"""

#: True when no watched model has changed for ``ms`` milliseconds.
JS_QUIET = """(ms) => performance.now() - window.__lat.last > ms"""

#: Geometry for a drag: the handle's centre and the slider track's ends (page pixels).
JS_TRACK = """(h) => { const b = h.getBoundingClientRect();
  const r = (h.closest('.noUi-base') || h.closest('.noUi-target')).getBoundingClientRect();
  return {x: b.left + b.width / 2, y: b.top + b.height / 2, left: r.left, right: r.right}; }"""

#: When the plot came to show the thumb's value for good, counted from ``t`` (ms, clipped at 0):
#: the repaint of the first ``source`` change from the last one before ``t`` on whose
#: ``info[column]`` is the value now under the thumb; null while there is none.
JS_SHOWN_AFTER = """({t, source, rtol}) => {
  const L = window.__lat; const v = L.thumb();
  const near = (a, b) => a != null
    && Math.abs(a - b) <= rtol * Math.max(1, Math.abs(a), Math.abs(b));
  const src = L.changes.filter((r) => r.name === source);
  let i = src.length - 1;
  while (i > 0 && src[i].t >= t) { i--; }
  for (; i >= 0 && i < src.length; i++) {
    const r = src[i];
    if (r.frame != null && near(r.plotted, v)) { return Math.max(r.frame, t) - t; }
  }
  return null;
}"""

#: Records since ``mark``.
JS_SINCE = """(mark) => ({changes: __lat.changes.slice(mark.c), thumbs: __lat.thumbs.slice(mark.h),
                          now: performance.now(), thumb: __lat.thumb(), range: __lat.range()})"""

#: Relative tolerance for "the plotted value is the value under the thumb".
RTOL = 1e-6


def near(a: float | None, b: float | None, rtol: float = RTOL) -> bool:
    return (a is not None and b is not None
            and abs(a - b) <= rtol * max(1.0, abs(a), abs(b)))


def summarize(samples: list[float]) -> dict[str, float | int]:
    """Median and spread of a list of latencies (ms)."""
    xs = sorted(samples)
    if not xs:
        return {"n": 0}

    def pct(p: float) -> float:
        k = (len(xs) - 1) * p / 100.0
        lo, hi = math.floor(k), math.ceil(k)
        return xs[lo] + (xs[hi] - xs[lo]) * (k - lo)

    return {"n": len(xs), "median": statistics.median(xs), "p10": pct(10), "p90": pct(90),
            "p95": pct(95), "min": xs[0], "max": xs[-1], "mean": statistics.fmean(xs)}


def open_probe(page, url: str | None, handle_css: str, source: str, info: str, column: str,
               *, timeout_ms: float = 180_000, quiet_ms: float = 1000):
    """Load ``url`` (None: the page is already loaded), wait for the models and the slider,
    install the probe and wait until the page has been quiet for ``quiet_ms``; the handle."""
    if url is not None:
        page.goto(url, timeout=timeout_ms)
    page.wait_for_function(JS_READY, arg=[source, info], timeout=timeout_ms, polling=100)
    handle = page.locator(handle_css).first
    handle.wait_for(state="visible", timeout=timeout_ms)
    page.evaluate(JS_INSTALL, {"handle": handle.element_handle(), "source": source,
                               "info": info, "column": column})
    wait_quiet(page, quiet_ms, timeout_ms)
    return handle


def wait_quiet(page, quiet_ms: float, timeout_ms: float = 120_000) -> None:
    page.wait_for_function(JS_QUIET, arg=quiet_ms, timeout=timeout_ms, polling=50)


def step_latencies(page, handle, source: str, n: int = 30, *, settle_ms: float = 300,
                   step_timeout_ms: float = 60_000) -> list[dict[str, float]]:
    """Press ArrowRight (ArrowLeft once the thumb is at the end) on ``handle`` ``n`` times;
    after each press wait for the plot to show the new value, then for ``settle_ms`` of quiet.
    One record per press: ``change_ms`` (keydown → source change in the browser),
    ``paint_ms`` (keydown → the next animation frame), ``value``."""
    out = []
    key = "ArrowRight"
    for _ in range(n):
        mark = page.evaluate(JS_MARK)
        lo, hi = mark["range"]
        if near(mark["thumb"], hi):
            key = "ArrowLeft"
        elif near(mark["thumb"], lo):
            key = "ArrowRight"
        handle.press(key)
        out.append(page.wait_for_function(
            JS_STEP_DONE, arg={"mark": mark, "source": source, "rtol": RTOL},
            timeout=step_timeout_ms, polling=20).json_value())
        wait_quiet(page, settle_ms, step_timeout_ms)
    return out


def drag(page, handle, source: str, seconds: float = 3.0, *, tail_ms: float = 300,
         release_timeout_ms: float = 60_000, move_every_s: float = 0.016) -> dict[str, Any]:
    """Home the thumb, then drag it with the mouse from the left end of the track to the
    right end over ``seconds`` (a move every ``move_every_s``), and count what was plotted.

    Returns ``distinct`` (distinct ``info[column]`` values painted after a change of
    ``source`` while the button was down), ``matching`` (how many of those equalled the value
    under the thumb at that frame), both per second; ``thumb_distinct`` (values the thumb
    passed); ``release_ms`` (mouse-up → the repaint showing the thumb's final value, None if
    none within ``release_timeout_ms``) and ``final_match``; the lists ``plotted_values``
    (painted during the drag) and ``thumb_values``."""
    mark = page.evaluate(JS_MARK)
    handle.press("Home")
    if not near(mark["thumb"], mark["range"][0]):
        with contextlib.suppress(Exception):
            page.wait_for_function(JS_SHOWN_AFTER, arg={"t": mark["now"], "source": source,
                                                        "rtol": RTOL},
                                   timeout=release_timeout_ms, polling=50)
    wait_quiet(page, 500)
    page.wait_for_timeout(400)  # noUiSlider animates the thumb to its new place for ~0.3 s
    g = handle.evaluate(JS_TRACK)
    y, x0, x1 = g["y"], g["x"], g["right"] - 1
    page.mouse.move(x0, y)
    mark = page.evaluate(JS_MARK)
    page.mouse.down()
    t_start = time.perf_counter()
    while (elapsed := time.perf_counter() - t_start) < seconds:
        page.mouse.move(x0 + (x1 - x0) * elapsed / seconds, y)
        time.sleep(move_every_s)
    page.mouse.move(x1, y)
    t_up = page.evaluate("() => performance.now()")
    page.mouse.up()
    duration = time.perf_counter() - t_start
    t_down = mark["now"]
    shown = None
    with contextlib.suppress(Exception):
        shown = page.wait_for_function(JS_SHOWN_AFTER, arg={"t": t_up, "source": source,
                                                            "rtol": RTOL},
                                       timeout=release_timeout_ms, polling=20).json_value()
        wait_quiet(page, tail_ms, release_timeout_ms)
    rec = page.evaluate(JS_SINCE, mark)
    painted = [c for c in rec["changes"] if c["name"] == source and c["frame"] is not None
               and c["plotted"] is not None]
    during = [c for c in painted if t_down <= c["frame"] <= t_up]
    distinct, matching = [], []
    for c in during:
        if not any(near(c["plotted"], v) for v in distinct):
            distinct.append(c["plotted"])
            if near(c["plotted"], c["thumb"]):
                matching.append(c["plotted"])
    thumbs = [t["v"] for t in rec["thumbs"]]
    final_plotted = painted[-1]["plotted"] if painted else None
    return {"seconds": duration, "t_down": t_down, "t_up": t_up,
            "source_changes": len(during), "distinct": len(distinct),
            "distinct_per_s": len(distinct) / duration, "matching": len(matching),
            "matching_per_s": len(matching) / duration,
            "thumb_distinct": len({round(v, 9) for v in thumbs}),
            "after_release_changes": len(painted) - len(during),
            "release_ms": shown,
            "final_match": near(final_plotted, rec["thumb"]),
            "plotted_values": distinct, "thumb_values": thumbs}


# -- the trivial app: the floor every latency is compared with ------------------------------

def trivial_app():
    """One FloatSlider (0..10, step 0.1) whose ``value`` watcher replaces the data of the one
    line of a figure; the source also carries the value it was drawn for (column ``value``)."""
    import numpy as np
    import panel as pn
    from bokeh.models import ColumnDataSource
    from bokeh.plotting import figure

    x = np.linspace(0.0, 2.0 * np.pi, 200)

    def data(v: float) -> dict:
        return {"x": x, "y": np.sin(x * (1.0 + v)), "value": np.full(x.size, float(v))}

    slider = pn.widgets.FloatSlider(start=0.0, end=10.0, step=0.1, value=0.0, width=500,
                                    css_classes=["slider-trivial"], label="v")
    source = ColumnDataSource(data(slider.value), name=TRIVIAL_SOURCE)
    fig = figure(height=250, width=500, toolbar_location=None)
    fig.line("x", "y", source=source)
    slider.param.watch(lambda e: setattr(source, "data", data(e.new)), "value")
    return pn.Column(slider, pn.pane.Bokeh(fig))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serve_trivial() -> Iterator[str]:
    """Serve ``trivial_app`` on a free 127.0.0.1 port (threaded); yields the page URL."""
    with serve_app(trivial_app, "trivial") as url:
        yield url


@contextlib.contextmanager
def serve_app(app, name: str) -> Iterator[str]:
    """Serve the Panel app ``app`` (a callable) at ``/name`` on a free 127.0.0.1 port."""
    import panel as pn

    port = _free_port()
    server = pn.serve({name: app}, port=port, address="127.0.0.1",
                      threaded=True, show=False,
                      websocket_origin=[f"127.0.0.1:{port}", f"localhost:{port}"])
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.05)
        yield f"http://127.0.0.1:{port}/{name}"
    finally:
        server.stop()


# -- where the browser's time goes: long tasks and the JS profiler (additive) ---------------

#: Records every long task (> 50 ms on the main thread) in ``window.__lt`` as {t, d} (ms).
JS_LONGTASKS = """() => {
  if (window.__lt) { return true; }
  window.__lt = [];
  try {
    new PerformanceObserver((list) => {
      for (const e of list.getEntries()) { window.__lt.push({t: e.startTime, d: e.duration}); }
    }).observe({type: 'longtask', buffered: true});
  } catch (e) { return false; }
  return true;
}"""

#: Long tasks that started in [t0, t1] (browser clock, ms).
JS_LONGTASKS_BETWEEN = """([t0, t1]) => (window.__lt || []).filter((e) => e.t >= t0 && e.t <= t1)"""


def install_longtasks(page) -> bool:
    return bool(page.evaluate(JS_LONGTASKS))


def long_tasks_between(page, t0: float, t1: float) -> list[float]:
    """Durations (ms) of the long tasks that started between ``t0`` and ``t1``."""
    return [e["d"] for e in page.evaluate(JS_LONGTASKS_BETWEEN, [t0, t1])]


def start_profiler(page, interval_us: int = 200):
    """A CDP session with Chromium's sampling JS profiler running; pass it to ``stop_profiler``."""
    cdp = page.context.new_cdp_session(page)
    cdp.send("Profiler.enable")
    cdp.send("Profiler.setSamplingInterval", {"interval": interval_us})
    cdp.send("Profiler.start")
    return cdp


def stop_profiler(cdp, top: int = 15) -> list[dict[str, Any]]:
    """Stop the profiler; its ``top`` entries by self time: ``function``, ``where``
    (file:line), ``self_ms``, ``share`` (of the sampled time, idle excluded)."""
    prof = cdp.send("Profiler.stop")["profile"]
    cdp.detach()
    nodes = {n["id"]: n["callFrame"] for n in prof["nodes"]}
    parent = {c: n["id"] for n in prof["nodes"] for c in n.get("children", [])}

    def where(cf) -> str:
        url = (cf.get("url") or "").rsplit("/", 1)[-1].split("?")[0]
        return f"{url}:{cf.get('lineNumber', -1) + 1}" if url else ""

    def named(node_id) -> str:
        cf = nodes[node_id]
        return f"{cf.get('functionName') or '(anonymous)'} {where(cf)}".strip()

    self_us: dict[tuple[str, str], float] = {}
    for node_id, dt in zip(prof.get("samples", []), prof.get("timeDeltas", []), strict=False):
        cf = nodes.get(node_id)
        if cf is None:
            continue
        name = cf.get("functionName") or "(anonymous)"
        # a built-in (no script of its own) is named with the script functions that called it
        chain, up = [], node_id
        while up in parent and len(chain) < 3:
            up = parent[up]
            if where(nodes[up]):
                chain.append(named(up))
        via = where(cf) or " < ".join(chain)
        self_us[(name, via)] = self_us.get((name, via), 0.0) + max(dt, 0)
    busy = {k: v for k, v in self_us.items() if k[0] not in ("(idle)", "(program)")}
    total = sum(busy.values()) or 1.0
    rows = sorted(busy.items(), key=lambda kv: -kv[1])[:top]
    return [{"function": k[0], "where": k[1], "self_ms": round(v / 1e3, 1),
             "share": round(v / total, 3)} for k, v in rows]


def profiled_steps(page, handle, source: str, n: int = 5, *, settle_ms: float = 300,
                   top: int = 15) -> dict[str, Any]:
    """``step_latencies`` for ``n`` key steps, with long tasks recorded and the JS profiler
    running: ``long_ms`` (the sum of the long tasks of each step, from its keydown to the
    quiet after it), ``longest_ms`` per step, and the profile's ``top`` entries."""
    install_longtasks(page)
    cdp = start_profiler(page)
    per_step, longest, samples = [], [], []
    for _ in range(n):
        t0 = page.evaluate("() => performance.now()")
        samples += step_latencies(page, handle, source, 1, settle_ms=settle_ms)
        t1 = page.evaluate("() => performance.now()")
        tasks = long_tasks_between(page, t0, t1)
        per_step.append(sum(tasks))
        longest.append(max(tasks, default=0.0))
    return {"long_ms": per_step, "longest_ms": longest, "samples": samples,
            "profile": stop_profiler(cdp, top)}


# -- what the page holds and what repaints per update (additive) -----------------------------

#: Counts of the page's Bokeh models by type, its DOM nodes (shadow trees included) and the
#: names of its figures.
JS_CENSUS = """() => {
  const c = {}; let models = 0; const figures = [];
  for (const doc of Bokeh.documents) {
    for (const m of doc.all_models) {
      c[m.type] = (c[m.type] || 0) + 1; models++;
      if (m.type === 'Figure' || m.type === 'Plot') { figures.push(m.name || m.id); }
    }
  }
  let dom = 0, shadows = 0;
  const walk = (root) => { for (const el of root.querySelectorAll('*')) {
    dom++; if (el.shadowRoot) { shadows++; walk(el.shadowRoot); } } };
  walk(document);
  const axes = Object.keys(c).filter((k) => k.endsWith('Axis'))
    .reduce((s, k) => s + c[k], 0);
  return {figures, models, dom_nodes: dom, shadow_roots: shadows, axes,
          legends: c.Legend || 0, legend_items: c.LegendItem || 0, grids: c.Grid || 0,
          renderers: c.GlyphRenderer || 0, sources: c.ColumnDataSource || 0};
}"""

#: Wraps Bokeh's PlotView.paint to count each figure's paints and their time in ``__paints``.
JS_COUNT_PAINTS = """() => {
  if (window.__paints) { for (const k in window.__paints) { delete window.__paints[k]; }
                         return true; }
  const out = window.__paints = {};
  const cls = Bokeh.Models.get('Figure') || Bokeh.Models.get('Plot');
  const PV = cls && cls.prototype.default_view;
  if (!PV) { return false; }
  const paint = PV.prototype.paint;
  PV.prototype.paint = function (...args) {
    const t0 = performance.now(); const r = paint.apply(this, args);
    const k = this.model.name || this.model.id; const o = out[k] = out[k] || {n: 0, ms: 0};
    o.n++; o.ms += performance.now() - t0; return r;
  };
  return true;
}"""

#: Takes app/components/js/paint_patch.js off again (for an A/B in one server); True if it was on.
JS_UNPATCH = """() => {
  const p = Bokeh.require('core/dom').InlineStyleSheet.prototype;
  const v = Bokeh.require('core/visuals/visual').VisualProperties.prototype;
  if (p._update_unpatched === undefined || v._get_css_value_unpatched === undefined) {
    return false; }
  const view = Bokeh.require('models/layouts/layout_dom').LayoutDOMView.prototype;
  if (view._unbatch !== undefined) { view._unbatch(); }
  p._update = p._update_unpatched; v._get_css_value = v._get_css_value_unpatched; return true;
}"""


def census(page) -> dict[str, Any]:
    return page.evaluate(JS_CENSUS)


def count_paints(page) -> bool:
    """Start (or reset) the per-figure paint counts; read them with :func:`paints`."""
    return bool(page.evaluate(JS_COUNT_PAINTS))


def paints(page) -> dict[str, dict[str, float]]:
    return page.evaluate("() => JSON.parse(JSON.stringify(window.__paints || {}))")


def unpatch(page) -> bool:
    return bool(page.evaluate(JS_UNPATCH))
