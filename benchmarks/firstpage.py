"""(firstpage) A newcomer's first visit: fresh clone, cold numba cache, `make run`, first page.

``python -m benchmarks --only firstpage`` (or ``python -m benchmarks.firstpage``) clones the
repository's HEAD into a temporary directory (so numba's cache beside the clone's sources is
empty), and there, with this interpreter's environment and ``PYTHONPATH`` set to the clone:

1. runs what ``make run`` runs: ``python -m engine warm``, then ``panel serve app``; times the
   warm-up and the server's first HTTP 200 on /app;
2. opens the page in headless Chromium: seconds from ``goto`` to the first plotted result
   (the gains' data source filled in the browser);
3. clicks every preset in turn: seconds from the click to its run's final status ("Done: …",
   or the refusal for the SARE preset);
4. opens a story (``?story=network_matters``) and steps through it, then runs the sweep tab's
   default grid;
5. reads the worst event-loop stall the server's lag monitor logged (``app/server/lag_monitor.py``
   logs every stall over 250 ms with its stack);
6. stops the server and starts it again on the same clone: HTTP 200 and first result again,
   then the first result of a visitor who comes LATER_VISIT_S later.

``python -m benchmarks.firstpage --reuse DIR`` measures the same in a checkout whose numba
cache is already filled (no clone, no cold compile).

Not `make run` itself: it would build a new virtual environment (minutes of pip, not what is
measured); the two commands it runs after that are run as it runs them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from .machine import REPO
from .startup import free_port

#: The browser's view of a data source's column (as tests/browser/test_dashboard.py reads it).
JS_COLUMN = """([name, col]) => {
  const doc = Bokeh.documents[0];
  const m = doc && doc.get_model_by_name(name);
  if (!m) { return null; }
  const d = m.data;
  const v = d instanceof Map ? d.get(col) : d[col];
  return v == null ? null : v.length;
}"""
#: Arms a flag that the next change of a data source (by name) sets: a new result was drawn,
#: even when its status line reads as the one before ("Done: 100 paths in 0.08 s" twice).
JS_ARM = """(name) => {
  window.__benchDrawn = false;
  const doc = Bokeh.documents[0];
  const m = doc && doc.get_model_by_name(name);
  if (!m) { return false; }
  if (!m.__benchArmed) {
    m.__benchArmed = true;
    m.change.connect(() => { window.__benchDrawn = true; });
  }
  return true;
}"""
JS_DRAWN = "() => window.__benchDrawn === true"
#: A Panel pane's visible text, less its shadow root's stylesheets (tests/browser/_support.py).
JS_PANE_TEXT = """(e) => {
  const root = e.shadowRoot;
  if (!root) { return e.innerText; }
  return Array.from(root.children)
    .filter((c) => !['STYLE', 'LINK'].includes(c.tagName))
    .map((c) => c.innerText).join('\\n');
}"""
#: Milliseconds from the navigation's start to the end of the page's HTML response.
JS_HTML_END = """() => {
  const [nav] = performance.getEntriesByType('navigation');
  return nav ? nav.responseEnd : null;
}"""
#: Whether the page's Bokeh document is in the browser (booted, pulled, its roots built).
JS_DOC = "() => !!(window.Bokeh && Bokeh.documents.length && Bokeh.documents[0].roots().length)"
STALL = re.compile(r"event loop stalled for (\d+) ms")
STATUS = ", ".join(f"span.status-{k}" for k in ("running", "done", "failed", "stopped", "invalid"))
TIMEOUT_S = 600.0
#: Seconds a story step waits for a new final status (some steps change nothing that runs).
STEP_WAIT_S = 20.0
#: Seconds after the first page of the second start before another visitor opens one.
LATER_VISIT_S = 15.0
#: Status texts of a run that has not finished (or not started) yet.
UNSETTLED = ("Not run yet", "Running", "Compiling", "Waiting")


def _env(clone: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(clone), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return env


def _http_200(url: str, proc: subprocess.Popen, t0: float, timeout: float) -> float | None:
    while time.perf_counter() - t0 < timeout and proc.poll() is None:
        try:
            with urllib.request.urlopen(url, timeout=30) as resp:  # noqa: S310 - localhost
                if resp.status == 200:
                    return time.perf_counter() - t0
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(0.05)
    return None


def _serve(clone: Path, port: int, log_path: Path) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("panel")
    cmd = [str(exe), "serve", "app", "--address", "127.0.0.1", "--port", str(port),
           f"--allow-websocket-origin=127.0.0.1:{port}", "--static-dirs", "assets=./assets"]
    return subprocess.Popen(cmd, cwd=clone, env=_env(clone), stdout=log_path.open("w"),
                            stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=20)


def _status(page) -> tuple[str, str]:
    try:
        loc = page.locator(STATUS).first
        return (loc.get_attribute("class", timeout=2000) or "", loc.inner_text(timeout=2000))
    except Exception:
        return "", ""


def _first_result(page, url: str, timeout: float = TIMEOUT_S,
                  parts: dict | None = None) -> float | None:
    """Seconds from ``goto`` to the first plotted result; ``parts`` gets where they went:
    the page's HTML (its response's end), the document in the browser (Bokeh booted and the
    websocket's pull done), the first status of a finished run, the first result drawn."""
    t0 = time.perf_counter()
    page.goto(url, timeout=timeout * 1000)
    if parts is not None:
        try:
            parts["html_s"] = page.evaluate(JS_HTML_END) / 1e3
        except Exception:
            pass
        parts["goto_s"] = time.perf_counter() - t0
    while time.perf_counter() - t0 < timeout:
        try:
            if parts is not None and "document_s" not in parts and page.evaluate(JS_DOC):
                parts["document_s"] = time.perf_counter() - t0
            if page.evaluate(JS_COLUMN, ["gain_mean", "xs"]):
                drawn = time.perf_counter() - t0  # before the status read, which takes seconds
                if parts is not None:
                    parts["drawn_s"] = drawn
                    parts["status"] = _status(page)[1][:80]
                return drawn
        except Exception:
            pass
        page.wait_for_timeout(50)
    return None


def _visit(browser, url: str, res: dict[str, Any], key: str, mark, what: str):
    """A new page opened at ``url``: its first result in ``res[key + "_s"]``, where the time
    went in ``res[key + "_parts"]``; returns the page."""
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    mark(what)
    res[f"{key}_parts"] = parts = {}
    res[f"{key}_s"] = _first_result(page, url, parts=parts)
    return page


def _arm(page) -> bool:
    """Watch the gains' source: :func:`_settled` then also sees a new result whose status
    text is the one before."""
    try:
        return bool(page.evaluate(JS_ARM, "gain_mean"))
    except Exception:
        return False


def _settled(page, before: str, timeout: float) -> tuple[float | None, str]:
    """Seconds until the status line shows a final state other than ``before`` (a finished or
    stopped run, or a refusal; "Not run yet" is the moment between a load and its run), or a
    final state after a new result was drawn (:func:`_arm`, called before the click)."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout:
        kind, text = _status(page)
        # class and text are two reads: the text must say it is final too (a class read just
        # before a new run's text once passed "Running 100 paths…" as a result)
        final = (("status-done" in kind and text.startswith("Done")) or
                 ("status-stopped" in kind and text.startswith(("Stopped", "Preview"))) or
                 (("status-failed" in kind or "status-invalid" in kind)
                  and not text.startswith(UNSETTLED)))
        if final and text and (text != before or _drawn(page)):
            return time.perf_counter() - t0, text
        page.wait_for_timeout(50)
    return None, _status(page)[1]


def _drawn(page) -> bool:
    try:
        return bool(page.evaluate(JS_DRAWN))
    except Exception:
        return False


def _presets(page, keys: list[str], log, mark) -> list[dict[str, Any]]:
    rows = []
    for key in keys:
        mark(f"preset {key}")
        before = _status(page)[1]
        _arm(page)
        t0 = time.perf_counter()
        try:
            page.locator(f".preset-{key} button").click(timeout=20000)
            seconds, text = _settled(page, before, 120)
        except Exception as exc:
            seconds, text = None, f"{type(exc).__name__}: {exc}"[:200]
        rows.append({"preset": key, "first_result_s": seconds, "status": text[:120],
                     "click_to_status_s": time.perf_counter() - t0})
        log(f"  preset {key}: {seconds if seconds is None else round(seconds, 2)} s  {text[:70]}")
    return rows


def _story(browser, base: str, log, mark) -> dict[str, Any]:
    mark("story: open")
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    out: dict[str, Any] = {}
    try:
        out["first_result_s"] = _first_result(page, base + "?story=network_matters", 180)
        steps, seconds = 0, []
        for step in range(8):
            mark(f"story: step {step + 1}")
            act = page.locator(".story-act button")
            if act.count() and act.first.is_visible() and act.first.is_enabled():
                before = _status(page)[1]
                _arm(page)
                act.first.click(timeout=10000)
                seconds.append(_settled(page, before, STEP_WAIT_S)[0])
            nxt = page.locator(".story-next button")
            if nxt.count() == 0 or not nxt.first.is_enabled():
                break
            before = _status(page)[1]
            _arm(page)
            nxt.first.click(timeout=10000)
            seconds.append(_settled(page, before, STEP_WAIT_S)[0])
            steps += 1
        out.update(steps=steps, step_results_s=seconds)
    except Exception as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"[:200]
    finally:
        page.close()
    log(f"  story: {out}")
    return out


def _pane_text(page, css: str) -> str:
    """A Panel pane's text: it sits in the element's shadow root, which inner_text skips."""
    return (page.locator(css).first.evaluate(JS_PANE_TEXT, timeout=5000) or "").strip()


def _sweep(page, log) -> dict[str, Any]:
    out: dict[str, Any] = {}
    try:
        run = page.locator(".sweep-run button")
        if not run.first.is_visible():  # the sweep's card starts collapsed
            page.get_by_text("Sweep: a grid of scenarios on Dask").first.click(timeout=10000)
        t0 = time.perf_counter()
        run.first.click(timeout=20000)
        text = ""
        while time.perf_counter() - t0 < 300:
            text = _pane_text(page, ".sweep-status")
            if text.startswith(("Done:", "Stopped:")):
                break
            error = _pane_text(page, ".sweep-message")
            if error.strip():
                text = error
                break
            page.wait_for_timeout(250)
        out = {"seconds": time.perf_counter() - t0, "message": text[:120]}
    except Exception as exc:
        out["error"] = f"{type(exc).__name__}: {exc}"[:200]
    log(f"  sweep: {out}")
    return out


def _stalls(log_path: Path, phases=()) -> dict[str, Any]:
    """The stalls the server's lag monitor logged: all of them, those computing on the loop
    (a compile, a simulation, our code) apart from Bokeh/Panel's document work, and per kind
    of work (``benchmarks/stall_kinds.py``)."""
    from app.server.lag_monitor import computing, parse_log

    from .stall_kinds import read_stalls, summary

    text = log_path.read_text(errors="replace")
    stalls = parse_log(text)
    busy = [t for t, stack in stalls if computing(stack)]
    return {"stalls_over_250ms": len(stalls),
            "worst_stall_ms": round(1e3 * max(t for t, _ in stalls)) if stalls else None,
            "stalls_sum_ms": round(1e3 * sum(t for t, _ in stalls)),
            "computing_stalls": len(busy),
            "worst_computing_stall_ms": round(1e3 * max(busy)) if busy else None,
            "stall_kinds": summary(read_stalls(text), phases)}


def _session(clone: Path, label: str, scripted: bool, log, out_dir: Path) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    port = free_port()
    url = f"http://127.0.0.1:{port}/app"
    log_path = out_dir / f"server-{label}.log"
    res: dict[str, Any] = {}
    phases: list[tuple[float, str]] = []

    def mark(what: str) -> None:  # when each part of the script began (epoch s, as the log)
        phases.append((time.time(), what))

    mark("start")
    t0 = time.perf_counter()
    proc = _serve(clone, port, log_path)
    try:
        res["http_200_s"] = _http_200(url, proc, t0, TIMEOUT_S)
        if res["http_200_s"] is None:
            res["error"] = "no HTTP 200"
            return res
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium",
                                        args=["--headless", "--no-sandbox", "--disable-gpu"])
            page = _visit(browser, url, res, "first_result", mark, "first page")
            log(f"  {label}: HTTP 200 {res['http_200_s']:.1f} s, first result "
                f"{res['first_result_s']} s")
            if not scripted:
                # a visitor who comes a while later (a student after the lecturer, a user who
                # read the URL first): the server is warm and idle
                page.wait_for_timeout(LATER_VISIT_S * 1000)
                _visit(browser, url, res, "later_visit", mark, "later visit")
                log(f"  {label}: a visit {LATER_VISIT_S:g} s later, first result "
                    f"{res['later_visit_s']} s")
            if scripted:
                keys = _preset_keys(clone)
                _settled(page, "", 120)
                # the page opens on the first preset: it comes last, so every click changes it
                res["presets"] = _presets(page, keys[1:] + keys[:1], log, mark)
                res["story"] = _story(browser, url, log, mark)
                mark("sweep")
                res["sweep"] = _sweep(page, log)
            browser.close()
    finally:
        _stop(proc)
        mark("stopped")
        res["phases"] = phases
        (out_dir / f"phases-{label}.json").write_text(json.dumps(phases))
        res.update(_stalls(log_path, phases))
    return res


def _preset_keys(clone: Path) -> list[str]:
    code = ("import json; from app.state.presets import load_presets; "
            "print(json.dumps(list(load_presets())))")
    done = subprocess.run([sys.executable, "-c", code], cwd=clone, env=_env(clone),
                          capture_output=True, text=True, timeout=300)
    return json.loads(done.stdout.strip().splitlines()[-1])


def firstpage(quick: bool, log, reuse: Path | None = None,
              keep: Path | None = None) -> dict[str, Any]:
    """The section; ``reuse`` (a checkout whose numba cache is already filled) skips the clone
    and its cold warm-up and measures the scripted session there; ``keep`` (a directory, or
    ``$FIRSTPAGE_LOGS``) keeps the servers' logs and the script's phases."""
    work = Path(tempfile.mkdtemp(prefix="firstpage-bench-"))
    clone = reuse if reuse is not None else work / "clone"
    res: dict[str, Any] = {"command": "python -m benchmarks --only firstpage",
                           "cold": reuse is None, "load_at_start": os.getloadavg()}
    try:
        if reuse is None:
            subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(REPO), str(clone)],
                           check=True, timeout=300)
        t0 = time.perf_counter()
        warm = subprocess.run([sys.executable, "-m", "engine", "warm"], cwd=clone,
                              env=_env(clone), capture_output=True, text=True, timeout=3600)
        res["warm_s"] = time.perf_counter() - t0
        res["warm_output"] = (warm.stdout + warm.stderr).strip()[-300:]
        log(f"  {'cold' if reuse is None else 'reused'} warm-up: {res['warm_s']:.1f} s: "
            f"{res['warm_output']}")
        first = _session(clone, "first", not quick, log, work)
        first["make_run_to_http_200_s"] = (res["warm_s"] + first["http_200_s"]
                                           if first.get("http_200_s") else None)
        res["first_start"] = first
        t1 = time.perf_counter()
        again = subprocess.run([sys.executable, "-m", "engine", "warm"], cwd=clone,
                               env=_env(clone), capture_output=True, text=True, timeout=600)
        res["second_warm_s"] = time.perf_counter() - t1
        res["second_warm_output"] = (again.stdout + again.stderr).strip()[-300:]
        res["second_start"] = _session(clone, "second", False, log, work)
    finally:
        res["load_at_end"] = os.getloadavg()  # these figures are only as quiet as the machine
        keep = keep or (Path(os.environ["FIRSTPAGE_LOGS"]) if os.environ.get("FIRSTPAGE_LOGS")
                        else None)
        if keep:
            keep.mkdir(parents=True, exist_ok=True)
            for kept in [*work.glob("server-*.log"), *work.glob("phases-*.json")]:
                shutil.copy(kept, keep / kept.name)
        shutil.rmtree(work, ignore_errors=True)
    return res


def firstpage_report(res: dict[str, Any]) -> str:
    def f(v) -> str:
        return "-" if v is None else f"{v:.1f}"
    first, second = res.get("first_start", {}), res.get("second_start", {})
    def load(key) -> str:
        return "/".join(f"{v:.1f}" for v in res.get(key, ())) or "-"
    lines = [
        f"load average (1/5/15 min) at start {load('load_at_start')}, at end "
        f"{load('load_at_end')}",
        f"fresh clone, cold cache: `python -m engine warm` {f(res.get('warm_s'))} s, then "
        f"`panel serve app` to HTTP 200 {f(first.get('http_200_s'))} s "
        f"(make run to HTTP 200: {f(first.get('make_run_to_http_200_s'))} s)",
        f"first page to its first plotted result: {f(first.get('first_result_s'))} s",
    ]
    for row in first.get("presets", []):
        lines.append(f"  preset {row['preset']}: first result {f(row['first_result_s'])} s")
    if first.get("story"):
        lines.append(f"story: {first['story']}")
    if first.get("sweep"):
        lines.append(f"sweep: {first['sweep']}")
    lines.append(f"worst event-loop stall (scripted session): "
                 f"{first.get('worst_stall_ms') or 'none over 250'} ms, "
                 f"{first.get('stalls_over_250ms')} stalls over 250 ms; computing on the "
                 f"loop: {first.get('computing_stalls')} (worst "
                 f"{first.get('worst_computing_stall_ms') or '-'} ms)")
    lines.append(f"second start: warm {f(res.get('second_warm_s'))} s "
                 f"({res.get('second_warm_output', '')}), HTTP 200 "
                 f"{f(second.get('http_200_s'))} s, first result "
                 f"{f(second.get('first_result_s'))} s, worst stall "
                 f"{second.get('worst_stall_ms') or 'none over 250'} ms")
    if second.get("later_visit_s") is not None or second.get("later_visit_parts"):
        parts = second.get("later_visit_parts") or {}
        lines.append(f"second start, a visitor {LATER_VISIT_S:g} s after the first page: first "
                     f"result {f(second.get('later_visit_s'))} s (HTML {f(parts.get('html_s'))} "
                     f"s, goto returned {f(parts.get('goto_s'))} s)")
    for label, start in (("first", first), ("second", second)):
        parts = start.get("first_result_parts") or {}
        if parts:
            lines.append(f"{label} start, page open to first result: HTML "
                         f"{f(parts.get('html_s'))} s, goto returned {f(parts.get('goto_s'))} s, "
                         f"document in the browser {f(parts.get('document_s'))} s, first result "
                         f"drawn {f(parts.get('drawn_s'))} s")
    kinds = first.get("stall_kinds") or {}
    if kinds:
        lines.append(f"stalls by kind (scripted session; sum {first.get('stalls_sum_ms')} ms):")
        for kind, k in kinds.items():
            lines.append(f"  {kind}: {k['n']}, worst {k['worst_ms']} ms, sum {k['total_ms']} ms"
                         f" (worst in {k['worst_phase']}, via {k['worst_ours']})")
    return "\n".join(lines)


if __name__ == "__main__":
    def _arg(name: str) -> Path | None:
        return Path(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else None

    result = firstpage("--quick" in sys.argv, lambda msg: print(msg, flush=True),
                       _arg("--reuse"), _arg("--keep"))
    print(json.dumps(result, indent=1, default=str))
    print(firstpage_report(result))
