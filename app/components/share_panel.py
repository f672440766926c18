"""Share & export: the link to this view (absolute, with a copy button), browser history,
scenario JSON and results CSV downloads, and opening a scenario file.

The link encodes everything the page shows that the scenario does not (node positions, the γ
list). It is rewritten once per *settled* change (``state.revision``), never per drag event,
and each settled change is one browser-history entry: Back and Forward restore the scenario
of that entry (:class:`~app.components.history.HistoryBridge` reports them).
"""

from __future__ import annotations

import io
import logging

import panel as pn
import param

import engine
from app.components.history import HistoryBridge
from app.components.js import read_js
from app.components.widgets import alert, callback, html_pane, set_alert
from app.server.serving import LIMITS
from app.server.sharing import QUERY_KEY, ShareError, decode_view, encode_view
from app.state.jobs import check_loadable, describe_error
from app.state.state import ExplorerState

log = logging.getLogger(__name__)

__all__ = ["SharePanel", "decode_link"]

#: The link is rewritten this long after the last settled change (s): typing in a box or
#: pressing an arrow key repeatedly makes one history entry, not one per key.
URL_DELAY = 0.4

COPY_JS = read_js("copy_link.js")


def decode_link(value: str):
    """``(scenario, positions, γ list)`` of a ``?s=`` token; raises ``ShareError`` or
    ``EngineError`` (with a plain message) when it cannot be opened here."""
    scenario, positions, gammas = decode_view(value)
    check_loadable(scenario)
    return scenario, positions, gammas


