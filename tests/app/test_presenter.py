"""Presenter mode without a browser: presenter_styles scales the TimeFigures' fonts, lines,
markers and heights and puts back exactly what was there (every renderer kept); the URL flag;
the toggle drives the figures and the page bridge; the CSS hides the other plots."""

from __future__ import annotations

import re

import numpy as np
import param
import pytest

from app.components import presenter as pm
from app.components.presenter import (
    PLOTS,
    PRESENTER_CSS,
    PresenterToggle,
    presenter_figures,
    presenter_from_args,
    presenter_plot_from_args,
    presenter_styles,
)
from app.render.figures import TimeFigures


def snapshot(figs) -> dict:
    """Every property of every model reachable from the figures, by model id."""
    out = {}
    for fig in presenter_figures(figs):
        for model in fig.references():
            out[model.id] = {name: repr(value) for name, value in
                             model.properties_with_values(include_defaults=True).items()
                             if name not in ("data", "js_property_callbacks")}
    return out


@pytest.fixture
def figs():
    f = TimeFigures()
    f.ensure_components(2)
    return f


def test_styles_scale_fonts_lines_markers_and_heights(figs):
    errors, agents = figs.errors, figs.agents
    axis = errors.xaxis[0]
    thick = next(r for r in errors.renderers if getattr(r.glyph, "line_width", None) == 3)
    marker = next(r.glyph for r in agents.renderers if hasattr(r.glyph, "size"))
    before = (axis.major_label_text_font_size, axis.axis_label_text_font_size,
              thick.glyph.line_width, marker.size, errors.height, figs.cursors[0].line_width)
    presenter_styles(figs, True)
    assert axis.major_label_text_font_size == f"{float(before[0][:-2]) * pm.FONT_SCALE:.4g}px"
    assert axis.axis_label_text_font_size == f"{float(before[1][:-2]) * pm.FONT_SCALE:.4g}px"
    assert thick.glyph.line_width == pytest.approx(3 * pm.LINE_SCALE)
    assert marker.size == pytest.approx(before[3] * pm.MARKER_SCALE)
    assert errors.height == round(before[4] * pm.HEIGHT_SCALE)
    assert figs.cursors[0].line_width == pytest.approx(before[5] * pm.LINE_SCALE)
    assert pm.FONT_SCALE >= 1.35


def _fonts(figs) -> dict:
    return {(model.id, name): getattr(model, name)
            for fig in presenter_figures(figs) for model in fig.references()
            for name in model.properties() if name.endswith("text_font_size")}


def test_every_text_of_every_figure_grows_by_at_least_135_percent(figs):
    before = _fonts(figs)
    presenter_styles(figs, True)
    after = _fonts(figs)
    sized = [k for k, v in before.items() if isinstance(v, str) and v.endswith("px")]
    assert len(sized) > 20
    for key in sized:
        assert float(after[key][:-2]) >= 1.35 * float(before[key][:-2]), key


def test_styles_are_restored_exactly_and_renderers_kept(figs):
    before = snapshot(figs)
    renderers = {id(f): list(f.renderers) for f in presenter_figures(figs)}
    presenter_styles(figs, True)
    presenter_styles(figs, True)  # twice: not scaled twice
    assert snapshot(figs) != before
    for f in presenter_figures(figs):
        assert f.renderers == renderers[id(f)]
    presenter_styles(figs, False)
    assert snapshot(figs) == before
    presenter_styles(figs, False)  # off when off: nothing changes
    assert snapshot(figs) == before


def test_on_twice_does_not_compound(figs):
    presenter_styles(figs, True)
    once = snapshot(figs)
    presenter_styles(figs, True)
    assert snapshot(figs) == once


def test_figures_built_later_get_the_styles_and_lose_them(figs):
    presenter_styles(figs, True)
    figs.ensure_components(3)
    new = figs.relative[2][0]
    plain = new.yaxis[0].axis_label_text_font_size
    presenter_styles(figs, True)
    assert new.yaxis[0].axis_label_text_font_size != plain
    presenter_styles(figs, False)
    assert new.yaxis[0].axis_label_text_font_size == plain


@pytest.mark.parametrize("args, on, plot", [
    (None, False, None),
    ({}, False, None),
    ({"presenter": [b"1"]}, True, None),
    ({"presenter": [b"true"]}, True, None),
    ({"presenter": [b"On"]}, True, None),
    ({"presenter": ["yes"]}, True, None),
    ({"presenter": [b"0"]}, False, None),
    ({"presenter": [b""]}, False, None),
    ({"presenter": [b"<script>"]}, False, None),
    ({"presenter": [b"0", b"1"]}, True, None),  # the last one counts
    ({"presenter": [b"gains"]}, True, "gains"),
    ({"presenter": [b"1"], "plot": [b"comparison"]}, True, "comparison"),
    ({"plot": [b"nonsense"], "presenter": [b"1"]}, True, None),
    ({"presenter": b"1"}, True, None),
    ({"presenter": [b"\xff\xfe"]}, False, None),
])
def test_url_flag(args, on, plot):
    assert presenter_from_args(args) is on
    assert presenter_plot_from_args(args) == plot


