"""Presenter mode on the dashboard itself (#20): at 1280×720 the large plot is whole on the
first screen even when its heavy-tail note is up (the default scenario has one), a story
step's plot is the one shown large (also when the story is started in the moment it is
picked), and at 150 % zoom the story's buttons are not cut."""

from __future__ import annotations

import logging

import pytest
from test_dashboard import open_app

from app.render import plot_trust

pytestmark = pytest.mark.browser

JS_FIGURE_BOX = """(name) => {
  const v = Bokeh.index.find_one(Bokeh.documents[0].get_model_by_name(name));
  const r = v.el.getBoundingClientRect();
  return [r.left, r.top, r.right, r.bottom];
}"""


def test_the_large_plot_is_whole_at_1280x720(page, app_server):
    page.set_viewport_size({"width": 1280, "height": 720})
    app = open_app(page, app_server, query="?presenter=1")
    # the default scenario's run has a heavy-tail note, which pushed the plot down
    assert plot_trust.heavy_tail_note(plot_trust.heavy_tails(app.state.result))
    app.wait(lambda: "presenter" in page.evaluate("document.body.className"), "presenter", 20)
    page.wait_for_timeout(800)  # Bokeh re-lays out
    left, top, right, bottom = page.evaluate(JS_FIGURE_BOX, "errors_figure")
    assert top >= 64 and bottom <= 720 and right <= 1280, (left, top, right, bottom)
    assert not page.locator(".heavy-tail-note").first.is_visible()
    assert app.errors() == []


def test_a_story_step_shows_its_plot_large(page, app_server):
    page.set_viewport_size({"width": 1280, "height": 720})
    app = open_app(page, app_server, query="?presenter=1&story=network_matters")
    story = app.dash.story
    app.wait(lambda: story.active and story.focus == "graph", "the story's first step", 20)
    page.locator(".story-next button").click()
    app.wait(lambda: story.focus == "relative", "the step on the relative states", 20)
    app.wait(lambda: app.dash.presenter.plot == "relative", "the large plot switched", 10)
    app.wait(lambda: page.locator(".block-relative").first.is_visible()
             and not page.locator(".block-errors").first.is_visible(),
             "the relative states shown instead of the errors", 20)
    assert app.errors() == []


#: Picks a story in the page's select and presses Start in the same task: the click reaches
#: the server while the select's change is still pending (Panel debounces it), and Panel
#: then runs the click's callbacks without the document lock.
JS_PICK_AND_START = """([select, start, title]) => {
  const option = Array.from(select.options).find((o) => o.textContent === title);
  select.value = option.value;
  select.dispatchEvent(new Event('change'));
  start.click();
}"""


def test_a_story_started_as_it_is_picked_shows_its_plot_large(page, app_server, caplog):
    # In the full browser run (cc8, cc9) such a click, run unlocked, had the presenter's
    # figure heights refused by Bokeh, and the step's view was never switched in the page.
    page.set_viewport_size({"width": 1280, "height": 720})
    app = open_app(page, app_server, query="?presenter=1")
    story, presenter = app.dash.story, app.dash.presenter
    key = "gamma_speeds_adaptation"
    focus = story.stories[key].steps[0].focus
    assert focus == "gains" and presenter.plot != focus
    select = page.locator(".story-select select").element_handle()
    start = page.locator(".story-start button").element_handle()
    with caplog.at_level(logging.ERROR, logger="app.components.presenter"):
        page.evaluate(JS_PICK_AND_START, [select, start, story.stories[key].title])
        app.wait(lambda: story.active and story.story_key == key, "the story started", 30)
        app.wait(lambda: presenter.bridge.applied == f"presenter presenter-{focus}",
                 f"the page's presenter classes for {focus!r} (it has "
                 f"{presenter.bridge.applied!r})", 20)
        app.wait(lambda: page.locator(f".block-{focus}").first.is_visible()
                 and not page.locator(".block-errors").first.is_visible(),
                 f"the {focus} plot shown instead of the errors", 20)
    refused = [r.getMessage() for r in caplog.records if r.name == presenter.__module__]
    assert refused == []
    assert app.errors() == []


def test_the_story_buttons_are_whole_at_150_percent(browser, app_server):
    ctx = browser.new_context(viewport={"width": 853, "height": 480}, device_scale_factor=1.5)
    page = ctx.new_page()
    try:
        app = open_app(page, app_server, query="?presenter=1&story=network_matters")
        app.wait(lambda: app.dash.story.active, "the story", 20)
        page.wait_for_timeout(800)
        for css in (".story-back", ".story-next", ".story-leave"):
            button = page.locator(f"{css} button").first
            whole = button.evaluate("(b) => b.scrollWidth <= b.clientWidth + 1")
            box = button.bounding_box()
            sidebar = page.locator("#sidebar").bounding_box()
            assert whole and box["x"] + box["width"] <= sidebar["x"] + sidebar["width"], \
                (css, box, sidebar)
        assert app.errors() == []
    finally:
        ctx.close()
