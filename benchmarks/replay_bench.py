"""(12) replay: the agents' replay played in the page (#20, item 2), in headless Chromium.

``panel serve app`` (the served page, with its Content-Security-Policy) on the default
scenario (T = 10): one whole replay at each speed, timed by the page's own clock
(``window.replayStats``, performance.now() at Play and at the end); the frames painted per
second (the agents' figure's own paints, counted on its PlotView, beside the browser's
requestAnimationFrame frames), the frames the player drew, the longest gap between two
frames, its JavaScript time per frame (drawing, and the figures' paints it makes at the end
of a frame), the main thread's long tasks, the websocket frames
the page sent while it played (a Bokeh message is 3 frames), and Chromium's CPU time per
painted frame (/proc, through psutil). Targets: 1× in 15 ± 1 s, ≥ 30 painted frames a
second, no message per frame.

``python -m benchmarks.replay_bench OLD_TREE`` is the A/B: the replays of an exported older
commit (``git archive C | tar -x -C OLD_TREE``) and of this checkout, interleaved.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TARGETS = {"one_x_s": (14.0, 16.0), "frames_per_s": 30.0}
SPEEDS = ("1×", "2×", "4×")


def _load(name: str):
    path = REPO / "tests" / "browser" / f"{name}.py"
    mod = sys.modules.get(name)
    if mod is not None and Path(getattr(mod, "__file__", "")).resolve() == path:
        return mod
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


#: Counts, from Play on, the browser's animation frames (a requestAnimationFrame loop: the
#: frames the main thread was free to show) and the agents' figure's own paints (its
#: PlotView's paint, wrapped on the instance), and the main thread's long tasks (> 50 ms).
JS_COUNT = """() => {
  const fig = Bokeh.documents[0].get_model_by_name('agents_figure');
  const v = Bokeh.index.find_one(fig);
  const P = window.__replayPaints = {raf: 0, paints: 0, long_ms: 0, long: 0, on: true};
  const name = typeof v._actual_paint === 'function' ? '_actual_paint' : 'paint';
  if (!v.__counted) {
    const paint = v[name];
    v[name] = function (...a) { if (window.__replayPaints.on) { window.__replayPaints.paints += 1; }
                                return paint.apply(this, a); };
    v.__counted = true;
  }
  const loop = () => { if (P.on) { P.raf += 1; requestAnimationFrame(loop); } };
  requestAnimationFrame(loop);
  if (window.PerformanceObserver && !window.__replayLong) {
    window.__replayLong = new PerformanceObserver((l) => { for (const e of l.getEntries()) {
      window.__replayPaints.long += 1; window.__replayPaints.long_ms += e.duration; } });
    try { window.__replayLong.observe({type: 'longtask'}); } catch (e) { }
  }
  return name;
}"""
JS_COUNT_STOP = """() => { const P = window.__replayPaints; P.on = false;
  return Object.assign({}, P); }"""

#: The page's first run is complete (its last result is drawn).
JS_COMPLETE = """() => { const d = Bokeh.documents[0] && Bokeh.documents[0]
  .get_model_by_name('run_info'); if (!d) return false;
  const c = d.data instanceof Map ? d.data.get('complete') : d.data.complete;
  return c.length > 0 && c[0] == true; }"""


def _chromium_cpu() -> dict[str, float]:
    """CPU seconds (user + system) so far of this process's Chromium processes: the
    renderers and all of them. Unlike frames per second, this hardly depends on the load."""
    import psutil

    out = {"renderer": 0.0, "all": 0.0}
    for p in psutil.Process().children(recursive=True):
        try:
            cmd = " ".join(p.cmdline())
            if "chrom" not in cmd:
                continue
            t = p.cpu_times()
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
        out["all"] += t.user + t.system
        if "--type=renderer" in cmd:
            out["renderer"] += t.user + t.system
    return out


def _replays(url: str, quick: bool) -> list[dict[str, Any]]:
    from playwright.sync_api import sync_playwright

    probes, replay, support = _load("_latency"), _load("_replay_probe"), _load("_support")
    rows = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=probes.CHROMIUM,
                                     args=probes.CHROMIUM_FLAGS, headless=True)
        try:
            page = browser.new_context(viewport=probes.VIEWPORT).new_page()
            sent = replay.SentFrames(page)
            console: list[str] = []
            page.on("console", lambda m: console.append(m.text))
            page.goto(url, timeout=180_000)
            support.wait_for(page, lambda: any(support.WS_OPEN in c for c in console),
                             "the websocket", 180)
            support.wait_for(page, lambda: page.evaluate(
                "() => { const d = Bokeh.documents[0] && Bokeh.documents[0]"
                ".get_model_by_name('replay_times'); if (!d) return 0;"
                " const c = d.data instanceof Map ? d.data.get('t') : d.data.t;"
                " return c.length; }") > 1, "the first result in the page", 300)
            support.wait_for(page, lambda: page.evaluate(JS_COMPLETE), "the complete run", 300)
            page.wait_for_timeout(2000)
            page.locator(".agents-card").scroll_into_view_if_needed(timeout=120_000)
            for label in SPEEDS[:1] if quick else SPEEDS:
                page.locator(".replay-speed button", has_text=label).click()
                page.wait_for_timeout(1000)
                page.locator(".agents-player button.first").click()
                page.wait_for_timeout(300)
                page.evaluate(JS_COUNT)
                cpu0 = _chromium_cpu()
                stats = replay.play_from_here(page, 120, sent)
                cpu1 = _chromium_cpu()
                counts = page.evaluate(JS_COUNT_STOP)
                frames = max(1, counts["paints"])
                length = stats["length_s"]
                rows.append({"speed": label, "length_s": stats["length_s"],
                             "expected_s": stats["seconds"], "records": stats["end"] + 1,
                             "frames": stats["frames"], "frames_per_s": counts["paints"] / length,
                             "drawn_per_s": stats["frames_per_s"],
                             "raf_per_s": counts["raf"] / length, "paints": counts["paints"],
                             "long_tasks_ms_per_s": counts["long_ms"] / length,
                             "max_gap_ms": stats["max_gap_ms"],
                             "js_ms_per_frame": stats["draw_ms"] / max(1, stats["frames"]),
                             "paint_ms_per_frame":
                                 stats.get("paint_ms", 0.0) / max(1, stats["frames"]),
                             "ws_frames_sent": stats["sent"],
                             "renderer_cpu_ms_per_frame":
                                 1e3 * (cpu1["renderer"] - cpu0["renderer"]) / frames,
                             "chromium_cpu_ms_per_frame":
                                 1e3 * (cpu1["all"] - cpu0["all"]) / frames})
        finally:
            browser.close()
    return rows


def _serve_and_replay(tree: Path, quick: bool) -> list[dict[str, Any]]:
    """``panel serve app`` of the source tree ``tree`` (this checkout, or an export of another
    commit for an A/B run), and its replays."""
    import os

    for sub in ("tests", "tests/browser"):  # tests/browser/_support imports tests/_servers
        if str(REPO / sub) not in sys.path:
            sys.path.insert(0, str(REPO / sub))
    from _support import free_port, start_server, stop_server, wait_for_port  # noqa: PLC0415

    port = free_port()
    exe = Path(sys.executable).with_name("panel")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    server = start_server(
        [str(exe), "serve", "app", "--port", str(port), "--address", "127.0.0.1",
         f"--allow-websocket-origin=127.0.0.1:{port}"], cwd=tree, env=env)
    try:
        wait_for_port(port, timeout=300)
        return _replays(f"http://127.0.0.1:{port}/app", quick)
    finally:
        stop_server(server)


def replay_benchmark(quick: bool, log) -> dict[str, Any]:
    from .machine import load_average

    log("(12) replay: one whole replay per speed in Chromium, timed by the page")
    load0 = load_average()
    t0 = time.perf_counter()
    try:
        rows = _serve_and_replay(REPO, quick)
    except (subprocess.SubprocessError, OSError, AssertionError, TimeoutError) as exc:
        return {"skipped": f"the replay could not be measured: {exc}", "rows": []}
    one = next((r for r in rows if r["speed"] == "1×"), None)
    notes = [f"load average {load0} at the start, {load_average()} at the end; "
             f"{time.perf_counter() - t0:.0f} s"]
    if one:
        lo, hi = TARGETS["one_x_s"]
        notes.append(f"1×: {one['length_s']:.2f} s (target {lo:g}-{hi:g} s), "
                     f"{one['frames_per_s']:.1f} painted frames/s of the agents' figure "
                     f"(target ≥ {TARGETS['frames_per_s']:g})")
    return {"rows": rows, "targets": TARGETS, "notes": notes}


def ab(old: Path, rounds: int, quick: bool) -> str:
    """A/B in one sitting: ``rounds`` times the old tree's replays, then this checkout's
    (interleaved, so both see the same load); a table of every run with the load."""
    from .machine import load_average

    head = ("run", "code", "load (1 min)", "speed", "length s", "painted frames/s",
            "rAF frames/s", "JS ms/frame", "long tasks ms/s", "renderer CPU ms/frame",
            "ws frames sent")
    lines = [" | ".join(head), " | ".join("---" for _ in head)]
    for k in range(rounds):
        for name, tree in (("old", old), ("new", REPO)):
            load = load_average().split()[0]
            try:
                rows = _serve_and_replay(tree, quick)
            except Exception as exc:  # noqa: BLE001 - one failed run (a loaded page) is a row
                lines.append(f"{k + 1} | {name} | {load} | failed: {type(exc).__name__}")
                print(lines[-1], flush=True)
                continue
            for r in rows:
                lines.append(" | ".join([str(k + 1), name, load, r["speed"],
                                         f"{r['length_s']:.2f}", f"{r['frames_per_s']:.1f}",
                                         f"{r['raf_per_s']:.1f}", f"{r['js_ms_per_frame']:.1f}",
                                         f"{r['long_tasks_ms_per_s']:.0f}",
                                         f"{r['renderer_cpu_ms_per_frame']:.1f}",
                                         str(r["ws_frames_sent"])]))
                print(lines[-1], flush=True)
    return "\n".join(lines)


def format_report(res: dict[str, Any]) -> str:
    if res.get("skipped"):
        return f"replay skipped: {res['skipped']}"
    head = ("speed", "length s", "expected s", "records", "frames drawn", "painted frames/s",
            "rAF frames/s", "max gap ms",
            "JS ms/frame", "paint ms/frame", "renderer CPU ms/frame", "Chromium CPU ms/frame",
            "ws frames sent")
    lines = [" | ".join(head), " | ".join("---" for _ in head)]
    for r in res["rows"]:
        lines.append(" | ".join([r["speed"], f"{r['length_s']:.2f}", f"{r['expected_s']:g}",
                                 str(r["records"]), str(r["frames"]),
                                 f"{r['frames_per_s']:.1f}",
                                 f"{r.get('raf_per_s', float('nan')):.1f}",
                                 f"{r['max_gap_ms']:.0f}",
                                 f"{r['js_ms_per_frame']:.1f}",
                                 f"{r.get('paint_ms_per_frame', float('nan')):.1f}",
                                 f"{r.get('renderer_cpu_ms_per_frame', float('nan')):.1f}",
                                 f"{r.get('chromium_cpu_ms_per_frame', float('nan')):.1f}",
                                 str(r["ws_frames_sent"])]))
    return "\n".join(lines + [""] + [f"- {n}" for n in res.get("notes", [])])


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="A/B of the replay: an exported old tree and this one")
    ap.add_argument("old", type=Path, help="an export of the old commit (git archive C | tar -x)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="1× only")
    a = ap.parse_args()
    print(ab(a.old.resolve(), a.rounds, a.quick))
