"""Read an image's format and size from its first bytes, before any decoding.

The decoders refuse an image by its header (format, bit depth, pixel count) so that a
decompression bomb is never inflated. The format comes from the magic bytes, never from
the content type the client sent.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

ImageFormat = Literal["png", "jpeg", "npy"]

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI = b"\xff\xd8\xff"
NPY_MAGIC = b"\x93NUMPY"

# PNG colour types (IHDR byte 9) -> channel count.
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}
_PNG_BIT_DEPTHS = {0: {1, 2, 4, 8, 16}, 2: {8, 16}, 3: {1, 2, 4, 8}, 4: {8, 16}, 6: {8, 16}}

# JPEG start-of-frame markers: C0..CF except DHT (C4), JPG (C8) and DAC (CC).
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Markers that stand alone, without a length field.
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
_JPEG_SOS = 0xDA
_JPEG_EOI = b"\xff\xd9"
# Real files have a few dozen segments before the scan; a crafted one of a million tiny
# segments would keep this loop busy for a second.
_JPEG_MAX_SEGMENTS = 4096


class HeaderError(ValueError):
    """The bytes are not a well-formed PNG or JPEG header (message says why)."""


@dataclass(frozen=True)
class ImageHeader:
    """What the header says: format, width and height in pixels, bits per sample, channels."""

    format: Literal["png", "jpeg"]
    width: int
    height: int
    bit_depth: int
    channels: int

    @property
    def pixels(self) -> int:
        return self.width * self.height


def sniff_format(data: bytes) -> ImageFormat | None:
    """Return the format named by the magic bytes, or None when none matches."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SOI):
        return "jpeg"
    if data.startswith(NPY_MAGIC):
        return "npy"
    return None


def read_header(data: bytes) -> ImageHeader:
    """Parse the PNG IHDR or the JPEG SOF segment; raise HeaderError when malformed."""
    fmt = sniff_format(data)
    if fmt == "png":
        return _read_png_header(data)
    if fmt == "jpeg":
        return _read_jpeg_header(data)
    raise HeaderError("not a PNG or JPEG (unrecognised magic bytes)")


def _read_png_header(data: bytes) -> ImageHeader:
    # The first chunk must be IHDR: length 13, then width, height, depth, colour type, ...
    ihdr = data[8:33]
    if len(ihdr) < 25:
        raise HeaderError("truncated PNG header")
    length, ctype = struct.unpack(">I4s", ihdr[:8])
    if ctype != b"IHDR" or length != 13:
        raise HeaderError("PNG does not start with an IHDR chunk")
    width, height, bit_depth, colour_type = struct.unpack(">IIBB", ihdr[8:18])
    if width == 0 or height == 0 or width > 2**31 - 1 or height > 2**31 - 1:
        raise HeaderError(f"PNG has invalid size {width}x{height}")
    if colour_type not in _PNG_CHANNELS or bit_depth not in _PNG_BIT_DEPTHS[colour_type]:
        raise HeaderError(f"PNG has invalid colour type {colour_type} / bit depth {bit_depth}")
    if data.rfind(b"IEND") < 33:
        raise HeaderError("truncated PNG (no IEND chunk)")
    return ImageHeader("png", width, height, bit_depth, _PNG_CHANNELS[colour_type])


def _read_jpeg_header(data: bytes) -> ImageHeader:
    pos = 2
    header: ImageHeader | None = None
    segments = 0
    while pos < len(data):
        segments += 1
        if segments > _JPEG_MAX_SEGMENTS:
            raise HeaderError(f"JPEG has more than {_JPEG_MAX_SEGMENTS} segments before its scan")
        if data[pos] != 0xFF:
            raise HeaderError(f"corrupt JPEG (no marker at byte {pos})")
        while pos < len(data) and data[pos] == 0xFF:  # fill bytes may precede a marker
            pos += 1
        if pos >= len(data):
            break
        marker = data[pos]
        pos += 1
        if marker in _JPEG_STANDALONE:
            continue
        if marker == 0xD9:
            break
        if pos + 2 > len(data):
            break
        (seg_len,) = struct.unpack(">H", data[pos : pos + 2])
        if seg_len < 2 or pos + seg_len > len(data):
            raise HeaderError("truncated JPEG segment")
        if marker in _JPEG_SOF and header is None:
            if seg_len < 8:
                raise HeaderError("truncated JPEG frame header")
            precision, height, width, n_comp = struct.unpack(">BHHB", data[pos + 2 : pos + 8])
            if width == 0 or height == 0:
                raise HeaderError(f"JPEG has invalid size {width}x{height}")
            header = ImageHeader("jpeg", width, height, precision, n_comp)
        if marker == _JPEG_SOS:
            if header is None:
                raise HeaderError("JPEG scan before its frame header")
            # Entropy-coded data stuffs 0xFF as FF 00, so a real FF D9 after the first scan
            # is the end of image; without one the file was cut short.
            if data.find(_JPEG_EOI, pos + seg_len) < 0:
                raise HeaderError("truncated JPEG (no end-of-image marker)")
            return header
        pos += seg_len
    raise HeaderError("truncated JPEG (no frame header and scan)")
