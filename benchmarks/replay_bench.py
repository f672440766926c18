"""(11) replay: the agents' replay played in the page (#20, item 2), in headless Chromium.

``panel serve app`` (the served page, with its Content-Security-Policy) on the default
scenario (T = 10): one whole replay at each speed, timed by the page's own clock
(``window.replayStats``, performance.now() at Play and at the end), the frames it drew per
second, the longest gap between two frames, its JavaScript time per frame, and the websocket
frames the page sent while it played (a Bokeh message is 3 frames), and Chromium's CPU time
per drawn frame (/proc, through psutil: what a frame costs whatever the load). Targets: 1× in
15 ± 1 s, ≥ 30 frames a second, no message per frame.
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
            page.locator(".agents-card").scroll_into_view_if_needed()
            for label in SPEEDS[:1] if quick else SPEEDS:
                page.locator(".replay-speed button", has_text=label).click()
                page.wait_for_timeout(1000)
                cpu0 = _chromium_cpu()
                stats = replay.play_to_the_end(page, 120, sent)
                cpu1 = _chromium_cpu()
                frames = max(1, stats["frames"])
                rows.append({"speed": label, "length_s": stats["length_s"],
                             "expected_s": stats["seconds"], "records": stats["end"] + 1,
                             "frames": stats["frames"], "frames_per_s": stats["frames_per_s"],
                             "max_gap_ms": stats["max_gap_ms"],
                             "js_ms_per_frame": stats["draw_ms"] / max(1, stats["frames"]),
                             "ws_frames_sent": stats["sent"],
                             "renderer_cpu_ms_per_frame":
                                 1e3 * (cpu1["renderer"] - cpu0["renderer"]) / frames,
                             "chromium_cpu_ms_per_frame":
                                 1e3 * (cpu1["all"] - cpu0["all"]) / frames})
        finally:
            browser.close()
    return rows


def replay_benchmark(quick: bool, log) -> dict[str, Any]:
    from .machine import load_average

    for sub in ("tests", "tests/browser"):  # tests/browser/_support imports tests/_servers
        if str(REPO / sub) not in sys.path:
            sys.path.insert(0, str(REPO / sub))
    from _support import free_port, start_server, stop_server, wait_for_port  # noqa: PLC0415

    log("(11) replay: one whole replay per speed in Chromium, timed by the page")
    load0 = load_average()
    port = free_port()
    exe = Path(sys.executable).with_name("panel")
    server = start_server(
        [str(exe), "serve", "app", "--port", str(port), "--address", "127.0.0.1",
         f"--allow-websocket-origin=127.0.0.1:{port}"], cwd=REPO)
    t0 = time.perf_counter()
    try:
        wait_for_port(port, timeout=120)
        rows = _replays(f"http://127.0.0.1:{port}/app", quick)
    except (subprocess.SubprocessError, OSError, AssertionError, TimeoutError) as exc:
        return {"skipped": f"the replay could not be measured: {exc}", "rows": []}
    finally:
        stop_server(server)
    one = next((r for r in rows if r["speed"] == "1×"), None)
    notes = [f"load average {load0} at the start, {load_average()} at the end; "
             f"{time.perf_counter() - t0:.0f} s"]
    if one:
        lo, hi = TARGETS["one_x_s"]
        notes.append(f"1×: {one['length_s']:.2f} s (target {lo:g}-{hi:g} s), "
                     f"{one['frames_per_s']:.1f} frames/s (target ≥ {TARGETS['frames_per_s']:g})")
    return {"rows": rows, "targets": TARGETS, "notes": notes}


def format_report(res: dict[str, Any]) -> str:
    if res.get("skipped"):
        return f"replay skipped: {res['skipped']}"
    head = ("speed", "length s", "expected s", "records", "frames", "frames/s", "max gap ms",
            "JS ms/frame", "renderer CPU ms/frame", "Chromium CPU ms/frame", "ws frames sent")
    lines = [" | ".join(head), " | ".join("---" for _ in head)]
    for r in res["rows"]:
        lines.append(" | ".join([r["speed"], f"{r['length_s']:.2f}", f"{r['expected_s']:g}",
                                 str(r["records"]), str(r["frames"]),
                                 f"{r['frames_per_s']:.1f}", f"{r['max_gap_ms']:.0f}",
                                 f"{r['js_ms_per_frame']:.1f}",
                                 f"{r.get('renderer_cpu_ms_per_frame', float('nan')):.1f}",
                                 f"{r.get('chromium_cpu_ms_per_frame', float('nan')):.1f}",
                                 str(r["ws_frames_sent"])]))
    return "\n".join(lines + [""] + [f"- {n}" for n in res.get("notes", [])])
