"""Entry point of ``panel serve app``: one dashboard per browser session."""

import panel as pn

from app.components.dashboard import create_app
from app.render.text import as_html
from app.server.resources import use_local_panel_dist
from app.server.serving import gate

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
        use_local_panel_dist(pn.state.curdoc)
        # The template adds its parts as ~26 document roots; Bokeh recomputes the document's
        # model graph after each one unless the model set is frozen. One recompute instead of
        # 26 takes ~0.6 s off every page load (benchmarks/RESULTS.md, section 3).
        with pn.state.curdoc.models.freeze():
            create_app().servable(title="Adaptive consensus explorer")
