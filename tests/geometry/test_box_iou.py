"""3D IoU of oriented boxes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.errors import ShapeError
from service.geometry.box_iou import box_iou_3d

I3 = np.eye(3)
SIZE = np.array([40.0, 20.0, 10.0])


def test_a_box_with_itself_is_one_and_far_apart_is_zero() -> None:
    R = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))[0]
    c = np.array([5.0, -3.0, 600.0])
    assert box_iou_3d(R, c, SIZE, R, c, SIZE) == pytest.approx(1.0)
    assert box_iou_3d(R, c, SIZE, R, c + 100.0, SIZE) == 0.0


def test_half_overlap_along_an_axis_is_one_third() -> None:
    """Shifted by half its length: the intersection is half of each box, IoU 0.5 / 1.5."""
    iou = box_iou_3d(I3, np.zeros(3), SIZE, I3, np.array([20.0, 0, 0]), SIZE)
    assert iou == pytest.approx(1 / 3, abs=1e-9)


def test_a_box_inside_a_larger_one_is_the_volume_ratio() -> None:
    iou = box_iou_3d(I3, np.zeros(3), SIZE, I3, np.zeros(3), 2 * SIZE)
    assert iou == pytest.approx(1 / 8, abs=1e-9)


def test_a_quarter_turn_of_a_cube_about_its_axis_is_the_cube() -> None:
    Rz = cv2.Rodrigues(np.array([0.0, 0.0, np.pi / 2]))[0]
    cube = np.full(3, 30.0)
    assert box_iou_3d(I3, np.zeros(3), cube, Rz, np.zeros(3), cube) == pytest.approx(1.0)
    # a 45 degree turn: the square's overlap with its rotated self is 2(sqrt 2 - 1) of it
    R45 = cv2.Rodrigues(np.array([0.0, 0.0, np.pi / 4]))[0]
    inter = 2 * (np.sqrt(2) - 1)
    assert box_iou_3d(I3, np.zeros(3), cube, R45, np.zeros(3), cube, samples_per_axis=64) == (
        pytest.approx(inter / (2 - inter), abs=0.01)
    )


def test_bad_sizes_are_refused() -> None:
    with pytest.raises(ShapeError):
        box_iou_3d(I3, np.zeros(3), np.array([1.0, 0.0, 1.0]), I3, np.zeros(3), SIZE)
