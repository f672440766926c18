"""Time-stepping schemes for the closed loop, selected by name.

All schemes treat the diffusion C x dw of each agent; the adaptive gains c_i follow an ODE and
get an explicit (Euler) update in every scheme. See ``../shared/notes/numerics.md``.

* ``euler``     Euler–Maruyama: x⁺ = x + f h + C x ΔW. Strong order 0.5.
* ``milstein``  adds ½ C² x (ΔW² − h) (commutative noise: one w, or one w_i per agent).
                Strong order 1.0.
* ``tamed``     tamed Euler (Hutzenthaler–Jentzen–Kloeden 2012): x⁺ = x + h f/(1 + h‖F‖) +
                C x ΔW, with F the joint drift of (x, c) of the path. Strong order 0.5.
* ``implicit``  linearly drift-implicit Euler: the scalar gains c_i Σ_i are frozen over a step
                and (I − h(I⊗A + diag(cΣ)L⊗BK)) x⁺ = x + C x ΔW is solved exactly (via the
                Woodbury identity, a system of size N·m). Strong order 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Scheme:
    """A scheme of the registry: name, kernel code, strong order and description."""

    name: str
    code: int
    strong_order: float
    description: str


SCHEMES: dict[str, Scheme] = {
    "euler": Scheme("euler", 0, 0.5, "Euler–Maruyama (explicit)"),
    "milstein": Scheme("milstein", 1, 1.0, "Milstein (explicit, commutative noise)"),
    "tamed": Scheme("tamed", 2, 0.5, "Tamed Euler (explicit, bounded drift increment)"),
    "implicit": Scheme("implicit", 3, 0.5, "Linearly drift-implicit Euler (gains frozen per step)"),
}

#: Largest N·m for which the implicit scheme's dense per-step solve is allowed.
IMPLICIT_MAX_SYSTEM = 400

#: The default scheme: linearly drift-implicit Euler. On the paper's γ-comparison start
#: x(0) = [-10 -20 … 2 2] (directed graph, unified protocol) σ_i(0) is of order 10³, so the gain
#: c_i Σ_i = c_i k1 (k2 + σ_i/c_i)^μ makes the drift extremely stiff. Measured at dt = 1e-3
#: (``engine.presets.stiff_start``): Euler–Maruyama and Milstein overflow within 2–5 steps for
#: μ = 1, 2, 3 (Euler still overflows at dt = 2e-6 for μ = 3); tamed Euler stays finite but is
#: wrong for μ ≥ 2 (the taming divides by the huge ċ_i, so x barely moves and E|ϑ|² sticks near
#: 206 instead of decaying); the implicit scheme stays finite and its E|ϑ|² agrees with
#: Euler–Maruyama at dt = 2e-6 to 0.1 % (t = 0.01 … 0.1). Its gains c_i, updated explicitly,
#: converge at first order in that transient (c_1(0.1) = 2.7 at dt = 1e-3, 1.6 converged).
#: See tests/engine/test_schemes.py::test_default_scheme_survives_stiff_start.
DEFAULT_SCHEME = "implicit"
