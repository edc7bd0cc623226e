from __future__ import annotations

import io
import struct

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.errors import CameraError, DepthError, ImageDecodeError, PayloadTooLarge
from service.io.images import decode_depth, decode_rgb
from tests.io.synthetic import npy_bytes, png_bytes, png_header_only

MAX_PIXELS = 4096 * 4096


def _rgb(h: int = 24, w: int = 32, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def _encode(ext: str, image: np.ndarray, params: list[int] | None = None) -> bytes:
    ok, buf = cv2.imencode(ext, image, params or [])
    assert ok
    return buf.tobytes()


def _png_rgb(rgb: np.ndarray) -> bytes:
    return _encode(".png", rgb[:, :, ::-1])


def _patch_jpeg_size(jpeg: bytes, *, width: int, height: int) -> bytes:
    sof = jpeg.index(b"\xff\xc0")
    # SOF0: marker(2) length(2) precision(1) height(2) width(2)
    return jpeg[: sof + 5] + struct.pack(">HH", height, width) + jpeg[sof + 9 :]


# --- RGB -------------------------------------------------------------------------------


def test_png_round_trip_is_exact_and_rgb_ordered() -> None:
    rgb = _rgb()
    out = decode_rgb(_png_rgb(rgb), max_pixels=MAX_PIXELS)
    assert out.dtype == np.uint8 and out.shape == (24, 32, 3)
    np.testing.assert_array_equal(out, rgb)


def test_jpeg_decodes_close_to_the_original_in_rgb_order() -> None:
    rgb = np.zeros((32, 48, 3), np.uint8)
    rgb[..., 0] = 200  # pure-ish red: a BGR/RGB swap would be obvious
    out = decode_rgb(
        _encode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95]), max_pixels=MAX_PIXELS
    )
    assert out.shape == (32, 48, 3)
    assert abs(float(out[..., 0].mean()) - 200) < 5
    assert float(out[..., 2].mean()) < 10


def test_gray_png_becomes_three_equal_channels() -> None:
    gray = _rgb()[:, :, 0]
    out = decode_rgb(_encode(".png", gray), max_pixels=MAX_PIXELS)
    assert out.shape == (24, 32, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], gray)


def test_rgba_png_drops_alpha() -> None:
    rgb = _rgb()
    alpha = np.full(rgb.shape[:2] + (1,), 7, np.uint8)
    bgra = np.concatenate([rgb[:, :, ::-1], alpha], axis=2)
    np.testing.assert_array_equal(decode_rgb(_encode(".png", bgra), max_pixels=MAX_PIXELS), rgb)


def test_gray_alpha_and_low_bit_depth_pngs_decode() -> None:
    ga = png_bytes([bytes([10, 255, 20, 0])], width=2, height=1, bit_depth=8, colour_type=4)
    np.testing.assert_array_equal(decode_rgb(ga, max_pixels=10)[0, :, 0], [10, 20])
    one_bit = png_bytes([bytes([0b10100000])], width=8, height=1, bit_depth=1, colour_type=0)
    assert decode_rgb(one_bit, max_pixels=10).shape == (1, 8, 3)


def test_palette_png_decodes_to_its_colours() -> None:
    palette = bytes([255, 0, 0, 0, 0, 255])  # index 0 red, index 1 blue
    data = png_bytes(
        [bytes([0, 1])], width=2, height=1, bit_depth=8, colour_type=3, palette=palette
    )
    np.testing.assert_array_equal(decode_rgb(data, max_pixels=2)[0], [[255, 0, 0], [0, 0, 255]])


def test_sixteen_bit_png_is_refused_naming_the_field() -> None:
    depthlike = np.full((8, 8), 1000, np.uint16)
    with pytest.raises(ImageDecodeError, match="16-bit") as info:
        decode_rgb(_encode(".png", depthlike), field="image", max_pixels=MAX_PIXELS)
    assert info.value.field == "image"
    assert "image" in info.value.detail


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"hello, I am text",
        b"\x89PNG\r\n\x1a\n" + b"this is not a PNG body at all" * 3,
        b"\xff\xd8\xff" + b"\x00" * 40,
        b"GIF89a" + b"\x00" * 20,
    ],
    ids=["empty", "text", "text-as-png", "jpeg-garbage", "gif"],
)
def test_garbage_is_an_image_decode_error(data: bytes) -> None:
    with pytest.raises(ImageDecodeError) as info:
        decode_rgb(data, field="rgb", max_pixels=MAX_PIXELS)
    assert info.value.field == "rgb"


@pytest.mark.parametrize("ext", [".png", ".jpg"])
@pytest.mark.parametrize("keep", [0.3, 0.7, 0.98])
def test_truncated_images_are_refused(ext: str, keep: float) -> None:
    data = _encode(ext, _rgb(64, 64)[:, :, ::-1])
    with pytest.raises(ImageDecodeError):
        decode_rgb(data[: int(len(data) * keep)], max_pixels=MAX_PIXELS)


