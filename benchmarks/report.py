"""Plain-text tables for the terminal and the Markdown of ``benchmarks/RESULTS.md``."""

from __future__ import annotations

import json
from typing import Any


def _fmt_rate(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def _fmt_s(v: float | None, unit: str = "s") -> str:
    if v is None:
        return "-"
    if unit == "ms":
        return f"{1e3 * v:.0f} ms" if v >= 0.01 else f"{1e3 * v:.1f} ms"
    return f"{v:.3g} s"


def _median_rate(r: dict[str, Any]) -> float | None:
    if r.get("median_s"):
        return r["paths"] * r["steps"] / r["median_s"]
    return None


def table(headers: list[str], rows: list[list[str]], markdown: bool) -> str:
    if markdown:
        lines = ["| " + " | ".join(headers) + " |",
                 "|" + "|".join("---" for _ in headers) + "|"]
        lines += ["| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(headers)]
    fmt = "  ".join(f"{{:{w}}}" for w in widths)
    lines = [fmt.format(*headers), fmt.format(*("-" * w for w in widths))]
    lines += [fmt.format(*r) for r in rows]
    return "\n".join(lines)


PROTOCOL_SHORT = {"unified": "directed unified", "undirected": "undirected g=1"}


def throughput_table(section: dict[str, Any], markdown: bool) -> str:
    headers = ["implementation", "protocol", "scheme", "threads", "paths", "steps",
               "path-steps/s best", "(median)", "ratio to C", "ratio to SIMD C", "per CPU-s",
               "ratio to SIMD C (CPU)", "note"]
    rows = []
    for r in section.get("rows", []):
        rows.append([
            r["implementation"], PROTOCOL_SHORT.get(r["protocol"], r["protocol"]), r["scheme"],
            str(r["threads"]), f"{r['paths']:,}" if r["paths"] else "-",
            f"{r['steps']:,}" if r["steps"] else "-", _fmt_rate(r.get("rate")),
            _fmt_rate(_median_rate(r)),
            "-" if r.get("ratio_c") is None else f"{r['ratio_c']:.3g}",
            "-" if r.get("ratio_simd") is None else f"{r['ratio_simd']:.3g}",
            _fmt_rate(r.get("rate_cpu")),
            "-" if r.get("ratio_simd_cpu") is None else f"{r['ratio_simd_cpu']:.3g}",
            r.get("note", ""),
        ])
    return table(headers, rows, markdown)


def targets_table(section: dict[str, Any], markdown: bool) -> str:
    rows = [[t["name"], "-" if t.get("value") is None else f"{t['value']:.2f}x", t["target"],
             {True: "holds", False: "MISSED", None: "not measured"}[t.get("holds")],
             t.get("detail", "")] for t in section.get("targets", [])]
    return table(["measurement", "value", "target", "", "detail"], rows, markdown)


def checks_table(checks: list[dict[str, Any]], markdown: bool) -> str:
    rows = [[c["name"], "PASS" if c["passed"] else "FAIL", c["summary"]] for c in checks]
    return table(["cross-check", "result", "detail"], rows, markdown)


def dashboard_table(section: dict[str, Any], markdown: bool) -> str:
    rows = []
    for r in section.get("rows", []):
        if "error" in r:
            rows.append([r["case"], "-", "-", "-", "-", "-", r["error"]])
        else:
            rows.append([r["case"], r["scheme"], f"{r['paths']:,}", f"{r['steps']:,}",
                         str(r["threads"]), _fmt_s(r["best_s"], "ms"),
                         _fmt_s(r["median_s"], "ms")])
    return table(["engine side: parameter change -> result ready", "scheme", "paths", "steps",
                  "threads", "best", "median"], rows, markdown)


def startup_table(section: dict[str, Any], markdown: bool) -> str:
    rows = []
    for r in section.get("rows", []):
        if "error" in r:
            rows.append([r["cache"], "-", "-", "-", r["error"]])
        else:
            rows.append([r["cache"], _fmt_s(r.get("listening_s")), _fmt_s(r.get("http_200_s")),
                         _fmt_s(r.get("second_page_s"), "ms"), ""])
    return table(["numba cache", "port listening", "HTTP 200 on /app", "second page", "note"],
                 rows, markdown)


def scaling_table(section: dict[str, Any], markdown: bool) -> str:
    rows = []
    for r in section.get("rows", []):
        if "error" in r:
            rows.append([f"{r['agents']:,}", str(r["paths"]), str(r["steps"]), "-", "-", "-",
                         "-", "-", r["error"]])
            continue
        cpu = r.get("cpu_s_per_path_step")
        rows.append([f"{r['agents']:,}", str(r["paths"]), f"{r['steps']:,}",
                     _fmt_s(r["best_s"]), f"{1e6 * r['s_per_path_step']:.3g} us",
                     f"{1e9 * r['s_per_agent_step']:.3g} ns",
                     "-" if cpu is None else f"{1e9 * cpu / r['agents']:.3g} ns",
                     "-" if r.get("kernel_share") is None else
                     f"{100 * r['kernel_share']:.0f}%",
                     f"{r['diverged']} DIVERGED" if r.get("diverged") else ""])
    return table(["agents N", "paths", "steps", "best wall", "per path-step", "per agent-step",
                  "per agent-step (CPU)", "kernel", "note"], rows, markdown)


def memory_table(section: dict[str, Any], markdown: bool) -> str:
    rows = []
    for r in section.get("rows", []):
        if "error" in r:
            rows.append([f"{r['paths']:,}", str(r["steps"]), "-", "-", "-", "-", "-",
                         r["error"]])
            continue
        rows.append([f"{r['paths']:,}", f"{r['steps']:,}", str(r.get("n_records", "?")),
                     f"{r['peak_rss_mb']:.0f} MB",
                     f"{r['baseline_rss_mb']:.0f} MB", f"{r['polled_peak_rss_mb']:.0f} MB",
                     f"{r['wall_s']:.1f} s",
                     f"{r['n_diverged']} diverged" if r.get("n_diverged") else ""])
    return table(["paths", "steps", "records", "peak RSS (run)", "baseline RSS",
                  "polled peak (psutil)",
                  "run time", "note"], rows, markdown)


def reliability_table(section: dict[str, Any], markdown: bool) -> str:
    rows = []
    for r in section.get("rows", []):
        v = r["value"]
        shown = f"{v * 1e3:.0f} ms" if r["measure"].endswith(" s") else (
            f"{v:.2f}" if r["measure"].startswith("ratio") else f"{v:.0f}")
        met = "" if r["met"] is None else ("met" if r["met"] else "MISSED")
        rows.append([r["measure"], shown, r["target"], met])
    return table(["measure", "value", "target", ""], rows, markdown)


def browser_block(browser: dict[str, Any] | None) -> str:
    if browser is None:
        return ("Browser latency: `benchmarks/out/browser_latency.json` not present (written by "
                "the browser benchmark; shown here when it exists).")
    if "error" in browser:
        return f"Browser latency: could not read `{browser['path']}`: {browser['error']}"
    data = browser["data"]
    lines = [f"Browser latency (from `{browser['path']}`, written by the browser benchmark):", ""]
    if isinstance(data, dict):
        # scalars as key/value lines, flat dicts (statistics) as table rows, lists counted
        scalars = [(k, v) for k, v in data.items() if not isinstance(v, dict | list)]
        stats = {k: v for k, v in data.items() if isinstance(v, dict) and v
                 and all(isinstance(x, int | float) for x in v.values())}
        nested = [k for k, v in data.items() if isinstance(v, dict) and k not in stats]
        lists = [(k, v) for k, v in data.items() if isinstance(v, list)]
        lines += [f"- {k}: {v}" for k, v in scalars]
        if stats:
            cols = list(dict.fromkeys(c for v in stats.values() for c in v))
            lines += ["", table(["", *cols], [[k, *(str(v.get(c, "")) for c in cols)]
                                              for k, v in stats.items()], True), ""]
        for k in nested:
            v = data[k]
            text = (", ".join(f"{a}={b}" for a, b in v.items())
                    if all(not isinstance(x, dict | list) for x in v.values())
                    else json.dumps(v, ensure_ascii=False)[:300])
            lines.append(f"- {k}: {text}")
        for k, v in lists:
            lines.append(f"- {k}: {len(v)} values")
    elif isinstance(data, list) and data and all(isinstance(d, dict) for d in data):
        keys = list(dict.fromkeys(k for d in data for k in d))
        lines.append(table(keys, [[str(d.get(k, "")) for k in keys] for d in data], True))
    else:
        lines += ["```json", json.dumps(data, indent=2, ensure_ascii=False)[:4000], "```"]
    return "\n".join(lines)


MACHINE_KEYS = [("cpu_model", "CPU"), ("cores", "cores"), ("logical_cpus", "logical CPUs"),
                ("hypervisor", "hypervisor"), ("memory_gb", "memory (GiB)"),
                ("platform", "OS"), ("python", "Python"), ("numpy", "numpy"),
                ("numba", "numba"), ("scipy", "scipy"), ("sdeint", "sdeint"),
                ("bokeh", "bokeh"), ("panel", "panel"), ("jax", "jax"),
                ("numba_threads_max", "numba threads (max)"),
                ("numba_threading_layer", "numba threading layer"),
                ("openblas_threads", "OPENBLAS_NUM_THREADS"), ("compiler", "C compiler"),
                ("c_flags", "C flags"), ("git_commit", "git commit (HEAD)"),
                ("engine_uncommitted", "uncommitted changes in engine/"),
                ("load_average_start", "load average at start (1/5/15 min)"),
                ("load_average_end", "load average at end")]


def _load_warning(run: dict[str, Any], cores: Any, cpu_columns: bool) -> str:
    try:
        load = float(str(run.get("load_average_end", "")).split()[0])
        n = int(cores)
    except (ValueError, IndexError, TypeError):
        return ""
    if load <= n:
        return ""
    return (f" **Shared machine: load average {load:.1f} on {n} cores at the end of this "
            "section** (other jobs were running): wall-time numbers are pessimistic and noisy"
            + ("; the CPU-time columns are the steadier measure of cost." if cpu_columns
               else "."))


def _run_line(sec: dict[str, Any], cores: Any = None, cpu_columns: bool = False) -> str:
    run = sec.get("run", {})
    code = f", code at {run['git_commit']}" if run.get("git_commit") else ""
    if run.get("engine_uncommitted") not in (None, "none"):
        code += f" + uncommitted engine changes ({run['engine_uncommitted']})"
    return (f"_Run {run.get('date', '?')}, `{run.get('command', '?')}` "
            f"({'quick' if run.get('quick') else 'full'} sizes), "
            f"{run.get('seconds', 0):.0f} s{code}._" + _load_warning(run, cores, cpu_columns))


def results_markdown(data: dict[str, Any]) -> str:
    m = data.get("machine", {})
    secs = data.get("sections", {})
    out = ["# Benchmark results", "",
           "Written by `python -m benchmarks` (`make bench`); numbers below are from the runs "
           "named in each section (a section run alone with `--only` replaces only its own "
           "part). Regenerate on your machine before comparing.", "",
           "## Machine", "", "(as of the latest run)", "",
           table(["", ""], [[label, str(m.get(k, "?"))] for k, label in MACHINE_KEYS], True),
           ""]
    if "throughput" in secs:
        s = secs["throughput"]
        out += ["## (1) Throughput on the paper example", "",
                _run_line(s, m.get("cores"), cpu_columns=True), "",
                "### Cross-checks (before timing)", "", checks_table(s.get("checks", []), True),
                "", "### Path-steps per second", "", throughput_table(s, True), ""]
        out += [f"- {n}" for n in s.get("notes", [])] + [""]
        if s.get("targets"):
            out += ["### Targets (issue \"Performance, second round\")", "",
                    "Paper example, directed, unified mu = 1, Euler unless named, dt = 1e-3; "
                    "ratios of best wall times of engine.simulate (best of "
                    f"{s.get('repeats', 3)}+ repeats after a warm-up). 'default recording' = "
                    "record_every None (about 500 records: every step at 500 steps, every "
                    "20th at 10,000); '2 records' = record_every = n_steps.", "",
                    targets_table(s, True), ""]
            out += [f"- {n}" for n in s.get("target_notes", [])]
            out += [""] if s.get("target_notes") else []
    if "dashboard" in secs:
        s = secs["dashboard"]
        out += ["## (2) Dashboard latency", "", _run_line(s, m.get("cores")), ""]
        if s.get("skipped"):
            out += [f"Skipped: {s['skipped']}.", ""]
        else:
            out += [dashboard_table(s, True), ""] + [f"- {n}" for n in s.get("notes", [])]
            out += [""]
        out += [browser_block(s.get("browser")), ""]
    if "startup" in secs:
        s = secs["startup"]
        out += ["## (3) Start-up: `panel serve app` to first page", "",
                _run_line(s, m.get("cores")), ""]
        if s.get("skipped"):
            out += [f"Skipped: {s['skipped']}.", ""]
        else:
            out += [startup_table(s, True), ""]
            for kind, v in s.get("summary", {}).items():
                out.append(f"- {kind}: HTTP 200 best {v['best_s']:.2f} s, median "
                           f"{v['median_s']:.2f} s over {v['runs']} run(s)")
            out += [f"- {n}" for n in s.get("notes", [])] + [""]
            tails = [r for r in s.get("rows", []) if r.get("server_log_tail")]
            if tails:
                out += ["Server log (last lines) of a failed start:", "", "```",
                        *tails[0]["server_log_tail"], "```", ""]
    if "scaling" in secs:
        s = secs["scaling"]
        out += ["## (4) Scaling in the number of agents", "",
                _run_line(s, m.get("cores"), cpu_columns=True), ""]
        if s.get("skipped"):
            out += [f"Skipped: {s['skipped']}.", ""]
        else:
            out += [scaling_table(s, True), ""]
            e = s.get("exponent")
            ec = s.get("exponent_cpu")
            out.append(f"- Fitted exponent (N = 100 ... 10,000): wall "
                       f"{'-' if e is None else f'{e:.2f}'}, CPU "
                       f"{'-' if ec is None else f'{ec:.2f}'}")
            big = s.get("big_case") or {}
            if "best_s" in big:
                out.append(f"- {big['agents']:,} agents x {big['paths']} paths x "
                           f"{big['steps']:,} steps ({big['threads']} threads): best "
                           f"{big['best_s']:.2f} s, median {big['median_s']:.2f} s wall")
            elif big:
                out.append(f"- big case: {big.get('error')}")
            out += [f"- {n}" for n in s.get("notes", [])]
            out += ["- Plot: `benchmarks/out/scaling.html` (Bokeh, standalone).", ""]
    if "memory" in secs:
        s = secs["memory"]
        out += ["## (5) Memory", "", _run_line(s, m.get("cores")), ""]
        if s.get("skipped"):
            out += [f"Skipped: {s['skipped']}.", ""]
        else:
            out += [memory_table(s, True), ""] + [f"- {n}" for n in s.get("notes", [])] + [""]
    if "reliability" in secs:
        s = secs["reliability"]
        big = s.get("largest_run", {})
        out += ["## (6) Reliability: one session's large request and the others", "",
                _run_line(s, m.get("cores")), "",
                f"Session A runs {big.get('paths', 0):,} paths x {big.get('steps', 0):,} steps "
                f"({big.get('work', 0):.2g} agent-path-steps, about the largest run the server "
                "allows) while session B's default run (100 paths x 10,000 steps) follows "
                "γ moves.", "", reliability_table(s, True), ""]
    if "sweep" in secs:
        from .sweep_bench import format_report

        s = secs["sweep"]
        out += ["## (7) Sweeps on Dask distributed", "", _run_line(s, m.get("cores")), "",
                "```", format_report(s), "```", ""]
    if "app" in secs:
        from .app_bench import format_report as app_report

        s = secs["app"]
        out += ["## (8) The dashboard: a slider move, app side and in the browser", "",
                _run_line(s, m.get("cores")), "",
                "App side: the widget event through the state to every view, with the engine "
                "run replaced by a no-op; drawing: one result into every plot's sources. "
                "Browser: keydown on the γ slider to the next animation frame after the plots "
                "hold that γ (``benchmarks/app_latency.py``).", "", app_report(s), ""]
    if "large_network" in secs:
        from .large_network import format_report as large_network_report

        s = secs["large_network"]
        out += ["## (9) Large networks: the tamed scheme against Euler at dt/8", "",
                _run_line(s, m.get("cores")), "",
                "Undirected ring with chords, undirected protocol, 64 paths, T = 0.5, "
                "dt = 1e-3 (``benchmarks/large_network.py``).", "", large_network_report(s), ""]
    if "firstpage" in secs:
        from .firstpage import firstpage_report

        s = secs["firstpage"]
        out += ["## (10) A new user's first visit: cold start, first results, event-loop stalls",
                "", _run_line(s, m.get("cores")), "",
                "A fresh clone with a cold numba cache: `python -m engine warm`, "
                "`panel serve app`, one Chromium page through every preset, a story and a "
                "sweep, then a second start "
                "(``benchmarks/firstpage.py``; `python -m benchmarks --only firstpage`).", "",
                firstpage_report(s), ""]
    if "class" in secs:
        from .class_sim import format_report as class_report

        s = secs["class"]
        out += ["## (11) A class on one server: 30 students, a lecturer, a flood of links", "",
                _run_line(s, m.get("cores")), "",
                "In-process pages (the app's state objects and runners, no websocket), one "
                "scheduler slice per batch (``benchmarks/class_sim.py``; "
                "`python -m benchmarks --only class`).", "", class_report(s), ""]
    if "replay" in secs:
        from .replay_bench import format_report as replay_report

        s = secs["replay"]
        out += ["## (12) The agents' replay, played in the page", "",
                _run_line(s, m.get("cores")), "",
                "One whole replay of the default scenario (T = 10) per speed in headless "
                "Chromium, timed by the page's own clock "
                "(``benchmarks/replay_bench.py``; `python -m benchmarks --only replay`).", "",
                replay_report(s), ""]
    return "\n".join(out).rstrip() + "\n"
