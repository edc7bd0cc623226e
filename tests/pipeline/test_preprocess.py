"""The network-input tensors: the table-driven normalisation and the bordered letterbox give the
same bits as the plain numpy formulas they replaced (the service's responses must not move)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.pipeline.preprocess import (
    LETTERBOX_FILL,
    Normalisation,
    letterbox_image,
    letterbox_params,
)

IMAGENET = Normalisation(mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225))
NORMS = [
    IMAGENET,
    Normalisation(),  # scale only
    Normalisation(channel_order="bgr", scale=1.0, mean=(103.5, 116.3, 123.7), std=(57.0, 1.0, 3.3)),
]


def _image(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("norm", NORMS, ids=["imagenet", "scale", "bgr"])
@pytest.mark.parametrize("hw", [(1, 1), (128, 128), (37, 53), (384, 512)])
def test_to_chw_has_the_formulas_bits(norm: Normalisation, hw: tuple[int, int]) -> None:
    img = _image(*hw)
    out = norm.to_chw(img)
    ref = norm.formula(img)
    assert out.shape == (3, *hw) and out.dtype == np.float32 and out.flags.c_contiguous
    assert np.array_equal(out.view(np.uint32), ref.view(np.uint32))


def test_to_chw_covers_every_byte_value_and_reads_strided_input() -> None:
    every = np.arange(256, dtype=np.uint8).reshape(16, 16)
    img = np.stack([every, every.T, every[::-1]], axis=2)
    for norm in NORMS:
        view = img[:, ::2]  # not contiguous
        assert np.array_equal(norm.to_chw(view).view(np.uint32), norm.formula(view).view(np.uint32))
        assert np.array_equal(norm.to_chw(img).view(np.uint32), norm.formula(img).view(np.uint32))


def test_to_chw_of_the_bgr_order_swaps_the_source_channels() -> None:
    img = np.zeros((2, 2, 3), np.uint8)
    img[..., 0] = 10  # R
    img[..., 2] = 250  # B
    out = Normalisation(channel_order="bgr", scale=1.0).to_chw(img)
    assert out[0, 0, 0] == 250 and out[2, 0, 0] == 10


def test_to_chw_of_another_dtype_uses_the_formula() -> None:
    img = _image(8, 8).astype(np.float32) + 0.5
    np.testing.assert_array_equal(IMAGENET.to_chw(img), IMAGENET.formula(img))


def _letterbox_reference(rgb: np.ndarray, input_hw: tuple[int, int]) -> np.ndarray:
    """The paste into a grey canvas that letterbox_image did before it used a border."""
    lb = letterbox_params(rgb.shape[:2], input_hw)
    new_w = max(1, round(rgb.shape[1] * lb.scale))
    new_h = max(1, round(rgb.shape[0] * lb.scale))
    out = np.full((*input_hw, 3), LETTERBOX_FILL, dtype=np.uint8)
    resized = cv2.resize(rgb, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    px, py = int(lb.pad_x), int(lb.pad_y)
    out[py : py + new_h, px : px + new_w] = resized
    return out


@pytest.mark.parametrize(
    "image_hw", [(480, 640), (640, 480), (384, 512), (1, 1000), (1000, 1), (333, 517)]
)
def test_letterbox_matches_the_pasted_canvas(image_hw: tuple[int, int]) -> None:
    img = _image(*image_hw, seed=1)
    out, _ = letterbox_image(img, (384, 512))
    assert out.shape == (384, 512, 3) and out.dtype == np.uint8
    assert np.array_equal(out, _letterbox_reference(img, (384, 512)))
