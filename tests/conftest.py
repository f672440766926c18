"""Test-suite configuration shared by tests/engine, tests/app and tests/browser."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (a fixed seed per test), so CI cannot
# turn red by chance; set HYPOTHESIS_PROFILE=explore locally to search with fresh randomness.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def pytest_collection_modifyitems(config, items):
    """Every test under tests/browser drives Chromium: mark it ``browser`` whether or not its
    module says so, so that ``make test-fast`` (``-m "not browser and not slow"``) drives none."""
    for item in items:
        if "browser" in item.path.parts and item.path.parent.name == "browser":
            item.add_marker(pytest.mark.browser)


@pytest.fixture
def small():
    """``small(**changes)``: the paper's directed scenario (the Scenario defaults) cut to a run
    of a fraction of a second (8 paths, T = 1, dt = 0.01), with ``changes`` applied (they may
    change N: the scenario is built anew, not replaced)."""
    import engine

    def make(**changes):
        return engine.Scenario(**{"n_paths": 8, "T": 1.0, "dt": 1e-2, **changes})

    return make


@pytest.fixture
def restore_threads():
    """A test that sets numba's thread count leaves it as it found it."""
    import numba

    before = numba.get_num_threads()
    yield
    numba.set_num_threads(before)
