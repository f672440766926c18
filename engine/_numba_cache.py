"""Make ``@njit(cache=True)`` usable when numba has nowhere to write its cache.

numba looks for a cache directory when a ``cache=True`` function is *decorated*: in
``NUMBA_CACHE_DIR``, in the ``__pycache__`` beside the source file, then in the user's cache
directory. When none is writable (a read-only install, a locked-down container) the decorator
raises ``RuntimeError: cannot cache function ...: no locator available`` and ``import engine``
fails. :func:`ensure_numba_cache` runs once, before any kernel module is imported, and falls
back in two steps, with one warning saying why and what to do:

1. a fresh temporary ``NUMBA_CACHE_DIR`` (removed at exit; child processes inherit it);
2. if even that cannot be written, the engine's kernels are compiled without a cache.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import warnings

import numba
from numba.core import config, dispatcher

__all__ = ["NumbaCacheWarning", "cache_status", "ensure_numba_cache"]

_PACKAGE = __name__.rpartition(".")[0]  # "engine"
_status: str | None = None


class NumbaCacheWarning(UserWarning):
    """numba cannot write its cache where it looks: kernels are recompiled in every process."""


def _probe() -> int:  # pragma: no cover - never called, only decorated
    return 0


def _can_cache() -> bool:
    """Whether numba finds a cache location for a function of this package's directory.

    The probe lives beside the kernel modules, so numba's locators see the same directory (the
    decorator only looks for a location; it does not compile).
    """
    try:
        numba.njit(cache=True)(_probe)
    except RuntimeError as exc:
        if "no locator available" not in str(exc):
            raise
        return False
    return True


def _use_cache_dir(path: str | None) -> None:
    # both: numba re-reads NUMBA_* from the environment before it compiles
    if path is None:
        os.environ.pop("NUMBA_CACHE_DIR", None)
    else:
        os.environ["NUMBA_CACHE_DIR"] = path
    config.CACHE_DIR = path or ""


def _temporary_cache_dir() -> str | None:
    try:
        path = tempfile.mkdtemp(prefix="engine-numba-cache-")
    except OSError:
        return None
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


def _compile_engine_kernels_without_cache() -> None:
    original = dispatcher.Dispatcher.enable_caching

    def enable_caching(self) -> None:
        if getattr(self.py_func, "__module__", "").partition(".")[0] == _PACKAGE:
            return  # keeps numba's NullCache: compiled in memory, never saved
        original(self)

    dispatcher.Dispatcher.enable_caching = enable_caching


def ensure_numba_cache() -> str:
    """Check once per process that numba can cache the engine's kernels; fall back if not.

    Returns the status: ``"default"`` (numba's own location works), ``"temporary"`` (a fresh
    temporary ``NUMBA_CACHE_DIR``) or ``"disabled"`` (compiled without a cache). The two
    fall-backs emit one :class:`NumbaCacheWarning`.
    """
    global _status
    if _status is not None:
        return _status
    if _can_cache():
        _status = "default"
        return _status
    previous = os.environ.get("NUMBA_CACHE_DIR")
    tried = previous or "(unset)"
    why = (f"numba cannot write a cache for the engine's compiled kernels (not in "
           f"NUMBA_CACHE_DIR={tried}, not in the __pycache__ beside engine/kernels/, not in "
           f"the user cache directory)")
    fix = "Set NUMBA_CACHE_DIR to a writable directory to keep compiled kernels between runs."
    path = _temporary_cache_dir()
    if path is not None:
        _use_cache_dir(path)
    if path is not None and _can_cache():
        _status = "temporary"
        message = (f"{why}; using the temporary cache {path}, removed at exit, so every new "
                   f"process compiles them again (tens of seconds). {fix}")
    else:
        if path is not None:
            _use_cache_dir(previous)
            shutil.rmtree(path, ignore_errors=True)
        _compile_engine_kernels_without_cache()
        _status = "disabled"
        message = (f"{why}, nor in a temporary directory; compiling them without a cache, so "
                   f"every new process compiles them again (tens of seconds). {fix}")
    # 4: the line that imported engine (this function, this module, engine/__init__.py, it)
    warnings.warn(message, NumbaCacheWarning, stacklevel=4)
    return _status


def cache_status() -> str | None:
    """The status :func:`ensure_numba_cache` found (None before it has run)."""
    return _status


# Imported first by engine/__init__.py, so this runs before any kernel is decorated.
ensure_numba_cache()
