"""Decode request images: RGB (PNG/JPEG, 8-bit) and depth (16-bit PNG or .npy in metres).

Every failure is a typed input error naming the request field; nothing here crashes on
arbitrary bytes. Sizes are checked from the header before the pixels are inflated.
"""

from __future__ import annotations

import io
import math
import numbers
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from service.errors import CameraError, DepthError, ImageDecodeError, PayloadTooLarge, echo
from service.io.camera import Camera, parse_camera
from service.io.image_headers import HeaderError, ImageHeader, read_header, sniff_format

__all__ = [
    "Camera",
    "DepthImage",
    "decode_depth",
    "decode_rgb",
    "decoded_bytes",
    "parse_camera",
]

# Depth beyond this is no sensor reading: it is treated as invalid (0), like NaN, so that a
# finite but absurd value (1e35 m) never reaches the solvers.
MAX_DEPTH_MM = 1e6
# Peak bytes per pixel while decoding (what the decode budget reserves): RGB is decoded as BGR
# and copied once to RGB; depth holds the decoded samples, two float32 maps and masks.
RGB_BYTES_PER_PIXEL = 6
DEPTH_BYTES_PER_PIXEL = 12  # plus the bytes of one decoded sample (2 for PNG, 4-8 for .npy)

# Keep the pixels as stored (no EXIF rotation): intrinsics are calibrated for the sensor
# layout, and the header size checked first must be the size decoded. Colour images are
# converted by the codec (gray, palette, CMYK -> BGR; alpha dropped); depth is read as is.
_IMREAD_COLOUR = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
_IMREAD_RAW = cv2.IMREAD_UNCHANGED | cv2.IMREAD_IGNORE_ORIENTATION


@dataclass(frozen=True, eq=False)
class DepthImage:
    """A depth map in millimetres along the camera z axis.

    depth_mm: float32 (H, W), 0 where the depth is invalid (missing, NaN, Inf, negative).
    source: what it was decoded from ("png16" in sensor units, "npy" in metres).
    """

    depth_mm: np.ndarray
    source: Literal["png16", "npy"]


def decode_rgb(data: bytes, *, field: str = "rgb", max_pixels: int) -> np.ndarray:
    """Decode an 8-bit PNG or JPEG into an RGB image.

    Args:
        data: the encoded bytes; the format is sniffed from the magic bytes.
        field: the request field, named in every error.
        max_pixels: the largest width * height accepted, checked from the header.

    Returns:
        uint8 (H, W, 3), channels in R, G, B order. Gray is repeated to three channels;
        alpha is dropped.

    Raises:
        ImageDecodeError: empty, corrupt, truncated, not PNG/JPEG, or 16-bit.
        PayloadTooLarge: more than max_pixels pixels.
    """
    header = _checked_header(data, field=field, max_pixels=max_pixels, error=ImageDecodeError)
    if header.bit_depth > 8:
        raise ImageDecodeError(
            f"{field}: {header.bit_depth}-bit {header.format.upper()} is not supported for "
            "colour images; send 8-bit PNG or JPEG",
            field=field,
        )
    bgr = _imdecode(data, header, _IMREAD_COLOUR, field=field, error=ImageDecodeError)
    if bgr.dtype != np.uint8 or bgr.ndim != 3 or bgr.shape[2] != 3:
        raise ImageDecodeError(
            f"{field}: decoded to {bgr.dtype} {bgr.shape}, expected 8-bit colour", field=field
        )
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_depth(
    data: bytes,
    *,
    field: str = "depth",
    expected_hw: tuple[int, int],
    max_pixels: int,
    depth_scale_mm: float,
) -> DepthImage:
    """Decode a depth map into millimetres.

    Args:
        data: a single-channel 16-bit PNG in sensor units, or a 2-D float32/float64 .npy
            in metres (loaded without pickle).
        field: the request field, named in every error.
        expected_hw: (height, width) of the RGB image the depth must match, pixels.
        max_pixels: the largest height * width accepted, checked from the header.
        depth_scale_mm: millimetres per PNG depth unit (BOP's depth_scale); unused for .npy.

    Returns:
        DepthImage with depth_mm float32 (H, W); NaN, Inf, negative values and values over
        ``MAX_DEPTH_MM`` become 0.

    Raises:
        DepthError: wrong format, dtype, channel count or shape; corrupt data.
        PayloadTooLarge: more than max_pixels pixels.
        CameraError: depth_scale_mm not finite and > 0.
    """
    if isinstance(depth_scale_mm, bool) or not (
        isinstance(depth_scale_mm, numbers.Real) and math.isfinite(depth_scale_mm)
    ):
        raise CameraError(
            "camera.depth_scale_mm must be a finite number", field="camera.depth_scale_mm"
        )
    if depth_scale_mm <= 0:
        raise CameraError("camera.depth_scale_mm must be > 0", field="camera.depth_scale_mm")
    if isinstance(data, bytearray | memoryview):
        data = bytes(data)
    if not isinstance(data, bytes):
        raise DepthError(f"{field}: expected bytes, got {type(data).__name__}", field=field)
    with np.errstate(over="ignore", invalid="ignore"):  # out-of-range values become 0 below
        if sniff_format(data) == "npy":
            depth_m = _load_npy_depth(data, field=field, max_pixels=max_pixels)
            depth_mm = depth_m.astype(np.float32) * np.float32(1000.0)
            source: Literal["png16", "npy"] = "npy"
        else:
            units = _decode_png16(data, field=field, max_pixels=max_pixels)
            depth_mm = units.astype(np.float32) * np.float32(depth_scale_mm)
            source = "png16"
    if depth_mm.shape != tuple(expected_hw):
        h, w = depth_mm.shape
        raise DepthError(
            f"{field}: depth is {h}x{w} (HxW) but the RGB image is "
            f"{expected_hw[0]}x{expected_hw[1]}",
            field=field,
        )
    with np.errstate(invalid="ignore"):
        depth_mm[~(depth_mm >= 0) | (depth_mm > MAX_DEPTH_MM)] = 0.0  # NaN fails >= 0
    depth_mm.setflags(write=False)
    return DepthImage(depth_mm=depth_mm, source=source)


