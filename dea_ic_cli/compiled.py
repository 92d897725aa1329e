"""numba compilation of the core's kernels, with an on-disk cache that cannot go stale.

numba's own cache (``njit(cache=True)``) keys on the file that defines each compiled function; in
numba 0.68 an edit of a helper it calls directly was seen, one a call further was not:
``sim/stages.py::sensing_tick`` inlines
``estimator_step`` (``sensing/selfsensing.py``), which inlines ``rls_update_2`` (``sensing/rls.py``),
and after an edit of that helper the old machine code kept running, even after a revert.
Here every compiled function of the package is cached in a directory named by a hash of all
the source a kernel can compile in (:func:`kernel_code_version`: the core packages, the few edge
modules with a kernel of their own, and this module).  Any change to any of those files selects a
new, empty directory, so the kernels are compiled anew from the code on disk.  Directories of
older code are left behind; ``make clean`` removes them all (:func:`cache_root`).

Where: ``$DEA_IC_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/dea-ic`` (``~/.cache/dea-ic``), then
``numba/<kernel code version>/``.  numba's in-tree ``__pycache__`` is never used.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import numba

from .provenance import core_package_sources, source_sha256

log = logging.getLogger(__name__)

_numba_config: Any = numba.config
"""numba's settings; their attributes (CACHE_DIR among them) are made from the environment at import,
so no type checker sees them."""

COMPILED_ELSEWHERE = ("io/hdf5.py",)
"""Modules outside the core with a ``jit`` function of their own (tests/test_compiled.py checks
that every module that compiles code is covered)."""


def compiled_sources() -> list[Path]:
    """Every file the cache key covers: this module, the core packages and COMPILED_ELSEWHERE."""
    root = Path(__file__).parent
    return [Path(__file__), *core_package_sources(root), *(root / f for f in COMPILED_ELSEWHERE)]


@lru_cache(maxsize=1)
def kernel_code_version() -> str:
    """First 16 hex digits of :func:`~.provenance.source_sha256` over :func:`compiled_sources`,
    salted with the numba version (a cache written by another numba is never read)."""
    return source_sha256(compiled_sources(), Path(__file__).parent, salt=f"numba {numba.__version__}\n")[:16]


def cache_root() -> Path:
    """The folder that holds the compiled kernels of every code version (``make clean`` removes it)."""
    explicit = os.environ.get("DEA_IC_CACHE_DIR")
    if explicit:
        return Path(explicit).expanduser() / "numba"
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "dea-ic" / "numba"


@lru_cache(maxsize=1)
def cache_dir() -> Path | None:
    """Where the kernels of the running code are cached; None where that folder cannot be made
    (the kernels are then compiled in every process rather than cached where they could go stale)."""
    path = cache_root() / kernel_code_version()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        log.warning("compiled kernels are not cached: %s", exc)
        return None
    return path


def jit(**options: Any) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(cache=True, **options)`` with the cache in :func:`cache_dir`.

    numba fixes a function's cache location when the function is decorated (from
    ``numba.config.CACHE_DIR`` at that moment), so the setting is made for the decoration alone
    and restored at once: other libraries' numba caches are not moved.
    """
    def decorate(func: Callable[..., Any]) -> Any:
        where = cache_dir()
        if where is None:
            return numba.njit(cache=False, **options)(func)
        saved = _numba_config.CACHE_DIR
        _numba_config.CACHE_DIR = str(where)
        try:
            return numba.njit(cache=True, **options)(func)
        finally:
            _numba_config.CACHE_DIR = saved
    return decorate
