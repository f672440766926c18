"""What each plot shows, in words and in the paper's formulas (the captions above the plots)."""

from __future__ import annotations

import panel as pn

from app.components.widgets import html_pane

__all__ = ["EXPLAIN", "explain"]

EXPLAIN = {
    "relative": (
        "Relative states of sample paths",
        "Each agent's state minus agent 0's, one plot per state component (the paper's Figures "
        "6 and 8; agents are numbered from 0 as in the graph, so agent 0 is the paper's agent 1)."
        " Consensus means every curve goes to 0. Solid: the first recorded path; dashed: two more.",
        "x<sub>ik</sub>(t) − x<sub>0k</sub>(t),  dx<sub>i</sub> = (Ax<sub>i</sub> + "
        "Bu<sub>i</sub>)dt + Cx<sub>i</sub>dw"),
    "gains": (
        "Adaptive gains",
        "Each agent tunes its own coupling gain from what it sees of its neighbours; no one needs "
        "global information. Thick: mean over paths; shaded: 10–90 % of paths; hatched: the "
        "95 % interval of the mean; dashed: one path.",
        "ċ<sub>i</sub> = e<sup>γt</sup> ξ<sub>i</sub><sup>T</sup>Γξ<sub>i</sub>,  "
        "ξ<sub>i</sub> = Σ<sub>j</sub> w<sub>ij</sub>(x<sub>i</sub> − x<sub>j</sub>),  "
        "Γ = PBB<sup>T</sup>P"),
    "errors": (
        "Mean-square relative errors",
        "The ensemble average over the paths that did not diverge, on a log axis (the paper's "
        "m.s. plots). Thin: each agent; thick: summed over agents; shaded: 10–90 % of paths; "
        "hatched: the 95 % interval of the mean. Amber strips mark where a mean is set by a few "
        "paths (a heavy tail): read the median there. Where Theorem 3.2 applies, the dashed line "
        "shows its guaranteed slope e<sup>−δt</sup>; where the closed loop is linear, the dotted "
        "line is the exact curve.",
        "E|x<sub>ik</sub> − x<sub>0k</sub>|<sup>2</sup>,  δ = 1/λ<sub>max</sub>(P)"),
    "effort": (
        "Control effort",
        "How hard each agent pushes, along the first recorded path. Theorem 3.2 guarantees a "
        "bounded input for γ < 3/(2λ<sub>max</sub>(P)).",
        "|u<sub>i</sub>| = |c<sub>i</sub>Σ<sub>i</sub>Kξ<sub>i</sub>|,  K = −B<sup>T</sup>P,  "
        "Σ<sub>i</sub> = k<sub>1</sub>(k<sub>2</sub> + σ<sub>i</sub>/c<sub>i</sub>)<sup>μ</sup>"),
    "comparison": (
        "γ comparison",
        "The same scenario run for every γ in the list; the paper (Figures 9–10, γ = 0, 0.5, 1) "
        "reports faster convergence for larger γ, which makes the gains grow faster. Check it "
        "here: where the decay is set by a mode the input barely reaches (in the paper's example "
        "x<sub>1</sub>, A<sub>11</sub> = −0.5, so E|ϑ|<sup>2</sup> ~ e<sup>−t</sup>), every γ "
        "gives the same rate. Dashed: the exponential fit of E|ϑ|<sup>2</sup> over the last "
        "three quarters of the horizon, its rate in the legend and, with its 95 % interval "
        "(a jackknife over 20 groups of paths), in the table. <i>Relative to γ = …</i> "
        "divides every curve by the smallest γ's (a log axis around 1), so that a factor of 2 "
        "shows when the curves span many decades.",
        "E|ϑ(t)|<sup>2</sup> = E Σ<sub>i</sub>|x<sub>i</sub> − x̄|<sup>2</sup>  ≈  "
        "e<sup>a − rate·t</sup>,  or per component Σ<sub>i</sub>E|x<sub>ik</sub> − "
        "x<sub>0k</sub>|<sup>2</sup>"),
    "agents": (
        "Watch the agents converge",
        "One sample path replayed: every dot is an agent in its state plane, with a short trail. "
        "Press play; the dashed cursor in the plots above follows the same time.",
        "(x<sub>i1</sub>(t), x<sub>i2</sub>(t)),  i = 0 … N−1"),
}


def explain(key: str) -> pn.pane.HTML:
    title, text, formula = EXPLAIN[key]
    body = (f'<div class="explain"><h3>{title}</h3><p>{text}</p>'
            f'<div class="formula">{formula}</div></div>')
    return html_pane(body, sizing_mode="stretch_width", margin=(0, 10),
                        css_classes=[f"explain-{key}"])
