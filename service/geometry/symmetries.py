"""Symmetry transformations of an object model, from a BOP ``models_info.json`` entry.

A symmetry transformation ``S = (R_sym, t_sym_mm)`` maps the model onto itself: the posed model
``R (R_sym x + t_sym) + t`` looks the same as ``R x + t``. The set returned here is the one the BOP
toolkit builds in ``bop_toolkit_lib.misc.get_symmetry_transformations(model_info,
max_sym_disc_step)`` and that MSSD / MSPD minimise over:

- the identity, plus every 4x4 row-major matrix of ``symmetries_discrete`` (translation in mm);
- every entry ``{"axis": [ax, ay, az], "offset": [ox, oy, oz]}`` of ``symmetries_continuous``,
  discretised into ``n = ceil(pi / max_sym_disc_step)`` rotations by ``2 pi i / n`` about the
  unit axis through the offset point (``R_i``, ``t_i = o - R_i o``). The step of the model vertex
  farthest from the axis (at most half the diameter away) is then ``2 pi r / n <= pi d / n <=
  max_sym_disc_step * d``; BOP uses ``max_sym_disc_step = 0.01`` (n = 315);
- when both are present, every combination ``S_cont o S_disc``:
  ``R = R_cont R_disc``, ``t = R_cont t_disc + t_cont``.

Pure numpy; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.errors import ShapeError

__all__ = [
    "SymmetryTransform",
    "has_symmetries",
    "rotation_about_axis",
    "stack_symmetries",
    "symmetry_transformations",
]

SymmetryTransform = tuple[NDArray[np.float64], NDArray[np.float64]]
"""``(R_sym (3, 3) float64, t_sym_mm (3,) float64)`` in the object frame."""


def has_symmetries(model_info: Mapping[str, Any]) -> bool:
    """True when the models_info entry declares any discrete or continuous symmetry."""
    return bool(model_info.get("symmetries_discrete")) or bool(
        model_info.get("symmetries_continuous")
    )


def rotation_about_axis(angle_rad: float, axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix (3, 3) of ``angle_rad`` about ``axis`` (3,), right-handed (Rodrigues).

    The axis need not be unit length (it is normalised); a zero axis raises ShapeError.
    """
    a = np.asarray(axis, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not n > 0.0 or not math.isfinite(n):
        raise ShapeError("symmetry axis must be a finite non-zero 3-vector", field="axis")
    a = a / n
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    cross = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return c * np.eye(3) + s * cross + (1.0 - c) * np.outer(a, a)


def _discrete(model_info: Mapping[str, Any]) -> list[SymmetryTransform]:
    out: list[SymmetryTransform] = [(np.eye(3), np.zeros(3))]
    for i, sym in enumerate(model_info.get("symmetries_discrete") or []):
        m = np.asarray(sym, dtype=np.float64)
        if m.size != 16:
            raise ShapeError(
                f"symmetries_discrete[{i}] must hold 16 numbers (4x4 row-major), got {m.size}",
                field="symmetries_discrete",
            )
        m = m.reshape(4, 4)
        out.append((m[:3, :3].copy(), m[:3, 3].copy()))
    return out


def _continuous(model_info: Mapping[str, Any], max_sym_disc_step: float) -> list[SymmetryTransform]:
    out: list[SymmetryTransform] = []
    for i, sym in enumerate(model_info.get("symmetries_continuous") or []):
        try:
            axis = np.asarray(sym["axis"], dtype=np.float64).reshape(3)
            offset = np.asarray(sym["offset"], dtype=np.float64).reshape(3)
        except (KeyError, TypeError, ValueError) as exc:
            raise ShapeError(
                f"symmetries_continuous[{i}] needs 'axis' and 'offset' 3-vectors",
                field="symmetries_continuous",
            ) from exc
        steps = int(math.ceil(math.pi / max_sym_disc_step))
        step_rad = 2.0 * math.pi / steps
        for k in range(1, steps):  # BOP leaves out the 0 angle; the identity is added once
            R = rotation_about_axis(k * step_rad, axis)
            out.append((R, offset - R @ offset))
    return out


def symmetry_transformations(
    model_info: Mapping[str, Any], max_sym_disc_step: float = 0.01
) -> list[SymmetryTransform]:
    """All symmetry transformations of a model, identity included (BOP's construction).

    Args:
        model_info: one object's entry of BOP ``models_info.json`` (keys ``symmetries_discrete``:
            list of 16-number 4x4 row-major matrices, translation in mm; ``symmetries_continuous``:
            list of ``{"axis": [3], "offset": [3] mm}``); other keys are ignored.
        max_sym_disc_step: largest step of the farthest vertex between consecutive discretised
            continuous rotations, as a fraction of the diameter (BOP: 0.01).

    Returns:
        list of ``(R_sym (3, 3), t_sym_mm (3,))`` float64 pairs in the object frame, the
        identity first. With continuous symmetries, as in BOP, the rest are each continuous step
        (angles ``k * 2 pi / ceil(pi / step)``, ``k >= 1``) composed with the identity and with
        each discrete symmetry; a discrete symmetry alone is then not listed separately.

    Source: ``bop_toolkit_lib.misc.get_symmetry_transformations``.
    """
    if not max_sym_disc_step > 0.0:
        raise ShapeError("max_sym_disc_step must be > 0", field="max_sym_disc_step")
    discrete = _discrete(model_info)
    continuous = _continuous(model_info, max_sym_disc_step)
    if not continuous:
        return discrete
    out: list[SymmetryTransform] = [(np.eye(3), np.zeros(3))]
    for R_d, t_d in discrete:  # the identity first, then each discrete symmetry
        for R_c, t_c in continuous:
            out.append((R_c @ R_d, R_c @ t_d + t_c))
    return out


def stack_symmetries(
    syms: list[SymmetryTransform],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The transformations as arrays ``R_syms (S, 3, 3)`` and ``t_syms_mm (S, 3)``."""
    if not syms:
        return np.eye(3)[None], np.zeros((1, 3))
    R = np.stack([np.asarray(r, dtype=np.float64).reshape(3, 3) for r, _ in syms])
    t = np.stack([np.asarray(t, dtype=np.float64).reshape(3) for _, t in syms])
    return R, t
