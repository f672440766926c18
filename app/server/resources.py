"""Where the app's stylesheets, JSON presets and stories are read from: one path, ``ASSETS``;
and where a page finds Panel's own stylesheets: :func:`use_local_panel_dist`.

A checkout (editable install or ``PYTHONPATH=.``) keeps them in the top-level ``assets/``
folder; a wheel carries that folder as the package ``app._assets`` (pyproject.toml maps it).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ASSETS", "use_local_panel_dist"]


def _assets_dir() -> Path:
    package = Path(__file__).resolve().parents[1]  # app/, this module is app/server/resources.py
    for candidate in (package / "_assets", package.parent / "assets"):
        if candidate.is_dir():
            return candidate
    # Neither: the readers log the missing file and carry on without it.
    return package.parent / "assets"


ASSETS = _assets_dir()


def use_local_panel_dist(doc) -> None:
    """Name Panel's bundled stylesheets by this server's ``static/extensions/panel/`` route in
    the models of ``doc`` (call it before building the page).

    Panel learns that route (``dist_url``) only when it renders the page's HTML, which it does
    after the build, and patches the models built so far. A session that Bokeh builds for a
    websocket (the one made by the page's request expired first, as it does when the server is
    busy) never renders HTML, so its models keep cdn.holoviz.org URLs, which the page's
    Content-Security-Policy blocks and a closed network cannot reach (Panel issue #7073).
    Relative, as Panel's own: it resolves against the page's URL, behind a proxy prefix too.
    """
    from panel.io.resources import LOCAL_DIST
    from panel.io.state import state

    variables = doc._template_variables
    if "dist_url" not in variables:
        variables["dist_url"] = f"{state.rel_path}/{LOCAL_DIST}" if state.rel_path else LOCAL_DIST