class SharePanel(pn.viewable.Viewer):
    """The share card, and the URL of the page kept in step with the state."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, *, served: bool = False, **params):
        super().__init__(state=state, **params)
        self.served = served
        self.link_box = pn.widgets.TextInput(label="Link to this view", value="",
                                             sizing_mode="stretch_width",
                                             css_classes=["share-link"])
        self.copy_button = pn.widgets.Button(label="Copy link", width=100,
                                             css_classes=["copy-link"])
        self.copy_button.js_on_click(args={"box": self.link_box, "button": self.copy_button},
                                     code=COPY_JS)
        self.download_scenario = pn.widgets.FileDownload(
            callback=self._scenario_file, filename="scenario.json", label="Scenario JSON",
            sizing_mode="stretch_width", css_classes=["download-scenario"])
        self.download_csv = pn.widgets.FileDownload(
            callback=self._results_file, filename="results.csv", label="Results CSV",
            sizing_mode="stretch_width", css_classes=["download-csv"])
        # chunked upload with a size cap checked in the browser (and again on the server):
        # a plain FileInput sends the file in one websocket message, and one over Bokeh's
        # message limit closes the connection without a word
        self.upload = pn.widgets.FileDropper(
            accepted_filetypes=[".json", "application/json"], multiple=False,
            max_file_size=f"{int(LIMITS.upload_mb * 1000)}KB", chunk_size=1_000_000,
            sizing_mode="stretch_width", css_classes=["upload-scenario"])
        self._uploaded: dict = {}
        self.upload.param.watch(self._on_upload, "value")
        # FilePond (the drop zone's library) runs a frame loop from its load: the page parks it
        # (js/paint_patch.js) until the drop zone is asked for, and the zone is added then
        self.open_upload = pn.widgets.Button(name="Open a scenario file…", button_type="light",
                                             sizing_mode="stretch_width",
                                             css_classes=["open-upload"])
        self.open_upload.on_click(self._show_upload)
        self.open_upload.js_on_click(code="const f = window.__consensusFilePond;"
                                          " if (f) { f.resume(); }")
        self.upload_slot = pn.Column(self.open_upload, sizing_mode="stretch_width",
                                     margin=0)
        self.upload_error = alert("danger", "upload-error")
        self.history = HistoryBridge()
        self.history.param.watch(self._on_history, ["popped"])
        self._base_url = "/app"
        self._token: str | None = None
        self._url_timer = None
        state.param.watch(self._on_settled, ["revision", "positions", "compare_gammas"])
        state.param.watch(self._on_upload_error, ["upload_error"])
        self._write_link(push=False)  # the page's own entry: replaced, not a new one

    def __panel__(self):
        return pn.Card(
            pn.Row(self.link_box, self.copy_button, sizing_mode="stretch_width"),
            pn.Row(self.download_scenario, self.download_csv, sizing_mode="stretch_width"),
            self.upload_slot, self.upload_error, self.history,
            title="Share & export", collapsed=False, sizing_mode="stretch_width",
            css_classes=["share-card"])

    # ---------------------------------------------------------------- the link
    def view_token(self) -> str | None:
        s = self.state
        if not s.runnable:
            return None
        return encode_view(s.scenario, positions=s.positions, compare_gammas=s.compare_gammas)

    def on_load(self) -> None:
        """The page is up: learn its absolute address and record the first history entry."""
        loc = pn.state.location
        if loc is not None and loc.href:
            self._base_url = loc.href.split("?")[0]
        if self._token is not None:
            self.link_box.value = f"{self._base_url}?{QUERY_KEY}={self._token}"

    @callback
    def _on_settled(self, *events) -> None:
        doc = pn.state.curdoc if self.served else None
        if doc is None or doc.session_context is None:
            self._write_link()
            return
        if self._url_timer is not None:
            try:
                doc.remove_timeout_callback(self._url_timer)
            except ValueError:  # already ran
                pass
        self._url_timer = doc.add_timeout_callback(self._timed_write, int(URL_DELAY * 1000))

    @callback
    def _timed_write(self) -> None:
        self._url_timer = None
        self._write_link()

    def _write_link(self, push: bool = True) -> None:
        token = self.view_token()
        if token is None or token == self._token:
            return
        self._token = token
        url = f"{self._base_url}?{QUERY_KEY}={token}"
        self.link_box.value = url
        self.history.record(f"?{QUERY_KEY}={token}", push=push)

    @callback
    def _on_history(self, event) -> None:
        """Back/Forward: restore the scenario of that history entry."""
        query = self.history.popped_query
        token = query.split(f"{QUERY_KEY}=", 1)[1].split("&")[0] if f"{QUERY_KEY}=" in query \
            else None
        if token is None or token == self._token:
            return
        try:
            scenario, positions, gammas = decode_link(token)
        except (ShareError, engine.EngineError) as exc:
            reason = describe_error(exc)[1] if isinstance(exc, engine.EngineError) else str(exc)
            self.state.notice = f"That history entry could not be restored: {reason}"
            return
        self._token = token  # restoring it must not push it again
        self.link_box.value = f"{self._base_url}?{QUERY_KEY}={token}"
        self.state.load_scenario(scenario, positions=positions, compare_gammas=gammas,
                                 title=self.state.preset_title,
                                 description=self.state.preset_text, key=self.state.preset_key)
        self.state.notice = "Scenario restored from the browser history."

    # ---------------------------------------------------------------- files
    def _scenario_file(self):
        return io.StringIO(self.state.scenario.to_json(indent=2))

    def _results_file(self):
        res = self.state.result
        if res is None or not self.state.result_is_current:
            return io.StringIO("# no result of the current inputs yet\n")
        return io.StringIO(res.to_csv())

    @callback
    def _on_upload(self, event) -> None:
        # the drop zone changes its value dict in place (earlier files stay in it, a removed
        # file triggers too): load what arrived since the last call
        files = event.new or {}
        fresh = [v for k, v in files.items() if self._uploaded.get(k) is not v]
        self._uploaded = dict(files)
        if fresh:
            self.state.load_json(fresh[-1])

    @callback
    def _show_upload(self, event=None) -> None:
        """The drop zone, in place of the button that asks for it."""
        self.upload_slot.objects = [
            html_pane("<small>Drop a scenario .json file here, or browse:</small>",
                      margin=(4, 10, 0, 10)),
            self.upload]

    @callback
    def _on_upload_error(self, *events) -> None:
        set_alert(self.upload_error, self.state.upload_error)
