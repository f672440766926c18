"""The integer codes the kernels dispatch on, and the kernels' shared constants.

This module is the only definition of the codes: the registries (``engine.protocols.PROTOCOLS``,
``engine.schemes.SCHEMES``, ``engine.scenario.NOISE_MODELS``) read them from here, and
tests/engine/test_kernel_codes.py ties every registry entry to its code.
"""

from __future__ import annotations

PROTOCOL_UNIFIED = 0
PROTOCOL_REMARK = 1
PROTOCOL_UNDIRECTED = 2
PROTOCOL_NONE = 3

SCHEME_EULER = 0
SCHEME_MILSTEIN = 1
SCHEME_TAMED = 2  # per agent: h f_i/√(1 + h²‖f_i‖²), h ċ_i/√(1 + h²ċ_i²) (engine.schemes)
SCHEME_IMPLICIT = 3

NOISE_COMMON = 0
NOISE_INDEPENDENT = 1

#: The registry name of every code (engine.protocols, engine.schemes, engine.scenario).
PROTOCOL_CODES = {"unified": PROTOCOL_UNIFIED, "remark": PROTOCOL_REMARK,
                  "undirected": PROTOCOL_UNDIRECTED, "none": PROTOCOL_NONE}
SCHEME_CODES = {"euler": SCHEME_EULER, "milstein": SCHEME_MILSTEIN, "tamed": SCHEME_TAMED,
                "implicit": SCHEME_IMPLICIT}
NOISE_CODES = {"common": NOISE_COMMON, "independent": NOISE_INDEPENDENT}

#: LLVM fast-math flags that keep NaN/inf semantics (divergence detection relies on them):
#: fused multiply-add contraction, no signed zeros, reciprocal approximation.
FASTMATH = {"contract", "nsz", "arcp"}

#: A path whose joint norm sqrt(Σ|x_i|² + Σc_i²) exceeds this (or turns non-finite) is declared
#: diverged.
DIVERGENCE_BOUND = 1e50
