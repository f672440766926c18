"""(11) A class on one server: 30 simulated students and a lecturer, and a flood of heavy links.

The pages are the app's own state objects (``ExplorerState``, each with its four runners),
driven in-process from one thread per page, not websocket clients: on this 2-core machine,
shared with other work, 31 Bokeh clients and their server would spend the cores on
serialising documents, and the figure asked for is what the scheduler and the shared result
cache do for a page's runs. Latency is the time from the change (a slider settled at a value,
a story step loaded) to the page's state holding a result of that scenario: ``first`` (the
coarse preview or the whole result, what is drawn first) and ``full`` (every path).

* alone: the lecturer's page moves the γ slider with nobody else on the server;
* class: 30 students walk one story (each step loaded, then two γ moves on the slider's
  0.1 grid) with think times of 2–8 s, while the lecturer moves γ every 3 s;
* flood: one client holds 4 pages and replaces one every 3 s by a new link of the largest
  run the server takes (a fresh seed each, so never cached); another page moves γ; then the
  same with the scheduler's slots unbounded (every slice at once: what the OS alone does).

    python -m benchmarks --only class        # --quick: 8 students, shorter
"""

from __future__ import annotations

import statistics
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import psutil

import engine

#: the story the students walk (its steps change γ, the graph, the noise)
STORY = "gamma_speeds_adaptation"
WAIT = 300.0  # s: a result that never comes ends the bench, it does not hang it


class Page:
    """One page's state and the times at which results of each scenario reached it."""

    def __init__(self, scenario: engine.Scenario | None = None, compare: bool = True):
        from app.state.state import ExplorerState

        self.state = ExplorerState(scenario, autorun=False)
        self.state.compare_enabled = compare
        self._cond = threading.Condition()
        self._seen: list[tuple[float, engine.Scenario, bool]] = []
        self.created = time.perf_counter()
        self.state.param.watch(self._on_result, "result")
        self.state.start()

    def _on_result(self, event) -> None:
        res = event.new
        if res is None:
            return
        with self._cond:
            self._seen.append((time.perf_counter(), res.scenario,
                               bool(res.complete and not res.cancelled)))
            self._cond.notify_all()

    def opened(self) -> tuple[float, float]:
        """Seconds from the page's creation to its first and its full result."""
        return self._wait(0, self.created)

    def act(self, change: Callable[[], Any]) -> tuple[float, float]:
        """``change()`` the page (it must change the scenario); seconds to its first and its
        full result."""
        with self._cond:
            n0 = len(self._seen)
        t0 = time.perf_counter()
        before = self.state.scenario
        change()
        if self.state.scenario == before:
            raise ValueError("the change left the scenario as it was")
        return self._wait(n0, t0)

    def _wait(self, n0: int, t0: float) -> tuple[float, float]:
        target = self.state.scenario
        preview = self.state.preview_of(target)
        first = full = None
        deadline = t0 + WAIT
        with self._cond:
            while full is None:
                for t, scenario, complete in self._seen[n0:]:
                    if first is None and (scenario == target or scenario == preview):
                        first = t - t0
                    if scenario == target and complete:
                        full = t - t0
                        break
                if full is None:
                    if time.perf_counter() > deadline or self.state.run_error:
                        raise RuntimeError(f"no result for {target!r}: "
                                           f"{self.state.run_error!r}")
                    self._cond.wait(0.05)
        return first, full

    def move_gamma(self, gamma: float) -> tuple[float, float]:
        return self.act(lambda: self.state.settle("gamma", float(gamma)))

    def close(self) -> None:
        self.state.close()


def _columns(pairs) -> tuple[list[float], list[float]]:
    """(first, full) pairs as two lists."""
    return [p[0] for p in pairs], [p[1] for p in pairs]


def _summary(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, float)
    return {"n": int(v.size), "median_s": float(np.median(v)),
            "p95_s": float(np.percentile(v, 95)), "max_s": float(v.max())}


class _RssWatch:
    """The process's RSS, sampled every 0.25 s: ``peak_mb`` and ``start_mb``."""

    def __init__(self):
        self.process = psutil.Process()
        self.start_mb = self.peak_mb = self.process.memory_info().rss / 1e6
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(0.25):
            self.peak_mb = max(self.peak_mb, self.process.memory_info().rss / 1e6)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def _lecturer_values(k: int, offset: float) -> list[float]:
    """``k`` distinct γ values (none cached by an earlier move of the same page)."""
    return [round(offset + 0.05 * j, 3) for j in range(k)]


