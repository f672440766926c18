"""Entry point of ``panel serve app``: one dashboard per browser session."""

import panel as pn
from panel.io.resources import LOCAL_DIST

from app.components.dashboard import create_app
from app.render.text import as_html
from app.server.serving import gate


def _use_local_panel_dist(doc) -> None:
    """Name Panel's bundled stylesheets by this server's ``static/extensions/panel/`` route in
    the models of ``doc`` (call it before building the page).

    Panel learns that route (``dist_url``) only when it renders the page's HTML, which it does
    after the build, and patches the models built so far. A session that Bokeh builds for a
    websocket (the one made by the page's request expired first, as it does when the server is
    busy) never renders HTML, so its models keep cdn.holoviz.org URLs, which the page's
    Content-Security-Policy blocks and a closed network cannot reach (Panel issue #7073).
    Relative, as Panel's own: it resolves against the page's URL, behind a proxy prefix too.
    """
    variables = doc._template_variables
    if "dist_url" not in variables:
        rel = pn.state.rel_path
        variables["dist_url"] = f"{rel}/{LOCAL_DIST}" if rel else LOCAL_DIST


# Bokeh names a served script's module bokeh_app_<id>. That is the test `pn.state.served` makes,
# but through inspect.stack(), which resolves every loaded module's file: on the event loop, for
# every page.
if __name__.startswith("bokeh_app_"):
    # app_hooks.on_session_created decided whether this page is admitted
    refusal = gate.refusal(pn.state.curdoc.session_context.id)
    if refusal:
        pn.pane.HTML('<div class="refused"><h2>This page was not opened</h2>'
                     f'<p>{as_html(refusal)}</p></div>').servable(
            title="Adaptive consensus explorer: busy")
    else:
        _use_local_panel_dist(pn.state.curdoc)
        # The template adds its parts as ~26 document roots; Bokeh recomputes the document's
        # model graph after each one unless the model set is frozen. One recompute instead of
        # 26 takes ~0.6 s off every page load (benchmarks/RESULTS.md, section 3).
        with pn.state.curdoc.models.freeze():
            create_app().servable(title="Adaptive consensus explorer")
