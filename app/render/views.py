"""HTML read-outs built from engine objects: the theorem panel and the graph facts.

Pure functions (engine objects in, HTML text out) so they are tested without a browser.
Formulas are Unicode/HTML, not LaTeX: the page must work with no network access.
"""

from __future__ import annotations

import html
import math

import numpy as np

__all__ = ["graph_html", "is_hurwitz", "theorem_html", "theorem_summary"]

_TICK = '<span class="ok">✓</span>'
_CROSS = '<span class="bad">✗</span>'

# How the paper names its results, for the theorem panel.
THEOREM_BLURBS = {
    "theorem_1": "directed graph with a spanning tree, unified protocol, μ > 1, γ = 0",
    "theorem_4_1": "directed graph with a spanning tree, unified protocol, μ = 1, γ = 0",
    "remark": "directed graph, Σᵢ = k₁(k₂ + σᵢ)^μ, μ > 1, k₁, k₂, cᵢ(0) ≥ 1",
    "theorem_3_1": "connected undirected graph, Σᵢ = 1, γ = 0",
    "theorem_3_2": "connected undirected graph, Σᵢ = 1, 1/λmax(P) ≤ γ < 3/(2λmax(P))",
}


def _num(v, digits: int = 4) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}g}"
    if isinstance(v, (tuple, list)):
        return "(" + ", ".join(_num(x, digits) for x in v) + ")"
    return html.escape(str(v))


def theorem_summary(report) -> tuple[str, list[str]]:
    """``(headline, applicable titles)`` of a TheoremReport."""
    if report is None:
        return "Theorems not checked (fix the inputs first).", []
    applicable = [t for t in report.theorems if t.applies]
    if not report.sare_ok:
        return "No theorem applies: the SARE has no positive definite solution.", []
    if not applicable:
        return "No theorem applies to this scenario.", []
    titles = [t.title for t in applicable]
    return "Applies: " + "; ".join(titles), titles


def theorem_html(report, *, gamma: float | None = None) -> str:
    """The theorem panel: which theorem applies, every condition ✓/✗ with its value, δ.

    The same inputs give the same text, so a preview while dragging and the report after the
    release do not redraw the panel twice.
    """
    headline, titles = theorem_summary(report)
    cls = "applies" if titles else "none-applies"
    parts = [f'<div class="theorem-report {cls}" data-applicable="'
             f'{html.escape(",".join(report.applicable if report is not None else ()))}">']
    parts.append(f'<div class="theorem-headline">{html.escape(headline)}</div>')
    if report is None:
        parts.append("</div>")
        return "".join(parts)
    if not report.sare_ok:
        parts.append(f'<p class="sare-message">{html.escape(report.sare_message or "")}</p>')
    # rates and the γ window
    delta, as_rate = report.delta, report.as_rate
    window, bounded = report.gamma_window, report.input_bounded
    rows = []
    rows.append(("δ = 1/λmax(P) (m.s. rate)", _num(delta)))
    rows.append(("δ/2 (a.s. rate of |ϑ|)", _num(as_rate)))
    if window is not None and len(window) == 2 and None not in window:
        lo, hi = window
        inside = ""
        if gamma is not None:
            inside = (f" — γ = {gamma:g} is inside" if lo <= gamma < hi else
                      f" — γ = {gamma:g} is outside")
        rows.append(("γ window of Theorem 3.2", f"[{_num(lo)}, {_num(hi)}){inside}"))
    if bounded is not None:
        rows.append(("input bounded (γ < 3/(2λmax(P)))", _TICK + " yes" if bounded
                     else _CROSS + " not guaranteed"))
    parts.append('<table class="rates">')
    for k, v in rows:
        parts.append(f"<tr><th>{k}</th><td>{v}</td></tr>")
    parts.append("</table>")
    # none applies: those about the current protocol are shown open, with their ✗ in view
    shown = set(report.applicable) or {
        th.key for th in report.theorems
        if any(c.name == "protocol" and c.passed for c in th.conditions)}
    for th in report.theorems:
        mark = _TICK if th.applies else _CROSS
        state = "applies" if th.applies else "does not apply"
        blurb = THEOREM_BLURBS.get(th.key, "")
        parts.append(f'<details class="theorem {"on" if th.applies else "off"}" '
                     f'data-key="{html.escape(th.key)}"{" open" if th.key in shown else ""}>')
        parts.append(f"<summary>{mark} <b>{html.escape(th.title)}</b> — {state}"
                     + (f'<div class="blurb">{blurb}</div>' if blurb else "") + "</summary>")
        parts.append('<ul class="conditions">')
        for c in th.conditions:
            cm = _TICK if c.passed else _CROSS
            value = _num(c.value)
            req = html.escape(str(c.requirement)) if c.requirement not in (None, "") else ""
            parts.append(f"<li>{cm} {html.escape(str(c.name))}: <code>{value}</code>"
                         + (f' <span class="req">(needs {req})</span>' if req else "")
                         + "</li>")
        parts.append("</ul>")
        notes = th.notes
        if notes:
            if isinstance(notes, str):
                notes = [notes]
            for n in notes:
                parts.append(f'<div class="note">{html.escape(str(n))}</div>')
        parts.append("</details>")
    parts.append("</div>")
    return "".join(parts)


