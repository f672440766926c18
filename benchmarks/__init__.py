"""Benchmark suite of the adaptive-consensus explorer: ``python -m benchmarks`` (``make bench``).

References (``c_reference/euler_loop.c``, :mod:`benchmarks.numpy_reference`,
:mod:`benchmarks.peers`) integrate the paper's Section 5 example exactly like the engine's
Euler–Maruyama kernel; they are cross-checked on identical increments before anything is timed.
This package imports nothing heavy at import time (``__main__`` sets the BLAS thread count
before NumPy loads).
"""
