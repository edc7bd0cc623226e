"""Camera intrinsics from a request: parsed, checked against the image, frozen."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.errors import CameraError, echo
from service.io.json_input import load_json

_REQUIRED = ("fx", "fy", "cx", "cy")
# BOP's camera.json spells the depth scale "depth_scale" (mm per unit) and carries the size.
_OPTIONAL = ("depth_scale_mm", "depth_scale", "width", "height")
# Finite but extreme intrinsics overflow the solvers (a focal length of 1e-300 px puts every
# back-projected point at infinity): only values a real camera can have are accepted.
FOCAL_RANGE_PX = (1.0, 1e7)
DEPTH_SCALE_RANGE_MM = (1e-4, 1e4)
_NOT_A_FOCAL_LENGTH = "is not a focal length in pixels ({lo:g}..{hi:g})"
_NOT_A_DEPTH_SCALE = "mm per unit is outside {lo:g}..{hi:g}"


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of an OpenCV camera (x right, y down, z forward).

    fx, fy: focal lengths in pixels; cx, cy: principal point in pixels;
    depth_scale_mm: millimetres per unit of a 16-bit depth PNG.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale_mm: float = 1.0

    def K(self) -> np.ndarray:
        """The (3, 3) float64 intrinsic matrix mapping camera-frame points to pixels."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )


def parse_camera(
    obj: Mapping[str, Any] | str | bytes, *, image_hw: tuple[int, int], field: str = "camera"
) -> Camera:
    """Parse intrinsics from a JSON object (or its text) and check them against the image.

    Args:
        obj: {"fx", "fy", "cx", "cy"} in pixels, optional "depth_scale_mm" (or BOP's
            "depth_scale"), optional "width"/"height" that must equal the image's.
        image_hw: (height, width) of the image in pixels.
        field: the request field, prefixed to every error ("camera.fx must be > 0").

    Raises:
        CameraError: malformed JSON, missing/unknown keys, non-finite or non-positive focal
            lengths or depth scale, focal lengths outside ``FOCAL_RANGE_PX`` or a depth scale
            outside ``DEPTH_SCALE_RANGE_MM``, principal point outside the image, size mismatch.
    """
    mapping = _as_mapping(obj, field=field)
    unknown = sorted(str(k) for k in set(mapping) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise CameraError(f"{field} has unknown keys {echo(unknown)}", field=field)
    missing = [k for k in _REQUIRED if k not in mapping]
    if missing:
        raise CameraError(f"{field} is missing {missing}", field=field)
    fx, fy, cx, cy = (_number(mapping, k, field=field) for k in _REQUIRED)
    for key, value in (("fx", fx), ("fy", fy)):
        _check_range(value, FOCAL_RANGE_PX, f"{field}.{key}", _NOT_A_FOCAL_LENGTH)
    height, width = image_hw
    for key, value, size in (("cx", cx, width), ("cy", cy, height)):
        if not 0 <= value <= size:
            raise CameraError(
                f"{field}.{key} = {value} is outside the image (0..{size} pixels)",
                field=f"{field}.{key}",
            )
    for key, size in (("width", width), ("height", height)):
        if key in mapping and _number(mapping, key, field=field) != size:
            raise CameraError(
                f"{field}.{key} = {echo(mapping[key])} but the image is {size} pixels",
                field=f"{field}.{key}",
            )
    return Camera(fx=fx, fy=fy, cx=cx, cy=cy, depth_scale_mm=_depth_scale(mapping, field=field))


def _as_mapping(obj: Mapping[str, Any] | str | bytes, *, field: str) -> Mapping[str, Any]:
    if isinstance(obj, str | bytes | bytearray):
        obj = load_json(obj, field=field, error=CameraError)
    if not isinstance(obj, Mapping):
        raise CameraError(f"{field} must be a JSON object", field=field)
    return obj


def _number(mapping: Mapping[str, Any], key: str, *, field: str) -> float:
    value = mapping[key]
    # bool is an int subclass; "600" is a typo for 600 we refuse to guess about.
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise CameraError(f"{field}.{key} must be a number", field=f"{field}.{key}")
    try:
        number = float(value)
    except OverflowError:  # an int beyond the float range
        raise CameraError(f"{field}.{key} is out of range", field=f"{field}.{key}") from None
    if not math.isfinite(number):
        raise CameraError(f"{field}.{key} must be finite", field=f"{field}.{key}")
    return number


def _depth_scale(mapping: Mapping[str, Any], *, field: str) -> float:
    given = [k for k in ("depth_scale_mm", "depth_scale") if k in mapping]
    if not given:
        return 1.0
    values = {_number(mapping, k, field=field) for k in given}
    if len(values) > 1:
        raise CameraError(
            f"{field}.depth_scale_mm and {field}.depth_scale disagree",
            field=f"{field}.depth_scale_mm",
        )
    scale = values.pop()
    _check_range(scale, DEPTH_SCALE_RANGE_MM, f"{field}.{given[0]}", _NOT_A_DEPTH_SCALE)
    return scale


def _check_range(value: float, bounds: tuple[float, float], where: str, outside: str) -> None:
    """``CameraError`` at ``where`` unless ``value`` is > 0 and within ``bounds``; ``outside``
    ends the message of a value out of bounds (``{lo}`` and ``{hi}`` are the bounds)."""
    if value <= 0:
        raise CameraError(f"{where} must be > 0", field=where)
    lo, hi = bounds
    if not lo <= value <= hi:
        raise CameraError(f"{where} = {value:g} " + outside.format(lo=lo, hi=hi), field=where)
