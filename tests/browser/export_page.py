"""A page with the export buttons and four real figures, for tests/browser/test_export_browser.py.

``panel serve tests/browser/export_page.py``: the gains, errors and comparison figures of
``app.render.figures.TimeFigures`` filled from one small run, the network editor on the six-agent
graph, and a fifth figure, without a name, that is handed to the exporter but never shown.
Used as ``--setup`` too (then nothing is built, only the app's security headers installed,
so the page is served under the dashboard's Content-Security-Policy).
"""

import panel as pn

import engine
from app.components.editor.network_editor import NetworkEditor
from app.components.export_panel import ExportPanel
from app.render import plot_compare, plots
from app.render.figures import TimeFigures
from app.server.serving import install

install()  # the dashboard's headers (CSP) on every response, as under `panel serve app`

SCENARIO = engine.Scenario(protocol="undirected", adjacency=engine.presets.undirected_six(),
                           T=4.0, dt=1e-2, n_paths=20)


def _build():
    from bokeh.plotting import figure

    result = engine.simulate(SCENARIO)
    figs = TimeFigures()
    figs.set_time_axis(SCENARIO.T)
    figs.gain_mean.data = plots.gain_mean_lines(result)
    figs.gain_band.data = plots.gain_bands(result)
    figs.error_totals.data = plots.error_totals(result)
    figs.error_band.data = plots.error_bands(result)
    figs.comparison_lines.data = plot_compare.comparison_lines({SCENARIO.gamma: result})
    editor = NetworkEditor(weights=engine.presets.undirected_six(), directed=False)
    hidden = figure(title="Never shown", height=200)  # no name: the exporter names it
    hidden.line([0, 1], [0, 1])
    shown = [figs.gains, figs.errors, figs.comparison, editor.figure]
    export = ExportPanel(shown + [hidden])
    return pn.Column(export, figs.gains, figs.errors, figs.comparison, editor,
                     sizing_mode="stretch_width")


if pn.state.served:
    _build().servable(title="Export figures")
