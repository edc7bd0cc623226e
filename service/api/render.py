"""Draw poses onto the image: projected cuboid, object axes and a label per pose."""

from __future__ import annotations

import cv2
import numpy as np

from service.geometry.transforms import project_points
from service.pipeline.runner import PoseEstimate

# cuboid edges by corner index (x slowest: bit 2 = x, bit 1 = y, bit 0 = z)
_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
_PALETTE = [
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
]


def draw_poses(
    rgb: np.ndarray,
    poses: list[PoseEstimate],
    K: np.ndarray,
    box_sizes_mm: dict[int, float] | None = None,
) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> a copy with each pose drawn.

    ``box_sizes_mm``: smallest box side per object id, for the length of the drawn axes.
    """
    box_sizes_mm = box_sizes_mm or {}
    out = np.ascontiguousarray(rgb.copy())
    h, w = out.shape[:2]
    thick = max(1, round(min(h, w) / 320))
    for pose in poses:
        colour = _PALETTE[pose.object_id % len(_PALETTE)]
        limit = 10 * max(h, w)
        if not np.all(np.isfinite(pose.cuboid_px)) or np.abs(pose.cuboid_px).max() >= limit:
            continue
        pts = np.round(pose.cuboid_px).astype(np.int64)
        for a, b in _EDGES:
            cv2.line(
                out, tuple(map(int, pts[a])), tuple(map(int, pts[b])), colour, thick, cv2.LINE_AA
            )
        t_mm = pose.t_cam_from_obj_m * 1000.0
        axis_len = 0.5 * min(box_sizes_mm.get(pose.object_id, 100.0), 200.0)
        axes = np.array([[0, 0, 0], [axis_len, 0, 0], [0, axis_len, 0], [0, 0, axis_len]], float)
        uv = project_points(axes, pose.R_cam_from_obj, t_mm, K)
        if np.all(np.isfinite(uv)) and np.abs(uv).max() < limit:
            o = tuple(int(v) for v in np.round(uv[0]))
            for i, c in ((1, (255, 0, 0)), (2, (0, 255, 0)), (3, (0, 0, 255))):
                cv2.line(out, o, tuple(int(v) for v in np.round(uv[i])), c, thick + 1, cv2.LINE_AA)
        x1, y1 = int(pose.bbox_xyxy[0]), int(pose.bbox_xyxy[1])
        label = f"{pose.object_name} {pose.confidence:.2f}"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        y_text = max(th + 2, y1 - 2)
        cv2.rectangle(out, (x1, y_text - th - 2), (x1 + tw + 2, y_text + 2), colour, -1)
        cv2.putText(
            out, label, (x1 + 1, y_text), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA
        )
    return out


def encode_png(rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()