def _alone(moves: int, offset: float, log) -> list[float]:
    page = Page(engine.Scenario(seed=777))
    page.opened()
    firsts, fulls = _columns([page.move_gamma(g) for g in _lecturer_values(moves, offset)])
    page.close()
    log(f"  alone: first {statistics.median(firsts) * 1e3:.0f} ms, full "
        f"{statistics.median(fulls) * 1e3:.0f} ms (median of {moves})")
    return list(firsts), list(fulls)


def _student(k: int, story, moves_per_step: int, think: tuple[float, float],
             out: dict, errors: list) -> None:
    rng = np.random.default_rng(1000 + k)
    try:
        time.sleep(rng.uniform(0, think[1]))  # students do not start in step
        page = Page(story.scenario_at(0))
        out["first"].append(page.opened())
        for step in range(1, len(story.steps)):
            time.sleep(rng.uniform(*think))
            scenario = story.scenario_at(step)
            if scenario != page.state.scenario:  # a step of text only changes nothing
                out["step"].append(page.act(lambda s=scenario: page.state.load_scenario(s)))
            for _ in range(moves_per_step):
                time.sleep(rng.uniform(*think))
                values = [g for g in np.round(np.arange(0, 1.01, 0.1), 1)
                          if g != page.state.scenario.gamma]  # the slider's 0.1 grid
                out["move"].append(page.move_gamma(float(rng.choice(values))))
        page.close()
    except Exception as exc:  # counted and reported, the others go on
        errors.append(f"student {k}: {type(exc).__name__}: {exc}")


def _class(students: int, lecturer_moves: int, offset: float, log) -> dict[str, Any]:
    from app.state.stories import load_stories

    story = load_stories()[STORY]
    out: dict[str, list] = {"first": [], "step": [], "move": []}
    errors: list[str] = []
    threads = [threading.Thread(target=_student, args=(k, story, 2, (2.0, 8.0), out, errors),
                                daemon=True) for k in range(students)]
    for t in threads:
        t.start()
    lecturer = Page(engine.Scenario(seed=777))
    lecturer.opened()
    lect = []
    for g in _lecturer_values(lecturer_moves, offset):
        time.sleep(3.0)
        lect.append(lecturer.move_gamma(g))
    for t in threads:
        t.join(WAIT)
    lecturer.close()
    actions = out["first"] + out["step"] + out["move"]
    return {"lecturer": lect, "students": actions, "errors": errors,
            "student_actions": len(actions)}


def _flood(moves: int, offset: float, pages: int, log) -> dict[str, Any]:
    from app.server.serving import LIMITS

    base = engine.Scenario(T=100.0, dt=1e-3, scheme="euler")
    big = base.replace(n_paths=max(1, int(LIMITS.max_run_work // (base.n_agents
                                                                  * base.n_steps))))
    stop = threading.Event()
    opened = [0]

    def flooder():
        held: list[Page] = []
        seed = 0
        while not stop.is_set():
            seed += 1
            held.append(Page(big.replace(seed=50_000 + seed)))
            opened[0] += 1
            if len(held) > pages:
                held.pop(0).close()
            stop.wait(3.0)
        for p in held:
            p.close()

    t = threading.Thread(target=flooder, daemon=True)
    t.start()
    time.sleep(4.0)  # the flood is under way
    victim = Page(engine.Scenario(seed=778))
    victim.opened()
    res = [victim.move_gamma(g) for g in _lecturer_values(moves, offset)]
    victim.close()
    stop.set()
    t.join(WAIT)
    return {"victim": res, "links_opened": opened[0], "largest_work": engine.work(big)}


