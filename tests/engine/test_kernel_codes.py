"""Every registry entry is tied to the kernel code it dispatches on.

engine/kernels/codes.py is the only definition of the integer codes; the registries
(engine.protocols.PROTOCOLS, engine.schemes.SCHEMES, engine.scenario.NOISE_MODELS) must name
exactly the codes the kernels branch on, one code per entry, none left over.
"""

from __future__ import annotations

import pytest

from engine.kernels import codes
from engine.protocols import PROTOCOLS
from engine.scenario import NOISE_MODELS
from engine.schemes import SCHEMES


def _constants(prefix: str) -> dict[str, int]:
    """The codes module's integer constants ``PREFIX_NAME``, by lower-case NAME."""
    return {name[len(prefix):].lower(): value for name, value in vars(codes).items()
            if name.startswith(prefix) and name.isupper() and isinstance(value, int)}


@pytest.mark.parametrize(("registry", "prefix", "table"), [
    ({name: p.code for name, p in PROTOCOLS.items()}, "PROTOCOL_", codes.PROTOCOL_CODES),
    ({name: s.code for name, s in SCHEMES.items()}, "SCHEME_", codes.SCHEME_CODES),
    ({name: codes.NOISE_CODES[name] for name in NOISE_MODELS}, "NOISE_", codes.NOISE_CODES),
], ids=["protocols", "schemes", "noise"])
def test_registry_matches_kernel_codes(registry, prefix, table):
    constants = _constants(prefix)
    # the same names everywhere: registry, the codes' name table and the named constants
    assert set(registry) == set(table) == set(constants)
    for name, code in registry.items():
        assert code == table[name] == constants[name], name
    # distinct codes 0..k-1, so no two entries share a kernel branch
    assert sorted(registry.values()) == list(range(len(registry)))


def test_registry_entries_name_themselves():
    # a registry keyed by one name but describing another would dispatch on the wrong code
    assert all(p.name == name for name, p in PROTOCOLS.items())
    assert all(s.name == name for name, s in SCHEMES.items())
