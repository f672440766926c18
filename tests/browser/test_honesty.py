"""The page shows only the current inputs, says what it does, and shares what it shows.

One browser test per defect of the redesign issue (#8): each drives the page as a user would
and reads what the page shows (status line, alerts, theorem headline, link box, clipboard).
"""

from __future__ import annotations

import pytest
from _support import upload_input
from test_dashboard import open_app

pytestmark = pytest.mark.browser


def _status(app) -> str:
    return app.text(".run-status")


def test_no_sare_solution_is_never_shown_as_done(page, app_server):
    app = open_app(page, app_server)
    page.locator(".preset-noise_too_strong button").click()
    app.wait(lambda: app.state.preset_key == "noise_too_strong", "the preset", 20)
    app.wait(lambda: "not mean-square stabilizable" in _status(app), "the failure said", 30)
    assert not _status(app).startswith("Done")
    # the old curves are marked (the banner is judged once the server callback is over)
    app.wait(lambda: page.locator(".stale-results").is_visible(), "the stale-results banner",
             10)
    note = app.text(".no-theorem-alert")
    assert "nothing is simulated" in note and "still runs" not in note
    app.shot("no_sare_solution")
    assert app.errors() == []


def test_an_edited_preset_is_marked(page, app_server):
    app = open_app(page, app_server)
    assert "edited" not in app.text(".preset-info")
    handle = page.locator(".slider-mu .noUi-handle")
    handle.focus()
    handle.press("ArrowRight")
    app.wait(lambda: "edited" in app.text(".preset-info"), "the preset marked edited", 10)
    handle.press("ArrowLeft")  # back to the preset's value
    app.wait(lambda: "edited" not in app.text(".preset-info"), "the mark gone", 10)
    app.wait_idle()


def test_a_number_out_of_range_is_explained_by_its_field(page, app_server):
    app = open_app(page, app_server)
    page.locator(".advanced-card .card-header").click()
    box = page.locator(".input-dt input")
    box.fill("0")
    box.press("Enter")
    app.wait(lambda: page.locator(".field-error-dt").is_visible(), "the dt message", 10)
    text = app.text(".field-error-dt")
    assert "must be > 0" in text and "time step" in text
    assert box.input_value() == "0"  # kept, not snapped back
    app.wait(lambda: _status(app).startswith("Not run"), "the status 'Not run'", 10)
    box.fill("0.001")
    box.press("Enter")
    app.wait(lambda: not page.locator(".field-error-dt").is_visible(), "the message gone", 10)
    app.wait_idle()
    assert app.errors() == []


def test_an_empty_upload_replaces_the_previous_error(page, app_server, tmp_path):
    app = open_app(page, app_server)
    bad, empty = tmp_path / "bad.json", tmp_path / "empty.json"
    bad.write_text("{not json")
    empty.write_text("")
    upload = upload_input(page)
    upload.set_input_files(str(bad))
    app.wait(lambda: "not a valid scenario" in app.text(".upload-error"), "the upload error", 20)
    upload.set_input_files(str(empty))
    app.wait(lambda: "empty" in app.text(".upload-error"), "the empty-file message", 20)
    assert "not a valid" not in app.text(".upload-error")


def test_an_undirected_graph_offers_its_protocol_in_one_click(page, app_server):
    app = open_app(page, app_server)
    page.locator(".graph-preset select").select_option("ring")
    page.locator(".graph-apply button").click()
    app.wait(lambda: app.state.graph is not None and not app.state.graph.directed,
             "the ring on the server", 20)
    button = page.locator(".protocol-advice-button button")
    button.wait_for(state="visible", timeout=10_000)
    assert "Theorems 3.1" in app.text(".protocol-advice")
    button.click()
    app.wait(lambda: app.state.scenario.protocol == "undirected", "the undirected protocol", 10)
    app.wait(lambda: app.headline().startswith("Applies: Theorem 3."), "Theorem 3.x", 20)
    app.wait_idle()
    assert app.errors() == []