def is_hurwitz(A) -> bool:
    """True when every eigenvalue of A has a negative real part (each agent decays alone)."""
    if A is None:
        return False
    A = np.asarray(A, dtype=float)
    return bool(A.size and np.all(np.isfinite(A)) and np.linalg.eigvals(A).real.max() < 0)


def _split_consequence(A) -> str:
    """What a split graph means for agreement, given the agents' own dynamics A."""
    if is_hurwitz(A):
        return ("— but A is Hurwitz, so the agents all decay to 0 anyway (they agree at 0 "
                "without hearing each other)")
    return ("— in general they do not all agree (A is not Hurwitz: each group follows its "
            "own course)")


def graph_html(graph, error: str = "", A=None) -> str:
    """Facts about the communication graph: spanning tree / connected, V_l, λ2. ``A`` (the
    agents' own dynamics) decides what a split graph means for agreement."""
    if graph is None:
        return f'<div class="graph-facts bad">{html.escape(error or "No graph.")}</div>'
    N = graph.n_agents
    kind = "directed" if graph.directed else "undirected"
    items = [f"<li><b>{kind}</b>, N = {N} agents</li>"]
    if graph.directed:
        ok = graph.has_spanning_tree
        items.append(f'<li class="spanning-tree">{_TICK if ok else _CROSS} '
                     f'{"has a directed spanning tree" if ok else "no directed spanning tree"}'
                     "</li>")
        if not ok:
            roots = graph.condensation_roots
            if roots:
                txt = ", ".join("{" + ", ".join(str(i) for i in r) + "}" for r in roots)
                items.append(f"<li>{len(roots)} groups hear no one outside themselves: {txt} "
                             f"{_split_consequence(A)}.</li>")
            items.append(f"<li>{_TICK if graph.connected else _CROSS} weakly connected</li>")
    else:
        ok = graph.connected
        items.append(f'<li class="spanning-tree">{_TICK if ok else _CROSS} '
                     f'{"connected" if ok else "not connected"}</li>')
        if not ok:
            items.append(f"<li>the separate components hear nothing of each other "
                         f"{_split_consequence(A)}.</li>")
    if graph.leader_set:
        leaders = ", ".join(str(i) for i in graph.leader_set)
        items.append(f'<li class="leader-set">leader set V<sub>l</sub> = {{{leaders}}} '
                     f"(M = {len(graph.leader_set)})</li>")
    if graph.lambda2 is not None:
        items.append(f"<li>λ<sub>2</sub>(L) = {_num(graph.lambda2)} (algebraic connectivity)"
                     "</li>")
    if graph.directed and graph.has_spanning_tree:
        if graph.lambda2_leader is not None:
            items.append(f"<li>λ<sub>2</sub>(RL<sub>11</sub> + L<sub>11</sub><sup>T</sup>R) = "
                         f"{_num(graph.lambda2_leader)}</li>")
        if graph.lambda1_follower is not None:
            items.append(f"<li>λ<sub>1</sub>(SL<sub>22</sub> + L<sub>22</sub><sup>T</sup>S) = "
                         f"{_num(graph.lambda1_follower)}</li>")
        if graph.sigma_max_SL21 is not None:
            items.append(f"<li>σ<sub>max</sub>(SL<sub>21</sub>) = "
                         f"{_num(graph.sigma_max_SL21)}</li>")
    return f'<ul class="graph-facts">{"".join(items)}</ul>'
