"""A lecturer's link: ``/app?story=<key>`` opens the dashboard at that story's first step (with
``&presenter=1`` on the projector layout); a key that is no story is said, as text."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from test_dashboard import open_app

pytestmark = pytest.mark.browser

STORIES = json.loads((Path(__file__).resolve().parents[2] / "assets" / "stories.json")
                     .read_text(encoding="utf-8"))["stories"]


def test_a_story_link_opens_its_first_step_in_presenter_mode(page, app_server):
    key = "gamma_speeds_adaptation"
    app = open_app(page, app_server, query=f"?story={key}&presenter=1")
    first = STORIES[key]["steps"][0]
    app.wait(lambda: first["title"] in app.text(".story-step-pane"), "the story's first step", 30)
    assert "step 1 of" in app.text(".story-step-pane")
    assert app.dash.story.active and app.dash.story.story_key == key
    assert app.state.preset_key == key  # the story's preset is what runs
    app.wait(lambda: app.state.result is not None
             and app.state.result.scenario == app.state.scenario, "the story's run", 60)
    classes = page.evaluate("() => Array.from(document.body.classList)")
    assert "presenter" in classes
    assert app.errors() == []


def test_a_link_to_no_story_says_so_as_text(page, app_server):
    dialogs: list[str] = []
    page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
    hostile = "<img src=x onerror=alert(1)>"
    app = open_app(page, app_server, query="?story=" + hostile.replace(" ", "%20"))
    app.wait(lambda: "There is no story" in app.text(".notice-alert"), "the notice", 30)
    assert hostile in app.text(".notice-alert")  # shown literally, not as an element
    assert not app.dash.story.active
    assert page.locator(".notice-alert img").count() == 0 and dialogs == []
    assert app.errors() == []
