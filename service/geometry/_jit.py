"""How the geometry's compiled kernels are built: numba, in nopython mode, releasing the GIL.

numba caches the machine code of a kernel beside its source (or under ``NUMBA_CACHE_DIR``), so
only the first process on a machine compiles (10-20 s for :mod:`~service.geometry.pnp_kernels`
on 2 cores). Where no cache location can be written (a read-only install without
``NUMBA_CACHE_DIR``), numba refuses to cache and a kernel is compiled in each process instead,
at the service's warm-up: slower to start, same results.

A container with a read-only root file system caches under a tmpfs that starts empty; the image
compiles the kernels at build time into a cache folder and :func:`seed_cache` copies it there
as the service starts (``sextant serve``, ``SEXTANT_KERNEL_CACHE_SEED``; see the Dockerfile).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

__all__ = ["kernel", "kernel_array", "seed_cache"]

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """``fn`` compiled by numba (``nopython``, ``nogil``), cached where a cache can be
    written."""
    try:
        return cast("F", njit(cache=True, nogil=True)(fn))
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return cast("F", njit(nogil=True)(fn))


def kernel_array(a: ArrayLike) -> NDArray[np.float64]:
    """``a`` as a writable C-ordered float64 array, a copy only where it is not one: numba
    compiles one version of a kernel per layout and write flag, and the warm-ups compile this
    one, so a caller's read-only or transposed array never costs a compilation in a request."""
    if (
        isinstance(a, np.ndarray)
        and a.dtype == np.float64
        and a.flags.c_contiguous
        and a.flags.writeable
    ):
        return a
    return np.array(a, dtype=np.float64, order="C")


def seed_cache(seed: Path, cache_dir: str | None = None) -> bool:
    """Copy the numba cache files under ``seed`` (made by a build on another file system) into
    ``cache_dir`` (default ``NUMBA_CACHE_DIR``) unless it already has files (the empty folders
    numba makes as the kernels' module is imported do not count); True if copied. numba uses a
    cached kernel only where its source file and the CPU match, and compiles (and caches) the
    others, so a stale or foreign seed costs a compilation, never a wrong result."""
    target = cache_dir or os.environ.get("NUMBA_CACHE_DIR")
    if not target or not seed.is_dir():
        return False
    dest = Path(target)
    if dest.is_dir() and any(p.is_file() for p in dest.rglob("*")):
        return False
    try:
        shutil.copytree(seed, dest, dirs_exist_ok=True)
    except OSError:
        return False  # numba compiles into it instead (or without a cache, see the module)
    return True