def test_corrupt_png_body_is_refused() -> None:
    data = bytearray(_png_rgb(_rgb(64, 64)))
    data[60:90] = b"\x00" * 30  # inside IDAT: the CRC and the zlib stream break
    with pytest.raises(ImageDecodeError):
        decode_rgb(bytes(data), max_pixels=MAX_PIXELS)


def test_png_bomb_is_refused_from_the_header() -> None:
    bomb = png_header_only(width=100_000, height=100_000)
    with pytest.raises(PayloadTooLarge, match="100000x100000") as info:
        decode_rgb(bomb, field="rgb", max_pixels=MAX_PIXELS)
    assert info.value.field == "rgb"


def test_jpeg_bomb_is_refused_from_the_header() -> None:
    jpeg = _encode(".jpg", _rgb(16, 16))
    with pytest.raises(PayloadTooLarge):
        decode_rgb(_patch_jpeg_size(jpeg, width=60_000, height=60_000), max_pixels=MAX_PIXELS)


def test_limit_is_inclusive() -> None:
    data = _png_rgb(_rgb(10, 10))
    assert decode_rgb(data, max_pixels=100).shape == (10, 10, 3)
    with pytest.raises(PayloadTooLarge):
        decode_rgb(data, max_pixels=99)


def test_exif_orientation_is_not_applied() -> None:
    # Intrinsics are for the stored pixel grid, so a non-square JPEG keeps its stored shape.
    out = decode_rgb(_encode(".jpg", _rgb(20, 40)), max_pixels=MAX_PIXELS)
    assert out.shape == (20, 40, 3)


# --- depth -----------------------------------------------------------------------------


def test_png16_depth_is_scaled_to_mm() -> None:
    units = np.array([[0, 1000], [2500, 65535]], np.uint16)
    depth = decode_depth(
        _encode(".png", units), expected_hw=(2, 2), max_pixels=100, depth_scale_mm=0.1
    )
    assert depth.source == "png16"
    assert depth.depth_mm.dtype == np.float32
    np.testing.assert_allclose(depth.depth_mm, [[0, 100], [250, 6553.5]], rtol=1e-6)


def test_npy_depth_in_metres_becomes_mm_and_invalid_becomes_zero() -> None:
    depth_m = np.array([[0.5, np.nan, -1.0], [np.inf, 1.25, 0.0]], np.float32)
    depth = decode_depth(npy_bytes(depth_m), expected_hw=(2, 3), max_pixels=100, depth_scale_mm=1.0)
    assert depth.source == "npy"
    np.testing.assert_allclose(depth.depth_mm, [[500, 0, 0], [0, 1250, 0]])
    assert depth.depth_mm.dtype == np.float32


def test_npy_float64_and_depth_scale_ignored_for_metres() -> None:
    depth_m = np.full((3, 4), 2.0, np.float64)
    depth = decode_depth(npy_bytes(depth_m), expected_hw=(3, 4), max_pixels=100, depth_scale_mm=0.1)
    np.testing.assert_allclose(depth.depth_mm, 2000.0)


def test_depth_is_read_only() -> None:
    depth = decode_depth(
        npy_bytes(np.ones((2, 2), np.float32)), expected_hw=(2, 2), max_pixels=4, depth_scale_mm=1
    )
    with pytest.raises(ValueError):
        depth.depth_mm[0, 0] = 3


@pytest.mark.parametrize(
    "data",
    [
        _encode(".jpg", np.zeros((4, 4, 3), np.uint8)),
        _encode(".png", np.zeros((4, 4), np.uint8)),
        _encode(".png", np.zeros((4, 4, 3), np.uint16)),
        npy_bytes(np.zeros((4, 4), np.uint16)),
        npy_bytes(np.zeros((4, 4, 1), np.float32)),
        b"",
        b"random text",
    ],
    ids=["jpeg", "png8", "png16-rgb", "npy-uint16", "npy-3d", "empty", "text"],
)
def test_wrong_depth_formats_are_depth_errors(data: bytes) -> None:
    with pytest.raises(DepthError) as info:
        decode_depth(data, field="depth", expected_hw=(4, 4), max_pixels=100, depth_scale_mm=1.0)
    assert info.value.field == "depth"


def test_depth_of_another_size_than_the_rgb_is_refused() -> None:
    with pytest.raises(DepthError, match="4x5"):
        decode_depth(
            npy_bytes(np.ones((4, 5), np.float32)),
            expected_hw=(4, 4),
            max_pixels=100,
            depth_scale_mm=1.0,
        )


def test_object_npy_is_refused_without_unpickling() -> None:
    with pytest.raises(DepthError):
        decode_depth(
            _pickled_npy(),
            expected_hw=(1, 1),
            max_pixels=10,
            depth_scale_mm=1.0,
        )


def _pickled_npy() -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.array([[{"a": 1}]], dtype=object), allow_pickle=True)
    return buf.getvalue()


