"""Entry point of ``python -m benchmarks`` (see :mod:`benchmarks.harness`)."""

import os
import sys

# NumPy's OpenBLAS must be single-threaded for the NumPy reference (threads = 1 in the table;
# multi-threaded skinny products are many times slower here). Set before NumPy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from benchmarks.harness import main  # noqa: E402

sys.exit(main())