def _checked_header(
    data: bytes, *, field: str, max_pixels: int, error: type[ImageDecodeError | DepthError]
) -> ImageHeader:
    if not isinstance(data, bytes | bytearray | memoryview):
        raise error(f"{field}: expected bytes, got {type(data).__name__}", field=field)
    if len(data) == 0:
        raise error(f"{field}: empty image", field=field)
    try:
        header = read_header(bytes(data))
    except HeaderError as exc:
        raise error(f"{field}: {exc}", field=field) from None
    if header.pixels > max_pixels:
        raise PayloadTooLarge(
            f"{field}: image is {header.width}x{header.height} = {header.pixels} pixels, "
            f"over the limit of {max_pixels}",
            field=field,
        )
    return header


def _imdecode(
    data: bytes,
    header: ImageHeader,
    flags: int,
    *,
    field: str,
    error: type[ImageDecodeError | DepthError],
) -> np.ndarray:
    try:
        pixels = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    except (cv2.error, ValueError, MemoryError) as exc:
        raise error(
            f"{field}: could not decode {header.format.upper()}: {echo(str(exc), 200)}",
            field=field,
        ) from None
    if pixels is None:
        raise error(f"{field}: corrupt or truncated {header.format.upper()}", field=field)
    if pixels.shape[:2] != (header.height, header.width):
        raise error(
            f"{field}: decoded size {pixels.shape[1]}x{pixels.shape[0]} differs from the "
            f"header's {header.width}x{header.height}",
            field=field,
        )
    return pixels


def _decode_png16(data: bytes, *, field: str, max_pixels: int) -> np.ndarray:
    header = _checked_header(data, field=field, max_pixels=max_pixels, error=DepthError)
    if header.format != "png" or header.bit_depth != 16 or header.channels != 1:
        what = (
            "JPEG"
            if header.format == "jpeg"
            else f"{header.bit_depth}-bit {header.channels}-channel PNG"
        )
        raise DepthError(
            f"{field}: depth must be a single-channel 16-bit PNG (sensor units) or a float "
            f".npy (metres), got {what}",
            field=field,
        )
    units = _imdecode(data, header, _IMREAD_RAW, field=field, error=DepthError)
    if units.dtype != np.uint16 or units.ndim != 2:
        raise DepthError(f"{field}: decoded to {units.dtype} {units.shape}", field=field)
    return units


def _npy_header(data: bytes) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype from a ``.npy`` header; raises (numpy's many types) when malformed."""
    buf = io.BytesIO(data)
    version = np.lib.format.read_magic(buf)
    if version == (1, 0):
        shape, _fortran, dtype = np.lib.format.read_array_header_1_0(buf)
    elif version == (2, 0):
        shape, _fortran, dtype = np.lib.format.read_array_header_2_0(buf)
    else:
        raise ValueError(f"unsupported .npy version {version}")
    return tuple(shape), np.dtype(dtype)


def decoded_bytes(rgb: bytes, depth: bytes | None, *, max_pixels: int) -> int:
    """The peak memory decoding these images will take, read from their headers alone.

    An image whose header cannot be read, or that is over ``max_pixels``, counts 0: the
    decoder refuses it by that same header before inflating anything.
    """
    total = 0
    try:
        pixels = read_header(bytes(rgb)).pixels
        total += RGB_BYTES_PER_PIXEL * pixels if pixels <= max_pixels else 0
    except HeaderError:
        pass
    if depth is None:
        return total
    try:
        if sniff_format(depth) == "npy":
            shape, dtype = _npy_header(depth)
            pixels, sample = math.prod(shape), dtype.itemsize
        else:
            header = read_header(bytes(depth))
            pixels, sample = header.pixels, max(1, header.bit_depth // 8) * header.channels
    except Exception:  # malformed: refused by the decoder, which says why
        return total
    return total + ((DEPTH_BYTES_PER_PIXEL + sample) * pixels if pixels <= max_pixels else 0)


def _load_npy_depth(data: bytes, *, field: str, max_pixels: int) -> np.ndarray:
    try:
        shape, dtype = _npy_header(data)
    except Exception as exc:  # numpy raises ValueError, SyntaxError, EOFError, ... on bad headers
        raise DepthError(f"{field}: corrupt .npy header: {echo(str(exc))}", field=field) from None
    if dtype.kind != "f" or dtype.itemsize not in (4, 8):
        raise DepthError(
            f"{field}: .npy depth must be float32 or float64 metres, got {dtype}", field=field
        )
    if len(shape) != 2:
        raise DepthError(f"{field}: .npy depth must be 2-D (H, W), got shape {shape}", field=field)
    if shape[0] * shape[1] > max_pixels:
        raise PayloadTooLarge(
            f"{field}: depth is {shape[1]}x{shape[0]} = {shape[0] * shape[1]} pixels, over the "
            f"limit of {max_pixels}",
            field=field,
        )
    try:
        depth_m = np.load(io.BytesIO(data), allow_pickle=False)
    except Exception as exc:  # truncated data: ValueError / EOFError
        raise DepthError(f"{field}: corrupt .npy: {echo(str(exc))}", field=field) from None
    return np.asarray(depth_m)
