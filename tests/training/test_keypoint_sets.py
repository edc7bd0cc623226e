"""The keypoint sets a pose model trains to: the box's, and PVNet's surface keypoints, which the
store then writes into the model's manifest."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from service.store.manifest import ModelManifest
from training import build_store
from training.lmo import (
    OBJ_IDS,
    all_keypoints_mm,
    farthest_points,
    fps_keypoints_mm,
    load_mesh,
)


def test_farthest_points_spread_from_the_start() -> None:
    # the 8 corners of a cube, a cloud of points near its centre
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    inner = np.random.default_rng(0).uniform(-0.3, 0.3, (200, 3))
    pts = np.vstack([inner, corners])
    got = farthest_points(pts, np.zeros(3), 8)
    assert sorted(map(tuple, got)) == sorted(map(tuple, corners))
    # the first is the farthest from the start; the next ones far from the start too (it
    # counts as taken): not the corner beside it
    far = farthest_points(pts, np.array([0.9, 0.9, 0.9]), 7)
    np.testing.assert_array_equal(far[0], [-1, -1, -1])
    assert [1.0, 1.0, 1.0] not in far.tolist()
    with pytest.raises(ValueError, match="asked"):
        farthest_points(pts[:3], np.zeros(3), 4)


def test_fps_keypoints_lie_on_each_mesh_and_end_with_the_box_centre(lmo_dir: Path) -> None:
    kp = fps_keypoints_mm(lmo_dir)
    box = all_keypoints_mm(lmo_dir)
    assert kp.shape == box.shape == (len(OBJ_IDS), 9, 3)
    np.testing.assert_array_equal(kp[:, -1], box[:, -1])
    for row, oid in enumerate(OBJ_IDS):
        verts = load_mesh(oid, lmo_dir).vertices_mm
        d = np.linalg.norm(verts[None] - kp[row, :8, None].astype(np.float64), axis=2).min(1)
        assert d.max() < 1e-3  # mesh vertices
        spread = np.linalg.norm(kp[row, :8, None] - kp[row, None, :8], axis=2)
        assert spread[~np.eye(8, dtype=bool)].min() > 0.1 * np.ptp(verts, axis=0).max()
    np.testing.assert_array_equal(fps_keypoints_mm(lmo_dir), kp)  # deterministic


def test_a_model_trained_to_fps_keypoints_gets_them_in_its_manifest(
    tmp_path: Path, lmo_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = Path(__file__).resolve().parents[2] / "model_store"
    dest = tmp_path / "models" / "lmo-pvnet"
    (dest / "1").mkdir(parents=True)
    shutil.copy(store / "models/lmo-pvnet/1/model.onnx", dest / "1/model.onnx")
    rec = {"size": 128, "padding": 1.2, "num_points": 0}
    for keypoints in ("box", "fps"):
        path = tmp_path / f"{keypoints}.export.json"
        path.write_text(json.dumps({**rec, "keypoints": keypoints}))
        monkeypatch.setattr(build_store, "record_path", lambda _name, p=path: p)
        man = json.loads(build_store.write_manifest(tmp_path, "lmo-pvnet", lmo_dir).read_text())
        if keypoints == "box":
            assert "keypoints_mm" not in man
            continue
        m = ModelManifest.model_validate(man)
        assert m.keypoints_mm is not None
        want = fps_keypoints_mm(lmo_dir)
        for row, oid in enumerate(OBJ_IDS):
            np.testing.assert_allclose(m.keypoints_mm[oid], want[row], atol=1e-4)
