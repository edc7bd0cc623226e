"""Fixture model stores: one pipeline per pose kind, with graphs that encode a known pose.

One scene (``H`` x ``W``, camera ``K``) holds one box-shaped object ``OBJECT_ID`` at the pose
``R_TRUE``, ``T_TRUE_MM``; every pose model of :func:`build_store` answers with outputs from which
the service must recover that pose.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from service.geometry.backproject import backproject_depth, sample_points
from service.geometry.transforms import box_keypoints_mm, project_points, quat_xyzw_from_matrix
from service.kinds.registry import pose_kind
from service.pipeline.preprocess import crop_window, letterbox_params
from service.testing.onnx_graphs import (
    DetectorAnswer,
    constant_model,
    densepose_model,
    end2end_detector,
    ssd_detector,
    yolov8_detector,
)

KINDS = ("keypoints2d", "vectorfield", "keypoints3d", "densepose", "nocs")
H, W = 480, 640
K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
CAMERA = {"fx": 572.4114, "fy": 573.57043, "cx": 325.2611, "cy": 242.04899, "depth_scale": 1.0}
DET_INPUT = (320, 320)
CROP = 64
NUM_POINTS = 128
PADDING = 1.2
OBJECT_ID = 7
# off-centre on purpose: the box centre is not the object origin (checks the NOCS convention)
BOX_MM = {
    "min_x": -30.0,
    "min_y": -30.0,
    "min_z": -10.0,
    "size_x": 80.0,
    "size_y": 60.0,
    "size_z": 40.0,
}
BOX_CENTRE_MM = np.array([10.0, 0.0, 10.0])
DIAMETER_MM = float(np.linalg.norm([80.0, 60.0, 40.0]))
R_TRUE = cv2.Rodrigues(np.array([0.3, -0.5, 0.2]))[0]
T_TRUE_MM = np.array([30.0, -20.0, 600.0])


@dataclass(frozen=True)
class Scenario:
    store: Path
    rgb_png: bytes
    depth_png: bytes
    camera: dict[str, float]
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_mm: np.ndarray
    box_xyxy: np.ndarray


def scene_images() -> tuple[bytes, bytes, np.ndarray]:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), int(T_TRUE_MM[2]), np.uint16)  # a wall at the object's depth
    return _png(rgb), _png(depth), depth.astype(np.float32)


def _png(image: np.ndarray) -> bytes:
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise RuntimeError(f"cv2 cannot encode a {image.dtype} {image.shape} image as PNG")
    return png.tobytes()


def box_surface_points(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points spread over the surface of the fixture object's box, object frame, mm."""
    rng = np.random.default_rng(seed)
    lo = np.array([BOX_MM["min_x"], BOX_MM["min_y"], BOX_MM["min_z"]])
    size = np.array([BOX_MM["size_x"], BOX_MM["size_y"], BOX_MM["size_z"]])
    pts = lo + rng.uniform(0.0, 1.0, (n, 3)) * size
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = lo[axis] + rng.integers(0, 2, n) * size[axis]
    return pts


