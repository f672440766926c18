"""Entry point of ``panel serve app``: one dashboard per browser session."""

import panel as pn

from app.dashboard import create_app

if pn.state.served:
    create_app().servable(title="Adaptive consensus explorer")
