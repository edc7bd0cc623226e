"""Python client of the Sextant HTTP API: ``SextantClient`` (sync), ``AsyncSextantClient``.

    with SextantClient("http://127.0.0.1:8080") as client:
        result = client.estimate("scene.jpg", camera={"fx": 572.4, "fy": 573.6, "cx": 325.3,
                                                       "cy": 242.0})
        for pose in result.poses:
            print(pose.object_name, pose.R_cam_from_obj, pose.t_cam_from_obj_m)

Images go as ``multipart/form-data``: bytes are sent as they are, paths are read, numpy arrays are
encoded here (uint8 (H, W, 3) RGB -> PNG; uint16 (H, W) depth in sensor units -> 16-bit PNG;
float32/float64 (H, W) depth in metres -> ``.npy``). Errors come back as ``SextantHTTPError``
carrying the RFC 9457 problem document. Network access goes through an httpx transport, so tests
pass ``httpx.ASGITransport(app)`` or ``httpx.MockTransport(handler)``.

The modules: ``clients`` (the two clients), ``encoding`` (request bodies), ``results`` (the parsed
response), ``problems`` (errors).
"""

from service.poses import SolverInfo

from .clients import AsyncSextantClient, SextantClient
from .encoding import (
    ImageInput,
    PoseRequestOptions,
    camera_json,
    encode_depth,
    encode_multipart,
    encode_pose_request,
    encode_rgb,
    pose_form_fields,
)
from .problems import SextantHTTPError, raise_for_problem
from .results import BatchSizes, PipelineInfo, Pose, PoseResult, Timings, parse_pose_response

__all__ = [
    "AsyncSextantClient",
    "BatchSizes",
    "ImageInput",
    "PipelineInfo",
    "Pose",
    "PoseRequestOptions",
    "PoseResult",
    "SextantClient",
    "SextantHTTPError",
    "SolverInfo",
    "Timings",
    "camera_json",
    "encode_depth",
    "encode_multipart",
    "encode_pose_request",
    "encode_rgb",
    "parse_pose_response",
    "pose_form_fields",
    "raise_for_problem",
]