def test_toggle_drives_figures_and_bridge(figs):
    before = snapshot(figs)
    t = PresenterToggle(figs)
    assert not t.on and not t.bridge.active and t.plot == "errors"
    assert list(t.param.plot.objects) == list(PLOTS)
    t.toggle.value = True
    assert t.on and t.bridge.active and snapshot(figs) != before
    t.plot = "gains"
    assert t.bridge.plot == "gains"
    t.on = False
    assert not t.bridge.active and snapshot(figs) == before
    assert t.bridge.css == PRESENTER_CSS


def test_toggle_on_at_load(figs):
    t = PresenterToggle(figs, on=True, plot="comparison")
    assert t.bridge.active and t.bridge.plot == "comparison"
    assert figs.errors.height == round(TimeFigures().errors.height * pm.HEIGHT_SCALE)


def test_css_hides_every_other_plot_for_each_choice():
    css = PRESENTER_CSS
    blocks = ("errors", "gains", "relative")
    for plot in blocks:
        assert f"body.presenter.presenter-{plot} .plot-block:not(.block-{plot})" in css
    assert "body.presenter.presenter-comparison .plot-block" in css
    for plot in blocks:  # the comparison card goes when a time plot is chosen
        assert f"body.presenter.presenter-{plot} #main > .card-margin:has(.comparison-card)" in css
    # every rule is keyed on the body's classes (the bridge mirrors only such rules)
    rules = re.sub(r"/\*.*?\*/", "", css, flags=re.S)
    selectors = re.findall(r"(?m)^\s*([^{}\s@][^{}]*)\{", rules)
    assert len(selectors) > 15
    for group in selectors:
        for sel in group.split(","):
            assert sel.strip().startswith("body.presenter"), sel


def test_extra_figures_scaled_and_restored(figs):
    from app.components.editor.graph_layout import NODE_SIZE
    from app.components.editor.network_editor import NetworkEditor, circular_positions

    editor = NetworkEditor(weights=np.ones((4, 4)) - np.eye(4), positions=circular_positions(4))
    fig = editor.figure
    before = {m.id: repr(m.properties_with_values(include_defaults=True))
              for m in fig.references() if not hasattr(m, "data")}
    renderers = list(fig.renderers)
    presenter_styles(figs, True, [fig])
    nodes = next(r.glyph for r in fig.renderers if isinstance(getattr(r.glyph, "size", None),
                                                                (int, float)))
    assert nodes.size == pytest.approx(NODE_SIZE * pm.MARKER_SCALE)
    assert fig.height == 360  # its pane has a fixed height
    presenter_styles(figs, False)
    after = {m.id: repr(m.properties_with_values(include_defaults=True))
             for m in fig.references() if not hasattr(m, "data")}
    assert after == before and fig.renderers == renderers


@pytest.mark.parametrize("plot", ["errors", "gains", "relative"])
def test_a_short_window_fits_the_large_plot_and_off_puts_every_height_back(figs, plot):
    """A 150 % zoom of 720 px is 480 px: the large plot gets the window's height less what is
    above it (never under MIN_PLOT_HEIGHT); the other plots keep their presenter height; a
    tall window keeps the presenter height; off restores the original heights exactly."""
    original = {id(f): f.height for f in presenter_figures(figs)}
    toggle = PresenterToggle(figs, plot=plot)
    toggle.bridge.window_height = 480
    toggle.on = True
    large = {id(f) for f in pm.large_figures(figs, plot)}
    assert large
    for fig in presenter_figures(figs):
        full = round(original[id(fig)] * pm.HEIGHT_SCALE)
        above = pm.ABOVE_THE_PLOT + pm.ABOVE_EXTRA.get(plot, 0)
        expected = (min(full, max(pm.MIN_PLOT_HEIGHT, 480 - above))
                    if id(fig) in large else full)
        assert fig.height == expected, fig.name
        if id(fig) in large:
            assert fig.height + above <= 480 < full + above
    toggle.bridge.window_height = 2000  # a tall window: the full presenter height again
    assert all(fig.height == round(original[id(fig)] * pm.HEIGHT_SCALE)
               for fig in presenter_figures(figs))
    toggle.bridge.window_height = 300  # never under the minimum
    assert all(fig.height == pm.MIN_PLOT_HEIGHT for fig in pm.large_figures(figs, plot))
    toggle.on = False
    assert {id(f): f.height for f in presenter_figures(figs)} == original


# ------------------------------------------------------------- the view a story step shows
#: Where a story step's focus is drawn (the views' own classes), and the main card holding it.
_VIEW = {"errors": (".block-errors", ".results-panel"), "gains": (".block-gains", ".results-panel"),
         "relative": (".block-relative", ".results-panel"),
         "effort": (".block-effort", ".results-panel"),
         "comparison": (".comparison-card", ".comparison-card"),
         "replay": (".agents-card", ".agents-card"), "theorem": (".theorem-card", ".top-row")}


