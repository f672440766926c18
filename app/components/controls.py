"""The sidebar: presets, the protocol sliders and the advanced inputs, bound to the state.

Each input is bound to one Scenario field through one table (``NUMBERS``, ``CHOICES``,
``MATRICES``): its change calls ``state.set(field=value)`` (sliders ``state.drag`` while the
thumb moves and ``state.settle`` when it rests); a new scenario (preset, link, upload) moves
the inputs that differ from it. Setting a field to the value it has is a no-op in the state,
so there is nothing to suppress. A refused value stays in its box with the engine's message
(which gives the allowed range) right under it.
"""

from __future__ import annotations

import functools

import numpy as np
import panel as pn
import param

import engine
from app.components.widgets import alert, callback, html_pane, set_alert
from app.render.text import as_html
from app.render.textmatrix import MatrixTextError, format_matrix, parse_matrix
from app.state.presets import load_presets
from app.state.state import SLIDER_FIELDS, ExplorerState

__all__ = ["FIELD_LABELS", "Controls"]

#: Slider ranges (start, end, step); a loaded value outside widens the range.
SLIDER_RANGES = {
    "noise_scale": (0.0, 3.0, 0.05),
    "gamma": (0.0, 3.0, 0.05),
    "mu": (1.0, 5.0, 0.1),
    "k1": (0.1, 5.0, 0.1),
    "k2": (0.1, 5.0, 0.1),
}
SLIDER_LABELS = {"noise_scale": "Noise intensity (× C)", "gamma": "γ", "mu": "μ", "k1": "k₁",
                 "k2": "k₂"}
FIELD_LABELS = {
    "A": "A", "B": "B", "C": "C", "adjacency": "graph", "c0": "c(0)", "x0": "x(0)",
    "T": "T", "dt": "dt", "n_paths": "paths", "seed": "seed", "scheme": "scheme",
    "protocol": "protocol", "noise": "noise model", "noise_scale": "noise intensity",
    "gamma": "γ", "mu": "μ", "k1": "k₁", "k2": "k₂", "record_every": "record every",
    "K": "K", "Gamma": "Γ", "P": "P", "x0_range": "x(0) range", "n_sample_paths": "sample paths",
}
#: What each number is, said beside the engine's message when it is refused.
FIELD_WHY = {
    "c0": "the agents' initial adaptive gains c_i(0)",
    "T": "the simulated horizon",
    "dt": "the integrator's time step (T/dt steps)",
    "n_paths": "the number of Monte Carlo sample paths",
    "seed": "the seed of the random streams",
    "x0_range": "the interval each initial state is drawn from",
    "x0": "the agents' initial states",
}
#: Number boxes: field -> (widget class, label, extra widget arguments).
NUMBERS = {
    "c0": (pn.widgets.FloatInput, "c(0)", {"step": 0.1}),
    "T": (pn.widgets.FloatInput, "T (horizon)", {"step": 1.0}),
    "dt": (pn.widgets.FloatInput, "dt", {"step": 1e-4, "format": "0.[000000]"}),
    "n_paths": (pn.widgets.IntInput, "Paths", {"step": 10}),
    "seed": (pn.widgets.IntInput, "Seed", {}),
}
CHOICES = {
    "protocol": ("Protocol", list(engine.PROTOCOLS)),
    "scheme": ("Scheme", list(engine.SCHEMES)),
    "noise": ("Noise model", ["common", "independent"]),
}
MATRICES = {"A": "A (n×n): rows split by ';'", "B": "B (n×m)", "C": "C (n×n), noise diffusion"}
#: The initial states as text: x(0) (empty: drawn from the range with the seed) and its range.
STARTS = {"x0": "x(0) (N×n: one row per agent; empty: drawn from the range)",
          "x0_range": "x(0) range: low, high (each entry uniform)"}


def format_range(lo_hi) -> str:
    return f"{float(lo_hi[0]):g}, {float(lo_hi[1]):g}"


