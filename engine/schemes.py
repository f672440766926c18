"""Time-stepping schemes for the closed loop, selected by name.

All schemes treat the diffusion C x dw of each agent; the adaptive gains c_i follow an ODE and
get an explicit (Euler) update in every scheme. See ``../shared/notes/numerics.md``.

* ``euler``     Euler–Maruyama: x⁺ = x + f h + C x ΔW. Strong order 0.5.
* ``milstein``  adds ½ C² x (ΔW² − h) (commutative noise: one w, or one w_i per agent).
                Strong order 1.0.
* ``tamed``     tamed Euler, tamed per agent: x_i⁺ = x_i + h f_i/√(1 + h²‖f_i‖²) + C x_i ΔW,
                c_i⁺ = c_i + h ċ_i/√(1 + h²ċ_i²). Strong order 0.5. As in
                Hutzenthaler–Jentzen–Kloeden (2012), whose x⁺ = x + h f/(1 + h‖f‖) it
                refines, every increment of the drift is bounded (below 1 per agent and step,
                whatever the superlinear growth of the adaptive drift); its departure from
                Euler, h f (1 − 1/√(1 + h²‖f‖²)) ≤ h³‖f‖³/2, is of higher order than HJK's
                h²‖f‖², so the weak bias at a given h stays at Euler's, and as it is measured
                agent by agent it does not grow with N. (The former taming by the norm of the
                path's whole drift, all N agents at once, slowed every agent as N grew: at
                N = 1,000 and dt = 1e-3 its E|ϑ|² was 13× Euler's at t = 0.1.)
* ``implicit``  linearly drift-implicit Euler: the scalar gains c_i Σ_i are frozen over a step
                and (I − h(I⊗A + diag(cΣ)L⊗BK)) x⁺ = x + C x ΔW is solved exactly (via the
                Woodbury identity, a system of size N·m). Strong order 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass

from .kernels.codes import SCHEME_EULER, SCHEME_IMPLICIT, SCHEME_MILSTEIN, SCHEME_TAMED


@dataclass(frozen=True)
class Scheme:
    """A scheme of the registry: name, kernel code, strong order and description."""

    name: str
    code: int
    strong_order: float
    description: str


SCHEMES: dict[str, Scheme] = {
    "euler": Scheme("euler", SCHEME_EULER, 0.5, "Euler–Maruyama (explicit)"),
    "milstein": Scheme("milstein", SCHEME_MILSTEIN, 1.0, "Milstein (explicit, commutative noise)"),
    "tamed": Scheme("tamed", SCHEME_TAMED, 0.5,
                    "Tamed Euler (explicit, each agent's drift increment bounded; the scheme "
                    "for large networks)"),
    "implicit": Scheme("implicit", SCHEME_IMPLICIT, 0.5,
                       "Linearly drift-implicit Euler (gains frozen per step)"),
}

#: Largest N·m for which the implicit scheme's dense per-step solve is allowed.
IMPLICIT_MAX_SYSTEM = 400

#: The scheme for N·m > IMPLICIT_MAX_SYSTEM: tamed Euler, explicit and O(nnz(W)) per step. At
#: N = 1,000 and 10,000 on a ring with chords it is as close to Euler at dt/8 as Euler at dt
#: is, up to Monte Carlo error (tests/engine/test_large_network.py, ``python -m benchmarks
#: --only large_network``). Not a sparse implicit step: elimination of I + h|KFB| L diag(cΣ)
#: on a ring with random chords (an expander) fills a fixed share of the N² entries (44 % in
#: natural order, nnz(LU)/N² = 0.2 with COLAMD, at N = 1,000), so it would cost O(N²) per
#: path and step. On a stiff start (huge σ_i(0), see DEFAULT_SCHEME) it stays finite but is
#: biased at dt = 1e-3: check the step (``engine.check_step``).
LARGE_NETWORK_SCHEME = "tamed"

#: The default scheme: linearly drift-implicit Euler. On the paper's γ-comparison start
#: x(0) = [-10 -20 … 2 2] (directed graph, unified protocol) σ_i(0) is of order 10³, so the gain
#: c_i Σ_i = c_i k1 (k2 + σ_i/c_i)^μ makes the drift extremely stiff. Measured at dt = 1e-3
#: (``engine.presets.stiff_start``): Euler–Maruyama and Milstein overflow within 2–5 steps for
#: μ = 1, 2, 3 (Euler still overflows at dt = 2e-6 for μ = 3); tamed Euler stays finite but is
#: biased (E|ϑ|²(0.01) = 395–415 against 205, 2–11 % high at t = 0.1, c_1(0.1) = 4.5–4.7 for
#: μ = 1, 2, 3); the implicit scheme stays finite and its E|ϑ|² agrees with
#: Euler–Maruyama at dt = 2e-6 to 0.1 % (t = 0.01 … 0.1). Its gains c_i, updated explicitly,
#: converge at first order in that transient (c_1(0.1) = 2.7 at dt = 1e-3, 1.6 converged).
#: See tests/engine/test_schemes.py::test_default_scheme_survives_stiff_start.
DEFAULT_SCHEME = "implicit"
