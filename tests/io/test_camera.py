from __future__ import annotations

import json

import numpy as np
import pytest

from service.errors import CameraError
from service.io.camera import Camera, parse_camera

LMO = {"fx": 572.4114, "fy": 573.57043, "cx": 325.2611, "cy": 242.04899}
HW = (480, 640)


def test_dict_and_json_string_give_the_same_camera() -> None:
    assert parse_camera(LMO, image_hw=HW) == parse_camera(json.dumps(LMO), image_hw=HW)


def test_K_layout() -> None:
    K = parse_camera({**LMO, "depth_scale_mm": 0.1}, image_hw=HW).K()
    assert K.dtype == np.float64 and K.shape == (3, 3)
    np.testing.assert_allclose(K, [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


def test_bop_camera_json_is_accepted() -> None:
    bop = {**LMO, "depth_scale": 0.1, "width": 640, "height": 480}
    camera = parse_camera(bop, image_hw=HW)
    assert camera == Camera(**LMO, depth_scale_mm=0.1)


def test_depth_scale_defaults_to_one_mm_per_unit() -> None:
    assert parse_camera(LMO, image_hw=HW).depth_scale_mm == 1.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"fx": 0}, r"camera\.fx must be > 0"),
        ({"fy": -3.0}, r"camera\.fy must be > 0"),
        ({"fx": float("nan")}, r"camera\.fx must be finite"),
        ({"fx": float("inf")}, r"camera\.fx must be finite"),
        ({"fx": "572"}, r"camera\.fx must be a number"),
        ({"fx": True}, r"camera\.fx must be a number"),
        ({"cx": 700.0}, r"camera\.cx .* outside the image"),
        ({"cy": -1.0}, r"camera\.cy .* outside the image"),
        ({"depth_scale_mm": 0}, r"camera\.depth_scale_mm must be > 0"),
        ({"width": 1280}, r"camera\.width"),
        ({"depth_scale": 0.1, "depth_scale_mm": 1.0}, "disagree"),
        ({"fX": 1.0}, "unknown keys"),
    ],
)
def test_insane_intrinsics_name_the_field(change: dict, message: str) -> None:
    with pytest.raises(CameraError, match=message) as info:
        parse_camera({**LMO, **change}, image_hw=HW)
    assert info.value.field is not None and info.value.field.startswith("camera")


@pytest.mark.parametrize("obj", ["{not json", "[1, 2, 3]", "42", b"\xff\xfe", {"fx": 1.0}])
def test_malformed_camera(obj: object) -> None:
    with pytest.raises(CameraError):
        parse_camera(obj, image_hw=HW)  # type: ignore[arg-type]


def test_field_prefix_is_configurable() -> None:
    with pytest.raises(CameraError, match=r"^intrinsics\.fx") as info:
        parse_camera({**LMO, "fx": -1}, image_hw=HW, field="intrinsics")
    assert info.value.field == "intrinsics.fx"


def test_camera_is_frozen() -> None:
    camera = parse_camera(LMO, image_hw=HW)
    with pytest.raises(AttributeError):
        camera.fx = 1.0  # type: ignore[misc]
