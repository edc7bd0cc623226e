"""Bench inputs: a folder of frames turned into ready-to-send ``/v1/pose`` request bodies.

Layout (that of ``examples/``): RGB images ``*.png`` / ``*.jpg`` / ``*.jpeg``, an optional aligned
depth ``<stem>_depth.png`` (or ``<stem>_depth.npy``, metres) for each, and the intrinsics in
``camera.json`` (BOP style: fx, fy, cx, cy, optional depth_scale, width, height) or per image in
``<stem>_camera.json``. Bodies are encoded once, so the load generator spends no CPU on them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.client import encode_pose_request

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
_NOT_RGB = ("_depth", "_mask", "_camera", "_render")


@dataclass(frozen=True)
class PreparedRequest:
    name: str
    body: bytes
    content_type: str
    has_depth: bool


class InputsError(ValueError):
    """The inputs folder holds no usable frame."""


def _camera_for(folder: Path, stem: str) -> dict[str, Any]:
    for path in (folder / f"{stem}_camera.json", folder / "camera.json"):
        if path.is_file():
            data = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(data, dict):
                raise InputsError(f"{path}: must hold a JSON object")
            return data
    raise InputsError(f"{folder}: no camera.json (or {stem}_camera.json) for {stem}")


def load_inputs(
    folder: Path,
    *,
    pipeline: str | None = None,
    with_depth: bool | None = None,
    options: dict[str, Any] | None = None,
) -> list[PreparedRequest]:
    """Encode every frame of ``folder``; ``with_depth`` None sends depth where there is one."""
    if not folder.is_dir():
        raise InputsError(f"{folder}: not a folder")
    prepared: list[PreparedRequest] = []
    for rgb in sorted(folder.iterdir()):
        if rgb.suffix.lower() not in RGB_SUFFIXES or rgb.stem.endswith(_NOT_RGB):
            continue
        depth = next(
            (p for p in (folder / f"{rgb.stem}_depth{s}" for s in (".png", ".npy")) if p.is_file()),
            None,
        )
        if with_depth is False:
            depth = None
        if with_depth and depth is None:
            raise InputsError(f"{rgb}: depth was asked for but {rgb.stem}_depth.png is missing")
        body, ctype = encode_pose_request(
            rgb.read_bytes(),
            depth.read_bytes() if depth is not None else None,
            camera=_camera_for(folder, rgb.stem),
            pipeline=pipeline,
            **(options or {}),
        )
        prepared.append(PreparedRequest(rgb.name, body, ctype, depth is not None))
    if not prepared:
        raise InputsError(f"{folder}: no RGB images (*.png, *.jpg) found")
    return prepared
