"""A page with only the Sweep tab, for tests/browser/test_sweep_tab_browser.py.

``panel serve tests/browser/sweep_page.py``: the tab on a small base scenario (metric shown:
E|ϑ(T)|²/E|ϑ(0)|²) and, below it, a pane that shows the scenario the last click loaded.
"""

import panel as pn
from panel.io.state import set_curdoc

import engine
from app.components.sweep_tab import SweepTab
from app.render.text import as_markdown

BASE = engine.Scenario(protocol="undirected", adjacency=engine.presets.undirected_six(),
                       T=4.0, dt=1e-3, n_paths=300)


def _schedule(doc):
    def schedule(fn):
        def callback():
            with set_curdoc(doc), pn.io.hold(doc):
                fn()
        doc.add_next_tick_callback(callback)
    return schedule


if pn.state.served:
    loaded = pn.pane.Markdown("nothing loaded", css_classes=["loaded"])

    def on_load(scenario: engine.Scenario) -> None:
        loaded.object = as_markdown(f"gamma={scenario.gamma!r} noise_scale="
                                    f"{scenario.noise_scale!r} seed={scenario.seed}")

    tab = SweepTab(BASE, on_load=on_load, schedule=_schedule(pn.state.curdoc),
                   metric="ms_ratio")
    pn.state.on_session_destroyed(lambda _context: tab.close())
    pn.Column(tab, loaded, sizing_mode="stretch_width").servable(title="Sweep tab")
