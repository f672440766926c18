"""The export buttons in Chromium: `panel serve tests/browser/export_page.py` (three figures
of app.render.figures filled from a run, the network editor and one figure never shown), served
under the dashboard's Content-Security-Policy. A click downloads every shown figure: PNGs of the
figure's size on the page times the device pixel ratio, SVGs that parse as XML and hold the figure's
axis labels, one file each or one zip; the figure that is not on the page is named as skipped.
"""

from __future__ import annotations

import io
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import pytest
from _support import WS_OPEN, panel_serve
from PIL import Image

from app.render.figures import TimeFigures

PAGE = Path(__file__).with_name("export_page.py")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SVG = "{http://www.w3.org/2000/svg}"
#: figure name on the page -> file stem of its export
SHOWN = {"gains_figure": "consensus-gains", "errors_figure": "consensus-errors",
         "comparison_figure": "consensus-comparison", "network_figure": "consensus-network"}

#: [width, height] of each named figure's view on the page (CSS px) and devicePixelRatio.
JS_SIZES = """(names) => {
  const doc = Bokeh.documents[0];
  if (doc == null) { return [null, window.devicePixelRatio]; }
  const out = {};
  for (const name of names) {
    const view = Bokeh.index.find_one(doc.get_model_by_name(name));
    out[name] = view == null ? null : [view.bbox.width, view.bbox.height];
  }
  return [out, window.devicePixelRatio];
}"""
JS_STATUS = "() => Bokeh.documents[0].get_model_by_name('export_status').text"


@pytest.fixture(scope="module")
def served():
    # --setup runs the page module once before serving: it installs the app's security headers.
    # Bokeh's default unused-session lifetime: with a short one (500 ms) a page whose websocket
    # came later got a rebuilt session whose Panel stylesheets point at cdn.holoviz.org (seen
    # in 3 of 4 first pages), which the CSP blocks.
    with panel_serve(PAGE, "--setup", str(PAGE)) as port:
        yield f"http://127.0.0.1:{port}/{PAGE.stem}"


def open_page(page, url: str) -> tuple[dict, float, list[str]]:
    """Load the page under the CSP, wait until the figures are laid out; their sizes, the
    device pixel ratio and the console's errors (a list that keeps filling)."""
    console: list[str] = []
    errors: list[str] = []
    page.on("console", lambda m: (console.append(m.text),
                                  m.type == "error" and errors.append(m.text)))
    page.on("dialog", lambda d: (errors.append(f"dialog: {d.message}"), d.dismiss()))
    response = page.goto(url, timeout=120_000)
    assert "script-src 'self'" in response.headers.get("content-security-policy", "")
    deadline = time.monotonic() + 120
    while not any(WS_OPEN in text for text in console):
        assert time.monotonic() < deadline, f"the websocket never opened: {console[-5:]}"
        page.wait_for_timeout(50)
    while True:
        sizes, ratio = page.evaluate(JS_SIZES, list(SHOWN))
        if sizes and all(s is not None and s[0] > 100 and s[1] > 100 for s in sizes.values()):
            return sizes, ratio, errors
        assert time.monotonic() < deadline, f"the figures were never laid out: {sizes}"
        page.wait_for_timeout(100)


def axis_labels() -> dict[str, list[str]]:
    """The axis labels each figure is built with (the network figure draws no axes)."""
    figs = TimeFigures()
    out = {}
    for name, fig in (("gains_figure", figs.gains), ("errors_figure", figs.errors),
                      ("comparison_figure", figs.comparison)):
        out[name] = [fig.xaxis[0].axis_label, fig.yaxis[0].axis_label]
    out["network_figure"] = [str(k) for k in range(6)]  # its agents' labels
    return out


def check_png(data: bytes, size_css: list[float], ratio: float) -> Image.Image:
    assert data[:8] == PNG_SIGNATURE
    image = Image.open(io.BytesIO(data))
    image.load()
    assert image.size == (round(size_css[0] * ratio), round(size_css[1] * ratio))
    colours = image.convert("RGB").getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 20  # drawn, not a blank canvas
    return image


def check_svg(data: bytes, size_css: list[float], labels: list[str]) -> None:
    root = ET.fromstring(data)
    assert root.tag == f"{SVG}svg"
    assert (float(root.get("width")), float(root.get("height"))) == tuple(size_css)
    texts = {"".join(e.itertext()) for e in root.iter(f"{SVG}text")}
    missing = [label for label in labels if label not in texts]
    assert not missing, (missing, sorted(texts))