def test_the_link_is_absolute_and_copies(page, app_server, context):
    context.grant_permissions(["clipboard-read", "clipboard-write"])
    app = open_app(page, app_server)
    link = page.locator(".share-link input")
    app.wait(lambda: link.input_value().startswith("http://127.0.0.1:"), "an absolute link", 20)
    page.locator(".copy-link button").click()
    app.wait(lambda: page.evaluate("() => navigator.clipboard.readText()") ==
             link.input_value(), "the link on the clipboard", 10)


def test_back_and_forward_restore_earlier_scenarios(page, app_server):
    app = open_app(page, app_server)
    handle = page.locator(".slider-gamma .noUi-handle")
    handle.focus()
    handle.press("ArrowRight")  # γ 0 -> 0.05: one settled change, one history entry
    app.wait(lambda: app.state.scenario.gamma == 0.05, "γ = 0.05", 10)
    app.wait(lambda: app.dash.view_token() in page.url, "the URL of γ = 0.05", 10)
    handle.press("ArrowRight")
    app.wait(lambda: app.state.scenario.gamma == 0.1, "γ = 0.1", 10)
    app.wait(lambda: app.dash.view_token() in page.url, "the URL of γ = 0.1", 10)
    page.go_back()
    app.wait(lambda: app.state.scenario.gamma == 0.05, "Back to γ = 0.05", 10)
    app.wait(lambda: page.locator(".slider-gamma .noUi-handle").get_attribute(
        "aria-valuetext") in ("0.05", "0.050"), "the slider back", 10)
    page.go_forward()
    app.wait(lambda: app.state.scenario.gamma == 0.1, "Forward to γ = 0.1", 10)
    app.wait_idle()
    assert app.errors() == []


def test_dragged_node_positions_travel_in_the_link(page, app_server, context):
    app = open_app(page, app_server)
    editor = app.dash.editor
    before = [list(p) for p in editor.positions]
    app.set_mode("move")
    from _support import JS_NODE_XY
    page.evaluate("() => Bokeh.index.find_one(Bokeh.documents[0].get_model_by_name("
                  "'network_figure')).el.scrollIntoView({block: 'center'})")
    page.wait_for_timeout(200)
    x, y = page.evaluate(JS_NODE_XY, 0)
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 40, y + 30, steps=8)
    page.mouse.up()
    app.wait(lambda: app.state.positions is not None and
             abs(app.state.positions[0][0] - before[0][0]) > 1e-3, "the new position", 10)
    moved = [list(p) for p in app.state.positions]
    app.wait(lambda: app.dash.view_token() in page.url, "the URL with it", 10)
    second = context.new_page()
    other = open_app(second, app_server, query="?" + page.url.split("?", 1)[1])
    got = other.dash.editor.positions
    assert all(abs(a - b) < 2e-3 for p, q in zip(got, moved, strict=True)
               for a, b in zip(p, q, strict=True))


def test_the_plots_follow_a_continuous_drag(page, app_server):
    """While the γ thumb is dragged the plots show values under the thumb, not only the one it
    is released at (the rate per second is measured in `make bench`, never asserted here)."""
    from _latency import drag, open_probe

    app = open_app(page, app_server)
    handle = open_probe(page, None, ".slider-gamma .noUi-handle", "gain_mean", "run_info",
                        "gamma")
    out = drag(page, handle, "gain_mean", seconds=3.0)
    assert out["thumb_distinct"] >= 5, out  # the thumb really moved through values
    assert out["distinct"] >= 2, out  # plotted during the drag, not only after release
    thumb = set(out["thumb_values"])
    assert all(any(abs(v - t) < 1e-9 for t in thumb) for v in out["plotted_values"]), out
    assert out["final_match"], out  # it ends on the value the thumb rests at
    app.wait(lambda: app.state.scenario.gamma == float(
        page.locator(".slider-gamma .noUi-handle").get_attribute("aria-valuetext")),
        "the state at the thumb's value", 10)
    app.wait_idle()
    assert app.errors() == []
