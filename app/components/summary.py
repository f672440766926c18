"""Above the fold: a first-visit hint (what to do first) and one line that says what the plotted
run shows (did the agents agree, how fast, against which guarantee), so that the answer to a
what-if is on screen before any plot is scrolled to."""

from __future__ import annotations

import math

import numpy as np
import panel as pn
import param
from panel.custom import JSComponent

import engine
from app.components.js import read_js
from app.components.widgets import callback, html_pane
from app.render import plot_trust
from app.render.text import as_html
from app.state.state import ExplorerState

__all__ = ["FirstVisitHint", "ResultSummary", "summary_text", "verdict"]

#: E|ϑ|²(T)/E|ϑ|²(0) at or below this: "the agents agree"; at or above AGREE_NOT: they do not
#: (the thresholds the teaching presets' claims use, docs/TEACHING.md).
AGREE, AGREE_NOT = 1e-2, 0.1


def verdict(ratio: float) -> tuple[str, str]:
    """``(kind, words)`` for the fall E|ϑ|²(T)/E|ϑ|²(0) over the horizon."""
    if not math.isfinite(ratio):
        return "none", "no finite disagreement to compare"
    if ratio <= AGREE:
        return "agree", "the agents agree"
    if ratio >= AGREE_NOT:
        return "disagree", "no agreement within T"
    return "slow", "agreement under way, not settled by T"


def _fall(ratio: float) -> str:
    if ratio <= 0:
        return "falls to 0"
    if ratio < 1:
        return f"falls {1 / ratio:.3g}×"
    return f"stays at {100 * ratio:.0f} % of its start" if ratio < 1.5 else \
        f"grows {ratio:.3g}×"


def summary_text(result: engine.Result, fit=None, report=None) -> tuple[str, str]:
    """``(kind, text)``: the result in one line (plain text, escaped where it becomes HTML);
    ``report`` is the ``engine.TheoremReport`` of ``result.scenario`` (its guaranteed δ)."""
    d = np.asarray(result.ms_disagreement, dtype=float)
    t = np.asarray(result.t, dtype=float)
    if result.n_paths_used == 0 or d.size == 0 or not np.isfinite(d[[0, -1]]).all():
        return "none", "No statistics: every path diverged (see the message above)."
    ratio = float(d[-1] / d[0]) if d[0] > 0 else math.nan
    kind, words = verdict(ratio)
    parts = [f"E|ϑ|² {d[0]:.3g} → {d[-1]:.3g} over t ∈ [0, {t[-1]:g}]: "
             f"{_fall(ratio) if math.isfinite(ratio) else 'starts at 0'} — {words}"]
    if fit is not None and math.isfinite(fit.rate):
        parts.append(f"fitted rate {plot_trust.rate_text(fit)}")
    if report is not None and report.rate_guaranteed:
        parts.append(f"guaranteed δ = {report.delta:.3g}")
    gains = np.asarray(result.mean_gain, dtype=float)
    if gains.size and np.isfinite(gains[-1]).all():
        parts.append(f"mean gains c(T) {gains[-1].min():.3g}–{gains[-1].max():.3g}")
    paths = f"{result.n_paths_used:,} paths"
    if result.n_diverged:
        paths += f" ({result.n_diverged} diverged, left out)"
    parts.append(paths)
    if bool(np.asarray(result.disagreement_heavy_tailed).any()):
        parts.append("the mean is set by a few paths in places: see the median")
    return kind, " · ".join(parts)


class ResultSummary(pn.viewable.Viewer):
    """The plotted run in one line, once it is complete and of the current inputs."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, **params):
        super().__init__(state=state, **params)
        self.pane = html_pane("", css_classes=["result-summary"], sizing_mode="stretch_width",
                              margin=(0, 10))
        self._of = None  # the result the line describes
        state.param.watch(self._draw, ["result", "scenario", "errors"])
        self._draw()

    def __panel__(self):
        return self.pane

    @callback
    def _draw(self, *events) -> None:
        s = self.state
        res = s.result
        # only a complete run of the current inputs: a preview or partial would claim too much
        if res is None or not s.result_is_current or res.scenario != s.scenario \
                or not res.complete:
            self._of = None
            self.pane.param.update(object="", visible=False)
            return
        if res is self._of:
            return
        self._of = res
        # the state's report is of this scenario (the line is drawn only for a current run)
        kind, text = summary_text(res, engine.fit_rate(res), s.report)  # NaN rate: left out
        self.pane.param.update(
            object=f'<span class="summary-{kind}">{as_html(text)}</span>', visible=True)


class FirstVisitHint(JSComponent):
    """What to do first, until the visitor closes it (remembered in the browser's storage)."""

    _esm = read_js("first_visit_hint.js")
    _stylesheets = ["""
.hint-box { background: #eef5fc; border-left: 4px solid #1f77b4; padding: 6px 32px 6px
  10px; position: relative; font-size: 14px; line-height: 1.4; }
.hint-box.closed { display: none; }
.hint-close { position: absolute; right: 6px; top: 4px; border: none; background: none;
  font-size: 18px; cursor: pointer; line-height: 1; }
"""]
