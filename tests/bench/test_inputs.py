from __future__ import annotations

from pathlib import Path

import pytest

from service.bench.inputs import InputsError, load_inputs


def test_frames_depth_and_camera_are_found(inputs_dir: Path) -> None:
    reqs = load_inputs(inputs_dir, pipeline="test-keypoints3d")
    assert [(r.name, r.has_depth) for r in reqs] == [("other.png", False), ("scene.png", True)]
    body = reqs[1].body
    assert b'name="depth"' in body and b"test-keypoints3d" in body and b'"fx"' in body
    assert reqs[1].content_type.startswith("multipart/form-data; boundary=")
    assert all(not r.has_depth for r in load_inputs(inputs_dir, with_depth=False))


def test_missing_pieces_are_reported(inputs_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(InputsError, match="depth"):
        load_inputs(inputs_dir, with_depth=True)
    (inputs_dir / "camera.json").unlink()
    with pytest.raises(InputsError, match="camera.json"):
        load_inputs(inputs_dir)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputsError, match="no RGB"):
        load_inputs(empty)
