"""The I/O edge: decoding request images and intrinsics, fetching image URLs safely."""

from service.io.camera import Camera, parse_camera
from service.io.images import DepthImage, decode_depth, decode_rgb

__all__ = ["Camera", "DepthImage", "decode_depth", "decode_rgb", "parse_camera"]