def test_npy_bomb_and_truncation() -> None:
    big = npy_bytes(np.zeros((4, 4), np.float32))
    with pytest.raises(PayloadTooLarge):
        decode_depth(big, expected_hw=(4, 4), max_pixels=15, depth_scale_mm=1.0)
    with pytest.raises(DepthError):
        decode_depth(big[:-8], expected_hw=(4, 4), max_pixels=100, depth_scale_mm=1.0)


def test_png16_depth_bomb_is_refused() -> None:
    bomb = png_header_only(width=50_000, height=50_000, bit_depth=16, colour_type=0)
    with pytest.raises(PayloadTooLarge):
        decode_depth(bomb, expected_hw=(50_000, 50_000), max_pixels=MAX_PIXELS, depth_scale_mm=1)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_depth_scale_is_a_camera_error(scale: float) -> None:
    with pytest.raises(CameraError, match="depth_scale_mm"):
        decode_depth(
            npy_bytes(np.ones((2, 2), np.float32)),
            expected_hw=(2, 2),
            max_pixels=100,
            depth_scale_mm=scale,
        )


# --- property tests --------------------------------------------------------------------

_PREFIXES = st.sampled_from([b"", b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"\x93NUMPY"])


@settings(max_examples=300, deadline=None, derandomize=True)
@given(prefix=_PREFIXES, body=st.binary(max_size=300))
def test_random_bytes_never_crash_rgb(prefix: bytes, body: bytes) -> None:
    try:
        out = decode_rgb(prefix + body, max_pixels=1 << 20)
    except (ImageDecodeError, PayloadTooLarge):
        return
    assert out.dtype == np.uint8 and out.ndim == 3 and out.shape[2] == 3


@settings(max_examples=300, deadline=None, derandomize=True)
@given(prefix=_PREFIXES, body=st.binary(max_size=300))
def test_random_bytes_never_crash_depth(prefix: bytes, body: bytes) -> None:
    try:
        decode_depth(prefix + body, expected_hw=(4, 4), max_pixels=1 << 20, depth_scale_mm=1.0)
    except (DepthError, PayloadTooLarge):
        return


@settings(max_examples=200, deadline=None, derandomize=True)
@given(data=st.data())
def test_mutated_valid_images_never_crash(data: st.DataObject) -> None:
    ext = data.draw(st.sampled_from([".png", ".jpg"]))
    encoded = bytearray(_encode(ext, _rgb(8, 8)))
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(0, len(encoded) - 1))
        encoded[pos] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(encoded)))
    try:
        out = decode_rgb(bytes(encoded[:cut]), max_pixels=1 << 20)
    except (ImageDecodeError, PayloadTooLarge):
        return
    assert out.dtype == np.uint8 and out.shape[2] == 3


@settings(
    max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    gray=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_random_valid_png_round_trips(h: int, w: int, gray: bool, seed: int) -> None:
    rgb = _rgb(h, w, seed)
    if gray:
        rgb = np.repeat(rgb[:, :, :1], 3, axis=2)
        data = _encode(".png", rgb[:, :, 0])
    else:
        data = _png_rgb(rgb)
    np.testing.assert_array_equal(decode_rgb(data, max_pixels=h * w), rgb)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    h=st.integers(1, 30),
    w=st.integers(1, 30),
    scale=st.sampled_from([0.1, 1.0, 0.125]),
    seed=st.integers(0, 2**16),
)
def test_random_depth_round_trips(h: int, w: int, scale: float, seed: int) -> None:
    units = np.random.default_rng(seed).integers(0, 65536, (h, w), dtype=np.uint16)
    png = decode_depth(
        _encode(".png", units), expected_hw=(h, w), max_pixels=h * w, depth_scale_mm=scale
    )
    np.testing.assert_allclose(png.depth_mm, units.astype(np.float64) * scale, rtol=1e-6)
    depth_m = units.astype(np.float32) / 1000.0
    npy = decode_depth(
        npy_bytes(depth_m), expected_hw=(h, w), max_pixels=h * w, depth_scale_mm=scale
    )
    np.testing.assert_allclose(npy.depth_mm, depth_m.astype(np.float64) * 1000.0, rtol=1e-5)


def test_float64_depth_beyond_float32_range_becomes_zero() -> None:
    depth_m = np.array([[1e300, 1.0]], np.float64)
    depth = decode_depth(npy_bytes(depth_m), expected_hw=(1, 2), max_pixels=4, depth_scale_mm=1.0)
    np.testing.assert_array_equal(depth.depth_mm, [[0.0, 1000.0]])


def test_numpy_scalar_depth_scale_is_accepted() -> None:
    units = np.full((2, 2), 10, np.uint16)
    depth = decode_depth(
        _encode(".png", units), expected_hw=(2, 2), max_pixels=4, depth_scale_mm=np.float32(0.5)
    )
    np.testing.assert_allclose(depth.depth_mm, 5.0)
