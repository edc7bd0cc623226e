from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from service.io.image_headers import HeaderError, read_header, sniff_format
from tests.io.synthetic import npy_bytes, png_bytes, png_header_only


def _encode(ext: str, image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


def test_sniffing_uses_magic_bytes() -> None:
    assert sniff_format(_encode(".png", np.zeros((2, 2), np.uint8))) == "png"
    assert sniff_format(_encode(".jpg", np.zeros((2, 2), np.uint8))) == "jpeg"
    assert sniff_format(npy_bytes(np.zeros(2))) == "npy"
    assert sniff_format(b"<html>") is None
    assert sniff_format(b"") is None


@pytest.mark.parametrize(
    ("image", "bit_depth", "channels"),
    [
        (np.zeros((5, 7), np.uint8), 8, 1),
        (np.zeros((5, 7, 3), np.uint8), 8, 3),
        (np.zeros((5, 7, 4), np.uint8), 8, 4),
        (np.zeros((5, 7), np.uint16), 16, 1),
    ],
)
def test_png_header(image: np.ndarray, bit_depth: int, channels: int) -> None:
    header = read_header(_encode(".png", image))
    assert (header.format, header.width, header.height) == ("png", 7, 5)
    assert (header.bit_depth, header.channels, header.pixels) == (bit_depth, channels, 35)


def test_jpeg_header_skips_app_segments() -> None:
    header = read_header(_encode(".jpg", np.zeros((9, 13, 3), np.uint8)))
    assert (header.format, header.width, header.height, header.bit_depth) == ("jpeg", 13, 9, 8)


def test_header_of_a_bomb_is_read_without_its_data() -> None:
    header = read_header(png_header_only(width=70_000, height=80_000))
    assert header.pixels == 70_000 * 80_000


@pytest.mark.parametrize(
    "data",
    [
        b"\x89PNG\r\n\x1a\n",
        png_header_only(width=0, height=5),
        png_header_only(width=5, height=5, bit_depth=16, colour_type=3),
        png_bytes([b"\x00"], width=1, height=1, bit_depth=8, colour_type=0)[:-12],
        b"\xff\xd8\xff\xe0\x00\x10JFIF",
        b"\xff\xd8\xff\xda\x00\x08" + b"\x00" * 6,
    ],
    ids=["signature-only", "zero-width", "bad-depth", "no-iend", "jpeg-cut", "scan-first"],
)
def test_malformed_headers(data: bytes) -> None:
    with pytest.raises(HeaderError):
        read_header(data)


def test_a_jpeg_of_countless_tiny_segments_is_refused_quickly() -> None:
    segments = b"\xff\xfe\x00\x02" * 100_000  # empty comments
    data = b"\xff\xd8" + segments + b"\xff\xd9"
    t0 = time.perf_counter()
    with pytest.raises(HeaderError, match="segments"):
        read_header(data)
    assert time.perf_counter() - t0 < 0.5
