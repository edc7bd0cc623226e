"""Shape, dtype and value guards shared by the geometry solvers.

Each guard returns the array as float64 (or the dtype asked for) so that a solver can call it once
at its top and work on the result; a bad input raises :class:`service.errors.ShapeError` naming the
argument, never an ``AssertionError``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, ShapeError, SolverFailed

__all__ = [
    "as_mask",
    "as_points",
    "as_matrix",
    "as_vector",
    "as_weights",
    "as_intrinsics",
    "all_finite",
    "require_finite_pose",
]


def all_finite(a: NDArray[Any]) -> bool:
    """True when every entry of ``a`` is finite (one reduction: a sum of finite values is
    finite, and inf or NaN anywhere makes it non-finite)."""
    return math.isfinite(float(np.add.reduce(a, axis=None))) if a.size else True


def require_finite_pose(R: NDArray[Any], t: NDArray[Any], solver: str) -> None:
    """SolverFailed when a solver's rotation ``R`` (3, 3) or translation ``t`` (3,) holds NaN or
    Inf: finite but extreme inputs (points at 1e30, focal lengths of 1e-300) overflow inside."""
    if not (all_finite(R) and all_finite(t)):
        raise SolverFailed(f"{solver} produced a non-finite pose (the inputs overflow)")


def as_points(a: ArrayLike, dim: int, name: str, *, finite: bool = True) -> NDArray[np.float64]:
    """``a`` as a float64 ``(N, dim)`` array; ShapeError on a wrong shape or non-finite entry."""
    arr = np.ascontiguousarray(a, dtype=np.float64)  # OpenCV wants contiguous rows
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ShapeError(f"{name} must have shape (N, {dim}), got {arr.shape}", field=name)
    if finite and not all_finite(arr):
        raise ShapeError(f"{name} has non-finite entries", field=name)
    return arr


def as_matrix(a: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    """``a`` as a finite float64 array of exactly ``shape``."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.shape != shape:
        raise ShapeError(f"{name} must have shape {shape}, got {arr.shape}", field=name)
    if not all_finite(arr):
        raise ShapeError(f"{name} has non-finite entries", field=name)
    return arr


def as_vector(a: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """``a`` as a finite float64 ``(n,)`` vector (``(n, 1)`` and ``(1, n)`` are flattened)."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.size != n or arr.ndim > 2:
        raise ShapeError(f"{name} must have shape ({n},), got {arr.shape}", field=name)
    arr = arr.reshape(n)
    if not all_finite(arr):
        raise ShapeError(f"{name} has non-finite entries", field=name)
    return arr


def as_weights(w: ArrayLike | None, n: int, name: str = "weights") -> NDArray[np.float64] | None:
    """Optional per-point weights as a float64 ``(n,)`` array.

    NaN is kept (callers treat it as unusable); negative or infinite weights raise ShapeError.
    """
    if w is None:
        return None
    arr = np.asarray(w, dtype=np.float64)
    if arr.shape != (n,):
        raise ShapeError(f"{name} must have shape ({n},), got {arr.shape}", field=name)
    total = float(arr.sum())
    if math.isfinite(total) and float(arr.min()) >= 0:
        return arr  # the common case: all finite and non-negative
    if np.any(np.isinf(arr)) or np.any(arr < 0):
        raise ShapeError(f"{name} must be finite and >= 0", field=name)
    return arr


def as_intrinsics(K: ArrayLike, name: str = "K") -> NDArray[np.float64]:
    """A pinhole intrinsic matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, pixels, float64."""
    arr = as_matrix(K, (3, 3), name)
    if not (arr[0, 0] > 0 and arr[1, 1] > 0) or arr[1, 0] != 0 or arr[2, 0] != 0 or arr[2, 1] != 0:
        raise DegenerateInput(
            f"{name} is not a pinhole intrinsic matrix (fx, fy > 0, upper triangular)", field=name
        )
    if arr[2, 2] != 1.0:
        if arr[2, 2] <= 0:
            raise DegenerateInput(f"{name}[2, 2] must be positive", field=name)
        arr = arr / arr[2, 2]
    return arr


def as_mask(a: ArrayLike) -> NDArray[np.bool_]:
    """A mask as bool: bool arrays as they are, numeric ones (0/1 or probabilities) as ``> 0.5``."""
    arr = np.asarray(a)
    if arr.dtype == np.bool_:
        return arr
    with np.errstate(invalid="ignore"):
        return arr > 0.5  # NaN: False