def class_benchmark(quick: bool, log: Callable[[str], None]) -> dict[str, Any]:
    from app.state.runner import result_cache
    from app.state.scheduler import SCHEDULER

    students = 8 if quick else 30
    moves = 4 if quick else 12
    engine.simulate(engine.Scenario(n_paths=4, T=0.1))  # kernels loaded before any timing
    rss = _RssWatch()
    alone_first, alone_full = _alone(moves, 0.05, log)
    result_cache.clear()  # the class starts from a cold cache (the lecturer's values too)
    slices0 = SCHEDULER.slices
    t0 = time.perf_counter()
    cls = _class(students, moves, 0.05, log)
    class_seconds = time.perf_counter() - t0
    hits, lookups = result_cache.hits, result_cache.hits + result_cache.misses
    class_rss = rss.peak_mb
    lect_first, lect_full = _columns(cls["lecturer"])
    stud_first, stud_full = _columns(cls["students"])
    log(f"  class: lecturer first {statistics.median(lect_first) * 1e3:.0f} ms; students "
        f"first median {statistics.median(stud_first) * 1e3:.0f} ms; cache {hits}/{lookups}")
    idle_first, idle_full = _alone(moves, 0.07, log)
    flood = _flood(moves, 0.03, 4, log)
    victim_first, victim_full = _columns(flood["victim"])
    log(f"  flood: victim first {statistics.median(victim_first) * 1e3:.0f} ms, full "
        f"{statistics.median(victim_full) * 1e3:.0f} ms")
    # the same flood with every slice granted at once: the cores shared by the OS alone
    slots = SCHEDULER.slots
    SCHEDULER.slots = 10_000
    try:
        unfair = _flood(moves, 0.01, 4, log)
    finally:
        SCHEDULER.slots = slots
    unfair_first, unfair_full = _columns(unfair["victim"])
    log(f"  flood, no scheduler: victim first {statistics.median(unfair_first) * 1e3:.0f} ms, "
        f"full {statistics.median(unfair_full) * 1e3:.0f} ms")
    rss.stop()
    return {
        "students": students, "story": STORY, "think_s": [2.0, 8.0],
        "alone": {"first": _summary(alone_first), "full": _summary(alone_full)},
        "lecturer": {"first": _summary(lect_first), "full": _summary(lect_full)},
        "students_latency": {"first": _summary(stud_first), "full": _summary(stud_full)},
        "student_actions": cls["student_actions"], "errors": cls["errors"],
        "class_seconds": class_seconds, "slices": SCHEDULER.slices - slices0,
        "cache": {"hits": hits, "lookups": lookups,
                  "hit_rate": hits / lookups if lookups else None},
        "rss_mb": {"start": rss.start_mb, "class_peak": class_rss, "peak": rss.peak_mb},
        "idle": {"first": _summary(idle_first), "full": _summary(idle_full)},
        "flood": {"first": _summary(victim_first), "full": _summary(victim_full),
                  "links_opened": flood["links_opened"], "pages_held": 4,
                  "largest_work": flood["largest_work"]},
        "flood_unscheduled": {"first": _summary(unfair_first), "full": _summary(unfair_full)},
    }


def format_report(res: dict[str, Any]) -> str:
    def row(name, part):
        f, u = part["first"], part["full"]
        return (f"| {name} | {f['n']} | {f['median_s'] * 1e3:.0f} | {f['p95_s'] * 1e3:.0f} | "
                f"{u['median_s'] * 1e3:.0f} | {u['p95_s'] * 1e3:.0f} |")

    cache = res["cache"]
    rate = "-" if cache["hit_rate"] is None else f"{100 * cache['hit_rate']:.0f} %"
    lines = [
        "| page | actions | first result, median ms | p95 ms | full result, median ms | "
        "p95 ms |", "|---|---|---|---|---|---|",
        row("lecturer alone (γ moves)", res["alone"]),
        row(f"lecturer among {res['students']} students", res["lecturer"]),
        row(f"{res['students']} students (story steps and γ moves)",
            res["students_latency"]),
        row("a page alone (before the flood)", res["idle"]),
        row(f"a page while one client floods {res['flood']['pages_held']} pages of the "
            "largest link", res["flood"]),
        *([row("the same flood, every slice granted at once (the OS shares the cores)",
               res["flood_unscheduled"])] if "flood_unscheduled" in res else []), "",
        f"- Lecturer among the class / alone, first result (medians): "
        f"{res['lecturer']['first']['median_s'] / res['alone']['first']['median_s']:.2f}×; "
        f"full: {res['lecturer']['full']['median_s'] / res['alone']['full']['median_s']:.2f}×.",
        f"- Flooded / idle page, first result (medians): "
        f"{res['flood']['first']['median_s'] / res['idle']['first']['median_s']:.2f}×; full: "
        f"{res['flood']['full']['median_s'] / res['idle']['full']['median_s']:.2f}× "
        f"({res['flood']['links_opened']} links of {res['flood']['largest_work']:.2g} "
        "agent-path-steps opened).",
        f"- Shared result cache during the class: {cache['hits']:,} hits of "
        f"{cache['lookups']:,} lookups ({rate}); {res['slices']:,} scheduler slices in "
        f"{res['class_seconds']:.0f} s.",
        f"- Server RSS: {res['rss_mb']['start']:.0f} MB at start, peak "
        f"{res['rss_mb']['class_peak']:.0f} MB during the class, {res['rss_mb']['peak']:.0f} MB "
        "over the whole bench (flood included).",
    ]
    if res["errors"]:
        lines.append(f"- Errors: {len(res['errors'])}: " + "; ".join(res["errors"][:3]))
    return "\n".join(lines)
