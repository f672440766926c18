"""Slider → plot latency of a served page, measured in headless Chromium.

* ``trivial_round_trip(n)``: the floor. Serves its own trivial Panel app (one FloatSlider
  whose ``value`` watcher replaces one line's ColumnDataSource) and measures it like the next.
* ``slider_to_plot(url, handle_css, source_name, info_name, value_column, n)``: presses
  ArrowRight on the slider handle ``n`` times; each sample is keydown → the first change of
  ``source_name`` after which ``info_name[value_column][0]`` equals the value under the thumb,
  and → the animation frame after it (the repaint).
* ``drag_rate(url, handle_css, source_name, info_name, value_column, seconds)``: one continuous
  mouse drag across the slider; distinct plotted values per second and how many of them were
  the value under the thumb when painted.

Times are taken in the browser's clock (``performance.now()``), so Playwright's round trips do
not enter them. The browser-side probes are in tests/browser/_latency.py (one copy, shared with
tests/browser/test_latency_probe.py); this module loads that file by path.

    .venv/bin/python -m benchmarks.app_latency [URL]   # the trivial floor, and URL if given
    .venv/bin/python -m benchmarks.app_latency --profile URL   # long tasks + JS profile
    .venv/bin/python -m benchmarks.app_latency --ab URL [ROUNDS]   # paint patch on / off
    .venv/bin/python -m benchmarks.app_latency --idle URL [SECONDS]   # an idle page's CPU
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
_PROBES = REPO / "tests" / "browser" / "_latency.py"


def _load_probes():
    mod = sys.modules.get("_latency")
    if mod is not None and Path(getattr(mod, "__file__", "")).resolve() == _PROBES:
        return mod
    spec = importlib.util.spec_from_file_location("_latency", _PROBES)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["_latency"] = mod  # the same module object the browser tests import
    spec.loader.exec_module(mod)
    return mod


probes = _load_probes()

#: The dashboard's γ slider and the sources its plots are drawn from.
DASHBOARD = {"handle_css": ".slider-gamma .noUi-handle", "source_name": "gain_mean",
             "info_name": "run_info", "value_column": "gamma"}


@contextlib.contextmanager
def _page() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=probes.CHROMIUM,
                                     args=probes.CHROMIUM_FLAGS, headless=True)
        try:
            page = browser.new_context(viewport=probes.VIEWPORT).new_page()
            yield page
        finally:
            browser.close()


def _latency_result(samples: list[dict[str, float]]) -> dict[str, Any]:
    return {"paint_ms": probes.summarize([s["paint_ms"] for s in samples]),
            "change_ms": probes.summarize([s["change_ms"] for s in samples]),
            "samples_paint_ms": [round(s["paint_ms"], 2) for s in samples]}


def slider_to_plot(url: str, handle_css: str, source_name: str, info_name: str,
                   value_column: str, n: int = 30, *, settle_ms: float = 300,
                   load_timeout_s: float = 180.0) -> dict[str, Any]:
    """Keydown → repaint of ``source_name`` showing the thumb's value, ``n`` times.

    Returns ``paint_ms`` and ``change_ms`` summaries (n, median, p10, p90, p95, min, max,
    mean) and the raw ``samples_paint_ms``."""
    with _page() as page:
        handle = probes.open_probe(page, url, handle_css, source_name, info_name, value_column,
                                   timeout_ms=load_timeout_s * 1000)
        samples = probes.step_latencies(page, handle, source_name, n, settle_ms=settle_ms)
    return {"url": url, **_latency_result(samples)}


def drag_rate(url: str, handle_css: str, source_name: str, info_name: str,
              value_column: str, seconds: float = 3.0, *,
              load_timeout_s: float = 180.0) -> dict[str, Any]:
    """One mouse drag across the slider over ``seconds``: ``distinct`` values of
    ``value_column`` painted (a change of ``source_name``) while the button was down,
    ``matching`` = how many equalled the value under the thumb at that frame (both also per
    second), ``thumb_distinct`` values the thumb passed, ``final_match`` after release."""
    with _page() as page:
        handle = probes.open_probe(page, url, handle_css, source_name, info_name, value_column,
                                   timeout_ms=load_timeout_s * 1000)
        res = probes.drag(page, handle, source_name, seconds)
    res.pop("plotted_values")
    res.pop("thumb_values")
    return {"url": url, **res}


def profiled(url: str, handle_css: str, source_name: str, info_name: str,
             value_column: str, n: int = 8, seconds: float = 3.0, *,
             load_timeout_s: float = 180.0, top: int = 15,
             unpatched: bool = False) -> dict[str, Any]:
    """Where the browser's time goes, in one page: ``n`` key steps with the long tasks of
    each (``long_ms``: their sum from keydown to the quiet after; ``longest_ms``) and the JS
    profiler's ``top`` entries by self time (``profile``); then one ``seconds`` drag with
    its long tasks (``drag_long_ms``, each task) and the drag's counts (``drag``).

    Also the page's ``census`` (figures, axes, legends, DOM nodes) and ``paints``: each
    figure's paints and their time over the key steps and over the drag. ``unpatched`` takes
    app/components/js/paint_patch.js off once the page is loaded (``patched``: was it on)."""
    with _page() as page:
        handle = probes.open_probe(page, url, handle_css, source_name, info_name, value_column,
                                   timeout_ms=load_timeout_s * 1000)
        patched = probes.unpatch(page) if unpatched else None
        census = probes.census(page)
        probes.count_paints(page)
        steps = probes.profiled_steps(page, handle, source_name, n, top=top)
        step_paints = probes.paints(page)
        probes.install_longtasks(page)
        probes.count_paints(page)
        res = probes.drag(page, handle, source_name, seconds)
        drag_paints = probes.paints(page)
        drag_tasks = probes.long_tasks_between(page, res["t_down"], res["t_up"])
    for key in ("plotted_values", "thumb_values"):
        res.pop(key)
    return {"url": url, "unpatched": unpatched, "patched": patched, "census": census,
            "paint_ms": probes.summarize([s["paint_ms"] for s in steps["samples"]]),
            "long_ms": probes.summarize(steps["long_ms"]),
            "longest_ms": probes.summarize(steps["longest_ms"]),
            "profile": steps["profile"], "drag": res,
            "drag_long_ms": probes.summarize(drag_tasks),
            "drag_long_ms_per_update": sum(drag_tasks) / max(res["source_changes"], 1),
            "paints_per_step": {k: {"n": v["n"] / max(n, 1), "ms": v["ms"] / max(n, 1)}
                                for k, v in step_paints.items()},
            "paints_drag": drag_paints}


def _brief(r: dict[str, Any]) -> dict[str, Any]:
    """The figures of one ``profiled`` run, rounded, for the A/B table."""
    def rd(x):
        return None if x is None else round(float(x), 1)
    step_paint_ms = sum(v["ms"] for v in r["paints_per_step"].values())
    return {"key_step_paint_ms": rd(r["paint_ms"].get("median")),
            "long_ms_per_step": rd(r["long_ms"].get("median")),
            "longest_ms_median": rd(r["longest_ms"].get("median")),
            "longest_ms_max": rd(r["longest_ms"].get("max")),
            "drag_repaints_per_s": rd(r["drag"]["distinct_per_s"]),
            "drag_source_changes": r["drag"]["source_changes"],
            "drag_long_median": rd(r["drag_long_ms"].get("median")),
            "drag_long_max": rd(r["drag_long_ms"].get("max")),
            "drag_long_ms_per_update": rd(r["drag_long_ms_per_update"]),
            "figure_paint_ms_per_step": rd(step_paint_ms),
            "top": [f"{e['self_ms']} ms {e['function']} {e['where'][:60]}"
                    for e in r["profile"][:6]]}


def ab(url: str, rounds: int = 2, n: int = 5) -> dict[str, Any]:
    """Interleaved, ``rounds`` times: the trivial app, the page with the paint patch, the
    page without it (the same server: the patch is taken off in the browser)."""
    out: dict[str, list] = {"trivial": [], "patched": [], "unpatched": [], "load": []}
    with probes.serve_trivial() as turl:
        for _ in range(rounds):
            out["load"].append(_load())
            out["trivial"].append(_brief(profiled(turl, probes.TRIVIAL_HANDLE,
                                                  probes.TRIVIAL_SOURCE, probes.TRIVIAL_SOURCE,
                                                  probes.TRIVIAL_COLUMN, n=n)))
            for key in ("patched", "unpatched"):
                run = profiled(url, n=n, unpatched=key == "unpatched", **DASHBOARD)
                out.setdefault("census", run["census"])
                out.setdefault(f"paints_per_step_{key}", run["paints_per_step"])
                out[key].append(_brief(run))
            out["load"].append(_load())
    return out


def _cpu_of_tree(marker: bytes) -> float:
    """CPU seconds (user + system) used so far by the browser whose command line holds
    ``marker`` and every process under it (renderers, GPU, utility)."""
    import glob
    import os

    procs = {}
    for d in glob.glob("/proc/[0-9]*"):
        try:
            with open(f"{d}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"{d}/cmdline", "rb") as f:
                cmd = f.read()
        except OSError:
            continue
        procs[int(d[6:])] = (int(fields[1]), int(fields[11]) + int(fields[12]), cmd)
    tree = {pid for pid, (_, _, cmd) in procs.items() if marker in cmd and b"--type=" not in cmd}
    grown = True
    while grown:
        new = {pid for pid, (ppid, _, _) in procs.items() if ppid in tree} - tree
        tree |= new
        grown = bool(new)
    return sum(procs[pid][1] for pid in tree) / os.sysconf("SC_CLK_TCK")


def idle_cpu(url: str, seconds: float = 10.0) -> dict[str, Any]:
    """The browser's CPU while one dashboard page sits idle after its first result, with
    FilePond's frame loop parked (as served) and then resumed in the same page."""
    import os
    import time

    from playwright.sync_api import sync_playwright

    marker = f"--user-agent=idle-cpu-{os.getpid()}"
    out: dict[str, Any] = {"seconds": seconds}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=probes.CHROMIUM,
                                     args=[*probes.CHROMIUM_FLAGS, marker], headless=True)
        try:
            page = browser.new_context(viewport=probes.VIEWPORT).new_page()
            page.goto(url, timeout=120_000)
            page.wait_for_function("""() => {
              const doc = window.Bokeh && Bokeh.documents[0];
              const info = doc && doc.get_model_by_name('run_info');
              const d = info && info.data;
              const done = d && (d instanceof Map ? d.get('complete') : d.complete);
              return done != null && done.length > 0 && done[0];
            }""", timeout=120_000)
            time.sleep(3)  # the result's paints are over
            for arm in ("parked", "resumed"):
                if arm == "resumed":
                    page.evaluate("() => window.__consensusFilePond.resume()")
                c0 = _cpu_of_tree(marker.encode())
                time.sleep(seconds)
                out[f"{arm}_cpu_s"] = round(_cpu_of_tree(marker.encode()) - c0, 3)
            out["load"] = _load()
        finally:
            browser.close()
    return out