def object_depth_png() -> bytes:
    """A 16-bit depth PNG (mm) of the fixture object's box surface at the true pose, 0 elsewhere."""
    pts_cam = box_surface_points(400_000, seed=2) @ R_TRUE.T + T_TRUE_MM
    uv = np.rint(pts_cam[:, :2] / pts_cam[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]])
    u, v = uv[:, 0].astype(np.int64), uv[:, 1].astype(np.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    depth = np.full((H, W), np.inf)
    np.minimum.at(depth, (v[inside], u[inside]), pts_cam[inside, 2])
    depth[~np.isfinite(depth)] = 0
    return _png(np.rint(depth).astype(np.uint16))


def detection_box() -> tuple[np.ndarray, np.ndarray]:
    """The box in detector-input pixels, and the image box the service will map it back to."""
    corners = project_points(box_keypoints_mm(BOX_MM)[:8], R_TRUE, T_TRUE_MM, K)
    box_img = np.array([*corners.min(axis=0) - 4, *corners.max(axis=0) + 4])
    lb = letterbox_params((H, W), DET_INPUT)
    box_in = np.array(
        [
            box_img[0] * lb.scale + lb.pad_x,
            box_img[1] * lb.scale + lb.pad_y,
            box_img[2] * lb.scale + lb.pad_x,
            box_img[3] * lb.scale + lb.pad_y,
        ]
    )
    return box_in, lb.to_image_xyxy(box_in[None])[0]


_Specs = dict[str, tuple[list[int], str]]  # tensor name -> (shape, dtype)


def _manifest(
    name: str, role: str, kind: str, inputs: _Specs, outputs: _Specs, **pre: Any
) -> dict[str, Any]:
    def spec(d: _Specs) -> list[dict[str, Any]]:
        return [{"name": n, "shape": s, "dtype": dt} for n, (s, dt) in d.items()]

    return {
        "name": name,
        "role": role,
        "kind": kind,
        "inputs": spec(inputs),
        "outputs": spec(outputs),
        "classes": [OBJECT_ID],
        "preprocess": {"input_size": pre.pop("input_size"), "crop_padding": PADDING, **pre},
        "batching": {"max_batch_size": 4, "max_delay_ms": 2.0, "queue_size": 64},
    }


def _write(root: Path, rel: str, obj: dict[str, Any]) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1))


# the scene's detector in each detector kind's form: its graph and its outputs
_DETECTORS: dict[str, tuple[Callable[[Path, DetectorAnswer], Path], _Specs]] = {
    "yolov8": (yolov8_detector, {"output0": ([-1, 5, 16], "float32")}),
    "end2end": (
        end2end_detector,
        {
            "boxes": ([-1, 8, 4], "float32"),
            "scores": ([-1, 8], "float32"),
            "labels": ([-1, 8], "int64"),
        },
    ),
    "ssd": (
        ssd_detector,
        {
            "box_deltas": ([-1, 16, 4], "float32"),
            "class_logits": ([-1, 16, 1], "float32"),
            "anchors": ([-1, 16, 4], "float32"),
        },
    ),
}


def write_detector(folder: Path, kind: str = "yolov8") -> Path:
    """The scene's detector (the object's box, class 0) in the form of detector kind ``kind``,
    as the store model ``folder.name``: ``folder/1/model.onnx`` and ``folder/manifest.json``."""
    graph, outputs = _DETECTORS[kind]
    box_in, _ = detection_box()
    graph(folder / "1/model.onnx", DetectorAnswer(DET_INPUT, box_in[None], [0]))
    images = {"images": ([-1, 3, *DET_INPUT], "float32")}
    manifest = _manifest(folder.name, "detector", kind, images, outputs, input_size=list(DET_INPUT))
    _write(folder, "manifest.json", manifest)
    return folder