def hidden_by_css(css: str, body: set[str]) -> list[str]:
    """The selectors (without their ``body.…`` part) that ``css`` sets to ``display: none``
    for a body with the classes ``body``, read the way PresenterBridge reads them (the rules
    inside @media blocks included)."""
    text = re.sub(r"/\*.*?\*/", "", css, flags=re.S)
    text = re.sub(r"@media[^{]*\{", "", text)  # a media block's rules count as plain rules
    out = []
    for selectors, style in re.findall(r"([^{}]+)\{([^{}]*)\}", text):
        if not re.search(r"display:\s*none", style):
            continue
        for sel in selectors.split(","):
            m = re.match(r"^\s*body((?:\.[\w-]+)*)\s+(.+?)\s*$", sel)
            if m and set(filter(None, m.group(1).split("."))) <= body:
                out.append(m.group(2))
    return out


def view_hidden(view: str, hidden: list[str]) -> bool:
    own, card = _VIEW[view]
    for sel in hidden:
        if sel in (own, f"#main > .card-margin:has({card})"):
            return True
        if own.startswith(".block-") and (sel == ".plot-block" or (
                sel.startswith(".plot-block:not(") and sel != f".plot-block:not({own})")):
            return True
    return False


def test_every_view_a_story_step_points_at_is_the_one_shown_large():
    """A story's step on the effort, the replay or the theorems once left the large plot as
    it was and the view hidden (presenter.css hid the agents' and the theorems' cards, and
    'effort' was no choice): each focus of assets/stories.json but the graph (always shown)
    becomes the large view, and the CSS shows it and hides every other one."""
    from app.state.presets import load_presets
    from app.state.stories import load_stories

    class Story(param.Parameterized):
        focus = param.String("")

    focuses = {step.focus for story in load_stories(presets=load_presets()).values()
               for step in story.steps} - {"graph"}
    assert {"effort", "replay", "theorem", "errors"} <= focuses
    for focus in sorted(focuses):
        story, toggle = Story(), PresenterToggle(on=True)
        toggle.follow(story)
        story.focus = focus
        assert toggle.plot == focus and toggle.bridge.plot == focus
        hidden = hidden_by_css(PRESENTER_CSS, {"presenter", f"presenter-{focus}"})
        assert not view_hidden(focus, hidden), (focus, hidden)
        for other in set(_VIEW) - {focus}:
            assert view_hidden(other, hidden), (focus, other)


@pytest.mark.parametrize("plot", sorted(set(PLOTS) - {"relative"}))
def test_each_large_view_has_its_figure_sized_to_the_window(figs, plot):
    toggle = PresenterToggle(figs, plot=plot)
    toggle.bridge.window_height = 480
    toggle.on = True
    large = pm.large_figures(figs, plot)
    assert large == ([] if plot == "theorem" else
                     [figs.agents if plot == "replay" else getattr(figs, plot)])
    above = pm.ABOVE_THE_PLOT + pm.ABOVE_EXTRA.get(plot, 0)
    for fig in large:
        assert fig.height == max(pm.MIN_PLOT_HEIGHT, 480 - above), fig.name


def test_the_graph_drawing_fits_a_short_window_too(figs):
    """At 150 % zoom (480 px) the graph's 360 px drawing ran past the window's bottom on a
    story step about the graph: in presenter mode it gets the window less ABOVE_THE_PLOT,
    a tall window its own height, and off puts its height back."""
    from app.components.editor.network_editor import NetworkEditor, circular_positions

    fig = NetworkEditor(weights=np.ones((4, 4)) - np.eye(4),
                        positions=circular_positions(4)).figure
    own = fig.height
    toggle = PresenterToggle(figs, extra_figures=[fig])
    toggle.bridge.window_height = 480
    toggle.on = True
    above = pm.ABOVE_THE_PLOT + pm.ABOVE_EXTRA["graph"]
    assert fig.height == max(pm.MIN_PLOT_HEIGHT, 480 - above) < own
    toggle.bridge.window_height = 2000
    assert fig.height == own
    toggle.bridge.window_height = 480
    toggle.on = False
    assert fig.height == own


def test_reveal_names_the_large_plots_figure_or_the_refusal(figs):
    """``reveal`` tells the page what to scroll whole into sight: the large plot's figure (by
    its name, which the page finds), the theorems' card, or the status panel of refused
    inputs; it pulses once per call, and not at all with presenter mode off."""
    t = PresenterToggle(figs)
    t.reveal()
    assert t.bridge.pulse == 0  # off: the page's scroll is the user's
    t.on = True
    names = {fig.name for fig in presenter_figures(figs)}
    for plot in PLOTS:
        t.plot = plot
        before = t.bridge.pulse
        t.reveal()
        assert t.bridge.pulse == before + 1
        if plot == "theorem":
            assert t.bridge.reveal == ".theorem-card"
        else:
            assert t.bridge.reveal in names
            assert t.bridge.reveal == pm.large_figures(figs, plot)[0].name
    t.reveal(refused=True)
    assert t.bridge.reveal == ".status-panel"
    t.reveal(refused=True, story_step=True)  # a story's step: the view it points at
    assert t.bridge.reveal == ".story-focus"
