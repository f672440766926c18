"""Which theorem of the paper covers the current inputs (and, if none, why)."""

from __future__ import annotations

import panel as pn
import param

from app.components.controls import FIELD_LABELS
from app.components.widgets import alert, callback, html_pane, set_alert
from app.render import views
from app.render.text import as_html
from app.state.state import ExplorerState

__all__ = ["TheoremPanel"]


class TheoremPanel(pn.viewable.Viewer):
    """The theorem read-out; it always judges the current inputs or names the invalid one."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, **params):
        super().__init__(state=state, **params)
        self.theorem_pane = html_pane("", css_classes=["theorem-panel"],
                                      sizing_mode="stretch_width", margin=(0, 10))
        self.no_theorem_alert = alert("warning", "no-theorem-alert")
        state.param.watch(self._draw, ["report", "theorem_error", "errors"])
        self._draw()

    def __panel__(self):
        return pn.Card(self.no_theorem_alert, self.theorem_pane, title="Which theorem applies?",
                       sizing_mode="stretch_width", css_classes=["theorem-card"],
                       collapsible=False, styles={"flex": "1 1 360px"}, min_width=320)

    @callback
    def _draw(self, *events) -> None:
        s = self.state
        if s.errors:
            names = ", ".join(FIELD_LABELS.get(k, k) for k in sorted(s.errors))
            text = (f'<div class="theorem-headline bad">No verdict: the input {as_html(names)} '
                    "is not valid, so there is no scenario to judge. Fix it (the message is by "
                    "the field) and the verdict follows.</div>")
            alert_text = ""
        else:
            report = s.report
            text = views.theorem_html(report, gamma=s.scenario.gamma)
            alert_text = ""
            if report is not None and not report.applicable:
                why = ("the SARE has no positive definite solution, so the protocol's gains "
                       "cannot be designed and nothing is simulated" if not report.sare_ok else
                       "some hypothesis fails (see the ✗ below); the simulation still runs, "
                       "but consensus is not guaranteed")
                alert_text = f"No theorem of the paper covers this scenario: {why}."
            elif report is None and s.theorem_error:
                alert_text = s.theorem_error
        if self.theorem_pane.object != text:
            self.theorem_pane.object = text
        set_alert(self.no_theorem_alert, alert_text)
