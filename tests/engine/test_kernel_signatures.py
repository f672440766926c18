"""The kernels stay readable: no kernel function takes more than ten parameters (issue 19's
"about 10"); bundles (engine/kernels/bundles.py) carry the rest."""

from __future__ import annotations

import inspect

import pytest

from engine import kernels
from engine.kernels import batch, drift, passes, record, rng, steps

MAX_PARAMETERS = 10
MODULES = (batch, drift, passes, record, rng, steps)


def _kernel_functions():
    for module in MODULES:
        for name, obj in vars(module).items():
            py_func = getattr(obj, "py_func", None)  # a numba dispatcher
            if py_func is not None and py_func.__module__ == module.__name__:
                yield f"{module.__name__}.{name}", py_func


KERNELS = dict(_kernel_functions())


def test_the_kernel_modules_hold_kernels():
    assert len(KERNELS) >= 20
    assert "engine.kernels.batch.simulate_batch" in KERNELS
    assert set(kernels.__all__) & {name.rsplit(".", 1)[1] for name in KERNELS}


@pytest.mark.parametrize("name", sorted(KERNELS))
def test_no_kernel_takes_more_than_ten_parameters(name):
    parameters = inspect.signature(KERNELS[name]).parameters
    assert len(parameters) <= MAX_PARAMETERS, (name, list(parameters))
