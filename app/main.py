"""Entry point of ``panel serve app``: one dashboard per browser session."""

import panel as pn

from app.components.page import build_page, is_built

# Bokeh names a served script's module bokeh_app_<id>. That is the test `pn.state.served` makes,
# but through inspect.stack(), which resolves every loaded module's file: on the event loop, for
# every page.
if __name__.startswith("bokeh_app_"):
    doc = pn.state.curdoc
    if not is_built(doc):  # app_hooks' PrebuildHandler built it off the loop unless it failed
        build_page(doc)