def parse_range(text: str) -> tuple[float, float]:
    """``"low, high"`` (a comma, a space or both between them) as two floats; ValueError."""
    parts = [p for p in str(text).replace(",", " ").split() if p]
    try:
        if len(parts) == 2:
            return float(parts[0]), float(parts[1])
    except ValueError:
        pass
    raise ValueError("must be two numbers, low and high, e.g. '-2, 2'")


#: Presets where a larger γ speeds the fall of E|ϑ|² (gains that start too low), and where it
#: slows it (gains that start near 1); tests/app/test_gamma_caption.py checks both on the engine.
GAMMA_SPEEDS = ("gamma_speeds_adaptation",)
GAMMA_SLOWS = ("network_matters", "consensus_not_stability", "effect_of_mu")


def gamma_caption(presets) -> str:
    """What γ does, said honestly: where it speeds the decay, where it slows it, and why."""
    def names(keys):
        return ", ".join(f"<i>{as_html(presets[k].label.removeprefix('Teaching: '))}</i>"
                         for k in keys if k in presets)
    return ("<details><summary><small>What γ does: it can slow the decay too</small></summary>"
            "<small>γ makes the gains grow faster (ċ<sub>i</sub> = e<sup>γt</sup> "
            "ξ<sub>i</sub><sup>T</sup>Γξ<sub>i</sub>). That speeds the decay of E|ϑ|² where the "
            f"gains start too low ({names(GAMMA_SPEEDS)}). Where they start near 1 "
            f"({names(GAMMA_SLOWS)}) a larger γ slows it: the gains keep growing, and strong "
            "coupling over-damps the oscillators' slowest relative motion. Theorem 3.2 "
            "guarantees the rate δ = 1/λ<sub>max</sub>(P) for the undirected protocol only "
            "with 1/λ<sub>max</sub>(P) ≤ γ &lt; 3/(2λ<sub>max</sub>(P)) (the window is under "
            "<i>Which theorem applies?</i>): a floor for the rate, not a speed-up.</small>"
            "</details>")


def field_value(scenario: engine.Scenario, name: str):
    """What an input shows of ``scenario``: c(0) as one number (the mean of a vector)."""
    if name == "c0":
        return float(np.mean(scenario.c0))
    if name == "x0":
        return "" if scenario.x0 is None else format_matrix(scenario.x0)
    if name == "x0_range":
        return format_range(scenario.x0_range)
    value = getattr(scenario, name)
    return int(value) if name in ("n_paths", "seed") else value


