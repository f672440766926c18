"""Test-suite configuration shared by tests/engine, tests/app and tests/browser."""

from __future__ import annotations

import os

from hypothesis import settings

# Property tests draw the same examples on every run (a fixed seed per test), so CI cannot
# turn red by chance; set HYPOTHESIS_PROFILE=explore locally to search with fresh randomness.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("explore", deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