def _load() -> float:
    import os
    return round(os.getloadavg()[0], 2)


def trivial_round_trip(n: int = 30) -> dict[str, Any]:
    """``slider_to_plot`` against the trivial app (served here, in this process)."""
    with probes.serve_trivial() as url:
        return slider_to_plot(url, probes.TRIVIAL_HANDLE, probes.TRIVIAL_SOURCE,
                              probes.TRIVIAL_SOURCE, probes.TRIVIAL_COLUMN, n)


def trivial_drag_rate(seconds: float = 3.0) -> dict[str, Any]:
    """``drag_rate`` against the trivial app."""
    with probes.serve_trivial() as url:
        return drag_rate(url, probes.TRIVIAL_HANDLE, probes.TRIVIAL_SOURCE,
                         probes.TRIVIAL_SOURCE, probes.TRIVIAL_COLUMN, seconds)


def main(argv: list[str]) -> None:
    if argv[:1] == ["--ab"]:  # the paint patch on and off, interleaved, beside the trivial app
        rounds = int(argv[2]) if len(argv) > 2 else 2
        print(json.dumps(ab(argv[1], rounds), indent=1))
        return
    if argv[:1] == ["--idle"]:  # an idle page's browser CPU, FilePond's loop parked / resumed
        print(json.dumps(idle_cpu(argv[1], float(argv[2]) if len(argv) > 2 else 10.0)))
        return
    if argv[:1] == ["--profile"]:  # long tasks and the JS profile, beside the trivial app
        with probes.serve_trivial() as turl:
            out = {"trivial": profiled(turl, probes.TRIVIAL_HANDLE, probes.TRIVIAL_SOURCE,
                                       probes.TRIVIAL_SOURCE, probes.TRIVIAL_COLUMN, n=6)}
        out["page"] = profiled(argv[1], n=6, **DASHBOARD)
        print(json.dumps(out, indent=1))
        return
    out: dict[str, Any] = {"trivial": trivial_round_trip(), "trivial_drag": trivial_drag_rate()}
    if argv:
        out["page"] = slider_to_plot(argv[0], **DASHBOARD)
        out["page_drag"] = drag_rate(argv[0], **DASHBOARD)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main(sys.argv[1:])