class Controls(pn.viewable.Viewer):
    """Presets, sliders and advanced inputs of one session."""

    state = param.ClassSelector(class_=ExplorerState)

    def __init__(self, state: ExplorerState, presets: dict | None = None, **params):
        super().__init__(state=state, **params)
        self.presets = presets if presets is not None else load_presets()
        sc = state.scenario
        self.preset_buttons = []
        for key, preset in self.presets.items():
            b = pn.widgets.Button(label=preset.label, description=preset.explanation,
                                  color="primary" if key.startswith("paper") else "default",
                                  sizing_mode="stretch_width", css_classes=[f"preset-{key}"],
                                  margin=(3, 5))
            b.on_click(functools.partial(self._on_preset, key))
            self.preset_buttons.append(b)
        self.preset_info = html_pane("", css_classes=["preset-info"],
                                     sizing_mode="stretch_width", margin=(0, 10))
        self.sliders: dict[str, pn.widgets.FloatSlider] = {}
        for name in SLIDER_FIELDS:
            start, end, step = SLIDER_RANGES[name]
            value = float(getattr(sc, name))
            w = pn.widgets.FloatSlider(
                label=SLIDER_LABELS[name], start=min(start, value), end=max(end, value),
                step=step, value=value, sizing_mode="stretch_width",
                css_classes=[f"slider-{name}"], format="0[.]00")
            w.param.watch(functools.partial(self._on_drag, name), "value")
            w.param.watch(functools.partial(self._on_rest, name), "value_throttled")
            self.sliders[name] = w
        self.live_note = html_pane("", css_classes=["live-note"], margin=(0, 10))
        self.gamma_help = html_pane(gamma_caption(self.presets), css_classes=["gamma-help"],
                                    sizing_mode="stretch_width", margin=(0, 10))
        self.inputs: dict[str, pn.widgets.Widget] = {}
        self.field_errors: dict[str, pn.pane.Alert] = {}
        for name, (cls, label, extra) in NUMBERS.items():
            self.inputs[name] = cls(label=label, value=field_value(sc, name),
                                    css_classes=[f"input-{name}"], sizing_mode="stretch_width",
                                    **extra)
        for name, (label, options) in CHOICES.items():
            self.inputs[name] = pn.widgets.Select(label=label, options=options,
                                                  value=getattr(sc, name),
                                                  css_classes=[f"input-{name}"],
                                                  sizing_mode="stretch_width")
        #: the matrix each box was last found to show: a slider move parses no box
        self._shown_matrix: dict[str, np.ndarray] = {}
        for name, label in MATRICES.items():
            self.inputs[name] = pn.widgets.TextInput(label=label,
                                                     value=format_matrix(getattr(sc, name)),
                                                     css_classes=[f"matrix-{name}"],
                                                     sizing_mode="stretch_width")
            self._shown_matrix[name] = getattr(sc, name)
        for name, label in STARTS.items():
            self.inputs[name] = pn.widgets.TextInput(label=label, value=field_value(sc, name),
                                                     css_classes=[f"input-{name}"],
                                                     sizing_mode="stretch_width")
        for name, w in self.inputs.items():
            w.param.watch(functools.partial(self._on_input, name), "value")
            css = f"matrix-error-{name}" if name in MATRICES else f"field-error-{name}"
            self.field_errors[name] = alert("danger", css)
        self.protocol_help = html_pane("", css_classes=["protocol-help"], margin=(0, 10))
        state.param.watch(self._on_scenario, ["scenario"])
        state.param.watch(self._on_errors, ["errors"])
        state.param.watch(self._on_preset_info, ["preset_title", "preset_text",
                                                 "preset_scenario", "scenario"])
        self._on_scenario()
        self._on_errors()
        self._on_preset_info()

    def __panel__(self):
        def box(name):
            return [self.inputs[name], self.field_errors[name]]

        advanced = pn.Card(
            *box("protocol"), self.protocol_help, *box("c0"), *box("T"), *box("dt"),
            *box("n_paths"), *box("seed"), *box("scheme"), *box("noise"),
            html_pane("<b>Agent dynamics</b> (entries split by spaces, rows by ';')",
                      margin=(8, 10, 0, 10)),
            *box("A"), *box("B"), *box("C"),
            html_pane("<b>Initial states</b>", margin=(8, 10, 0, 10)),
            *box("x0_range"), *box("x0"),
            title="Advanced", collapsed=True, sizing_mode="stretch_width",
            css_classes=["advanced-card"])
        return pn.Column(
            html_pane("<h3>Presets</h3>", margin=(0, 10)),
            pn.Column(*self.preset_buttons, sizing_mode="stretch_width",
                      css_classes=["preset-list"]),
            self.preset_info,
            html_pane("<h3>Protocol</h3>", margin=(0, 10)),
            *self._slider_rows(), self.live_note, advanced, sizing_mode="stretch_width")

    def _slider_rows(self) -> list:
        rows = []
        for name, w in self.sliders.items():
            rows.append(w)
            if name == "gamma":
                rows.append(self.gamma_help)
        return rows

    # ---------------------------------------------------------------- widget -> state
    @callback
    def _on_drag(self, name, event) -> None:
        self.state.drag(name, float(event.new))

    @callback
    def _on_rest(self, name, event) -> None:
        # the slider's newest `value`, not event.new: a coalesced message may carry an older
        # value_throttled, which must not undo the user's last move
        self.state.settle(name, float(self.sliders[name].value))

    @callback
    def _on_input(self, name, event) -> None:
        if name in MATRICES or name in STARTS:
            # a box showing what the state holds changed nothing: no parse, no rounding of
            # a value typed with more digits than the box shows
            shown = (format_matrix(getattr(self.state.scenario, name)) if name in MATRICES
                     else field_value(self.state.scenario, name))
            if event.new == shown and name not in self.state.errors:
                return
        if name in MATRICES:
            self.state.set_matrix(name, event.new)
        elif name == "x0":
            self._set_x0(event.new)
        elif name == "x0_range":
            try:
                lo_hi = parse_range(event.new)
            except ValueError as exc:
                self.state.refuse(name, str(exc))
                return
            self.state.set(x0_range=lo_hi)
        elif event.new is None:
            self.state.refuse(name, "must be a number")
        else:
            self.state.set(**{name: event.new})

    def _set_x0(self, text: str) -> None:
        if not str(text).strip():
            self.state.set(x0=None)  # drawn from the range again
            return
        try:
            M = parse_matrix(text, "x(0)")
        except MatrixTextError as exc:
            self.state.refuse("x0", str(exc))
            return
        self.state.set(x0=M)

    @callback
    def _on_preset(self, key, event=None) -> None:
        preset = self.presets[key]
        self.state.notice = ""
        self.state.load_scenario(preset.build(), title=preset.label,
                                 description=preset.explanation, key=key,
                                 compare_gammas=preset.compare_gammas)

    # ---------------------------------------------------------------- state -> widgets
    @callback
    def _on_scenario(self, *events) -> None:
        s, sc = self.state, self.state.scenario
        for name, w in self.sliders.items():
            value = float(getattr(sc, name))
            if w.value != value:
                w.param.update(start=min(w.start, value), end=max(w.end, value), value=value)
        for name, w in self.inputs.items():
            if name in s.errors:
                continue  # keep what the user typed beside its message
            if name in MATRICES:
                M = getattr(sc, name)
                if np.array_equal(self._shown_matrix[name], M):
                    continue  # the box shows this matrix already (n ≤ 20: a cheap compare)
                try:
                    same = np.array_equal(parse_matrix(w.value, name), M)
                except ValueError:
                    same = False
                if not same:
                    w.value = format_matrix(M)
                self._shown_matrix[name] = M
            elif w.value != field_value(sc, name):
                w.value = field_value(sc, name)
        proto = engine.PROTOCOLS[sc.protocol]
        self.protocol_help.object = (f"<small>Σ<sub>i</sub> = {proto.sigma_gain}. "
                                     f"{proto.description}</small>")
        self._live_note(sc)

    def _live_note(self, sc) -> None:
        preview = self.state.preview_of(sc)
        if preview is None:
            text = "Small run: the plots follow the sliders while you drag."
        else:
            text = (f"{sc.n_paths:,} paths × {sc.n_steps:,} steps: while you drag, the plots "
                    f"show the first {preview.n_paths:,} paths; all of them run when you "
                    "release.")
        text = f"<small>{text}</small>"
        if self.live_note.object != text:
            self.live_note.object = text

    @callback
    def _on_errors(self, *events) -> None:
        errors = self.state.errors
        for name, pane in self.field_errors.items():
            msg = errors.get(name, "")
            why = FIELD_WHY.get(name)
            if msg and why:
                msg = f"{FIELD_LABELS.get(name, name)} ({why}) {msg}"
            set_alert(pane, msg)

    @callback
    def _on_preset_info(self, *events) -> None:
        s = self.state
        if not s.preset_title:
            self.preset_info.object = ""
            return
        edited = (' <span class="preset-edited">edited: the scenario no longer matches this '
                  "preset</span>" if s.preset_edited else "")
        self.preset_info.object = (f'<div class="preset-current{" is-edited" if edited else ""}">'
                                   f"<b>{as_html(s.preset_title)}</b>{edited}<br>"
                                   f"{as_html(s.preset_text)}</div>")