def _pose_outputs(
    kind: str, box_img: np.ndarray, depth_mm: np.ndarray, kps_mm: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The constant outputs that encode the scene's pose for ``kind``; the keypoint kinds
    predict ``kps_mm`` (default: the object set's box keypoints)."""
    kps_mm = box_keypoints_mm(BOX_MM) if kps_mm is None else kps_mm
    k = len(kps_mm)
    window = crop_window(box_img, PADDING)
    s = CROP
    if kind == "keypoints2d":
        uv = project_points(kps_mm, R_TRUE, T_TRUE_MM, K)
        return {
            "keypoints": window.to_crop_norm(uv)[None].astype(np.float32),
            "confidence": np.full((1, k), 0.9, np.float32),
        }
    if kind == "vectorfield":
        kp_map = window.to_crop_norm(project_points(kps_mm, R_TRUE, T_TRUE_MM, K)) * s
        jj, ii = np.meshgrid(np.arange(s), np.arange(s))
        centre = kp_map[-1]
        mask = ((jj - centre[0]) ** 2 + (ii - centre[1]) ** 2 <= (s / 5) ** 2).astype(np.float32)
        vec = np.zeros((2 * k, s, s), np.float32)
        for i, (x, y) in enumerate(kp_map):
            dx, dy = x - jj, y - ii
            n = np.maximum(np.hypot(dx, dy), 1e-6)
            vec[2 * i], vec[2 * i + 1] = dx / n, dy / n
        return {"mask": mask[None], "vectors": vec[None]}
    pts_m = backproject_depth(depth_mm, K, 1.0, box_xyxy=box_img)
    c = sample_points(pts_m, NUM_POINTS, seed=0).astype(np.float64).mean(axis=0)
    if kind == "keypoints3d":
        kp_cam_m = (kps_mm @ R_TRUE.T + T_TRUE_MM) / 1000.0
        return {
            "keypoints": (kp_cam_m - c)[None].astype(np.float32),
            "confidence": np.full((1, k), 0.8, np.float32),
        }
    if kind == "nocs":
        jj, ii = np.meshgrid(np.arange(s), np.arange(s))
        u = window.x0 + jj * window.side / s
        v = window.y0 + ii * window.side / s
        z = float(T_TRUE_MM[2])
        p_cam = np.stack(
            [(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], np.full_like(u, z)], axis=-1
        )
        p_obj = (p_cam - T_TRUE_MM) @ R_TRUE  # R^T (p - t), row-wise
        nocs = ((p_obj - BOX_CENTRE_MM) / DIAMETER_MM + 0.5).transpose(2, 0, 1)
        nocs = nocs.astype(np.float32)
        centre = np.array([s / 2, s / 2])
        mask = ((jj - centre[0]) ** 2 + (ii - centre[1]) ** 2 <= (s / 4) ** 2).astype(np.float32)
        return {"nocs": nocs[None], "mask": mask[None]}
    raise ValueError(kind)


_OUT_SPECS = {
    "keypoints2d": {"keypoints": [-1, 1, 9, 2], "confidence": [-1, 1, 9]},
    "vectorfield": {"mask": [-1, 1, CROP, CROP], "vectors": [-1, 1, 18, CROP, CROP]},
    "keypoints3d": {"keypoints": [-1, 1, 9, 3], "confidence": [-1, 1, 9]},
    "densepose": {
        "rotation": [-1, 1, NUM_POINTS, 4],
        "translation": [-1, 1, NUM_POINTS, 3],
        "confidence": [-1, 1, NUM_POINTS],
    },
    "nocs": {"nocs": [-1, 1, 3, CROP, CROP], "mask": [-1, 1, CROP, CROP]},
}


def _densepose_graph(
    path: Path,
    depth_mm: np.ndarray,
    box_img: np.ndarray,
    confidence: np.ndarray,
    uv_weights: tuple[float, float] | None = None,
) -> Path:
    """The scene's densepose graph: every point's pose is the true one (``densepose_model``)."""
    pts_m = backproject_depth(depth_mm, K, 1.0, box_xyxy=box_img)
    c = sample_points(pts_m, NUM_POINTS, seed=0).astype(np.float64).mean(axis=0)
    quat = quat_xyzw_from_matrix(R_TRUE)[None]
    return densepose_model(
        path, CROP, NUM_POINTS, quat, T_TRUE_MM / 1000.0 - c, confidence, uv_weights=uv_weights
    )


def _write_pipeline(root: Path, name: str, model: str, kind: str, *, default: bool) -> None:
    _write(
        root,
        f"pipelines/{name}.json",
        {
            "name": name,
            "default": default,
            "detector": "det",
            "pose_model": model,
            "object_set": "test",
            "description": f"fixture pipeline of kind {kind}",
        },
    )


# the points_uv fixture's confidence per point: 0.1 + wu * u + wv * v (u, v: crop pixels)
UV_WEIGHTS = (0.25 / CROP, 0.5 / CROP)
UV_BASE_CONFIDENCE = 0.1


def write_densepose_uv(root: Path) -> str:
    """Add to the store ``root`` (from :func:`build_store`) a densepose model that also takes
    ``points_uv``, its confidence ``UV_BASE_CONFIDENCE + UV_WEIGHTS . (u, v)`` per point, and
    its pipeline; returns the pipeline's name."""
    _, _, depth_mm = scene_images()
    _, box_img = detection_box()
    name = "pose-densepose-uv"
    conf = np.full(NUM_POINTS, UV_BASE_CONFIDENCE)
    _densepose_graph(root / f"models/{name}/1/model.onnx", depth_mm, box_img, conf, UV_WEIGHTS)
    inputs: _Specs = {
        "image": ([-1, 3, CROP, CROP], "float32"),
        "points": ([-1, NUM_POINTS, 3], "float32"),
        "points_uv": ([-1, NUM_POINTS, 2], "float32"),
    }
    outputs = {n: (s, "float32") for n, s in _OUT_SPECS["densepose"].items()}
    manifest = _manifest(
        name, "pose", "densepose", inputs, outputs, input_size=[CROP, CROP], num_points=NUM_POINTS
    )
    _write(root, f"models/{name}/manifest.json", manifest)
    _write_pipeline(root, "test-densepose-uv", name, "densepose", default=False)
    return "test-densepose-uv"


def build_store(
    root: Path, kinds: tuple[str, ...] = KINDS, model_keypoints_mm: np.ndarray | None = None
) -> Scenario:
    """A store with a detector and one pipeline ``test-<kind>`` per kind, all on one scene.
    ``model_keypoints_mm`` (K, 3): the keypoint kinds' models predict these instead of the
    object set's box keypoints and declare them in their manifests (``keypoints_mm``)."""
    rgb_png, depth_png, depth_mm = scene_images()
    _, box_img = detection_box()
    write_detector(root / "models/det")
    for kind in kinds:
        name = f"pose-{kind}"
        inputs = {"image": ([-1, 3, CROP, CROP], "float32")}
        extra: dict[str, Any] = {}
        if kind in ("keypoints3d", "densepose"):
            inputs["points"] = ([-1, NUM_POINTS, 3], "float32")
            extra["num_points"] = NUM_POINTS
        path = root / f"models/{name}/1/model.onnx"
        if kind == "densepose":
            conf = np.linspace(0.1, 0.6, NUM_POINTS)
            conf[17] = 0.95
            _densepose_graph(path, depth_mm, box_img, conf)
        else:
            outs = _pose_outputs(kind, box_img, depth_mm, model_keypoints_mm)
            constant_model(path, {n: ["B", *s[0][1:]] for n, s in inputs.items()}, outs)
        manifest = _manifest(
            name,
            "pose",
            kind,
            inputs,
            {n: (s, "float32") for n, s in _OUT_SPECS[kind].items()},
            input_size=[CROP, CROP],
            **extra,
        )
        if model_keypoints_mm is not None and pose_kind(kind).keypoints is not None:
            manifest["keypoints_mm"] = {str(OBJECT_ID): model_keypoints_mm.tolist()}
        _write(root, f"models/{name}/manifest.json", manifest)
        _write_pipeline(root, f"test-{kind}", name, kind, default=kind == kinds[0])
    pts = box_surface_points(2000, seed=1).astype(np.float32)
    (root / "objects/test/points").mkdir(parents=True, exist_ok=True)
    np.save(root / "objects/test/points/obj_000007.npy", pts)
    _write(
        root,
        "objects/test/objects.json",
        {
            "name": "test",
            "objects": [
                {
                    "id": OBJECT_ID,
                    "name": "widget",
                    "diameter_mm": DIAMETER_MM,
                    "box_mm": BOX_MM,
                    "keypoints_mm": box_keypoints_mm(BOX_MM).tolist(),
                    "points": "points/obj_000007.npy",
                }
            ],
        },
    )
    return Scenario(root, rgb_png, depth_png, dict(CAMERA), R_TRUE, T_TRUE_MM, box_img)