def test_png_one_file_per_figure(page, served, artifacts):
    sizes, ratio, errors = open_page(page, served)
    page.locator(".export-zip input").uncheck()
    downloads = []
    page.on("download", downloads.append)
    with page.expect_download(timeout=30_000) as first:
        page.locator(".export-png button").click()
    assert first.value.suggested_filename == "consensus-gains.png"
    deadline = time.monotonic() + 30
    while len(downloads) < len(SHOWN):
        assert time.monotonic() < deadline, [d.suggested_filename for d in downloads]
        page.wait_for_timeout(100)
    page.wait_for_timeout(500)  # nothing more comes: the hidden figure is skipped
    assert [d.suggested_filename for d in downloads] == [f"{s}.png" for s in SHOWN.values()]
    for download, (name, stem) in zip(downloads, SHOWN.items(), strict=True):
        data = Path(download.path()).read_bytes()
        check_png(data, sizes[name], ratio)
        (artifacts / f"export-{stem}.png").write_bytes(data)
    status = page.evaluate(JS_STATUS)
    assert status.startswith("Saved 4 figures as PNG: consensus-gains.png, "), status
    assert status.endswith("Not on screen, so not exported: consensus-never-shown.png."), status
    assert page.locator(".export-png button").is_enabled()
    assert errors == []


def test_svg_in_one_zip_holds_the_axis_labels(page, served, artifacts):
    sizes, _ratio, errors = open_page(page, served)
    assert page.locator(".export-zip input").is_checked()  # one zip by default
    with page.expect_download(timeout=30_000) as info:
        page.locator(".export-svg button").click()
    download = info.value
    assert download.suggested_filename == "consensus-figures-svg.zip"
    data = Path(download.path()).read_bytes()
    (artifacts / "export-figures-svg.zip").write_bytes(data)
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        assert archive.testzip() is None  # every entry's CRC matches
        assert archive.namelist() == [f"{s}.svg" for s in SHOWN.values()]
        labels = axis_labels()
        for name, stem in SHOWN.items():
            check_svg(archive.read(f"{stem}.svg"), sizes[name], labels[name])
    status = page.evaluate(JS_STATUS)
    assert status == ("Saved 4 figures as SVG in consensus-figures-svg.zip. Not on screen, "
                      "so not exported: consensus-never-shown.svg."), status
    assert errors == []


def test_png_zip_at_twice_the_pixel_density(browser, served):
    context = browser.new_context(viewport={"width": 1200, "height": 1000},
                                  device_scale_factor=2, accept_downloads=True)
    try:
        page = context.new_page()
        sizes, ratio, errors = open_page(page, served)
        assert ratio == 2
        with page.expect_download(timeout=30_000) as info:
            page.locator(".export-png button").click()
        with zipfile.ZipFile(Path(info.value.path())) as archive:
            assert archive.testzip() is None
            for name, stem in SHOWN.items():
                check_png(archive.read(f"{stem}.png"), sizes[name], ratio)
        assert errors == []
    finally:
        context.close()


def test_the_dashboard_exports_every_figure_and_the_graph(page, app_server):
    """In the real page: one click, one zip, a decodable PNG per figure (graph included)."""
    from test_dashboard import open_app

    from app.components.presenter import presenter_figures

    page.set_viewport_size({"width": 1600, "height": 1000})
    app = open_app(page, app_server)
    dash = app.dash
    wanted = {fig.name for fig in presenter_figures(dash.figs, [dash.graph.editor.figure])}
    with page.expect_download(timeout=60_000) as download:
        page.locator(".export-png button").click()
    assert download.value.suggested_filename.endswith(".zip")
    with zipfile.ZipFile(io.BytesIO(Path(download.value.path()).read_bytes())) as z:
        assert z.testzip() is None  # every stored CRC matches
        names = z.namelist()
        images = {n: Image.open(io.BytesIO(z.read(n))) for n in names}
    assert len(names) == len(wanted) and all(n.endswith(".png") for n in names), names
    assert any("graph" in n or "network" in n for n in names), names
    for name, img in images.items():
        assert img.format == "PNG" and min(img.size) > 50, (name, img.size)
        low, high = img.convert("L").getextrema()
        assert high - low > 50, name  # drawn, not blank
    assert app.errors() == []
