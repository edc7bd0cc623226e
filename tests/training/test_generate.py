"""A tiny deterministic generation writes well-formed BOP files (training/generate.py)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from training.bop_io import load_split
from training.lmo import LMO_DIR

pytestmark = pytest.mark.skipif(not LMO_DIR.exists(), reason="LM-O object data not found")


@pytest.fixture(scope="module")
def generated(tmp_path_factory, egl_renderer_factory):
    from training.generate import generate
    from training.lmo import camera_K, load_camera

    egl_renderer_factory(8, 8, camera_K(load_camera()))  # skip early without EGL
    out = tmp_path_factory.mktemp("syn")
    generate(out, "train", frames=2, seed=7)
    return out / "train"


def test_bop_files_are_well_formed(generated) -> None:
    scene = generated / "000000"
    cams = json.loads((scene / "scene_camera.json").read_text())
    gts = json.loads((scene / "scene_gt.json").read_text())
    infos = json.loads((scene / "scene_gt_info.json").read_text())
    assert sorted(cams) == sorted(gts) == sorted(infos) == ["0", "1"]
    for im in ("0", "1"):
        assert len(cams[im]["cam_K"]) == 9 and cams[im]["depth_scale"] == 1.0
        rgb = cv2.imread(str(scene / "rgb" / f"{int(im):06d}.jpg"))
        depth = cv2.imread(str(scene / "depth" / f"{int(im):06d}.png"), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (480, 640, 3)
        assert depth.dtype == np.uint16 and depth.shape == (480, 640)
        assert len(gts[im]) == len(infos[im]) >= 1
        for k, (gt, info) in enumerate(zip(gts[im], infos[im], strict=True)):
            assert gt["obj_id"] in (1, 5, 6, 8, 9, 10, 11, 12)
            R = np.array(gt["cam_R_m2c"]).reshape(3, 3)
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-6)
            assert 250 < gt["cam_t_m2c"][2] < 2000  # mm
            mask = cv2.imread(str(scene / "mask_visib" / f"{int(im):06d}_{k:06d}.png"), 0)
            assert int((mask > 127).sum()) == info["px_count_visib"]
            assert info["px_count_valid"] <= info["px_count_visib"] <= info["px_count_all"]
            assert 0.0 <= info["visib_fract"] <= 1.0
            assert len(info["bbox_obj"]) == len(info["bbox_visib"]) == 4
            if info["px_count_visib"]:
                # object depth sits near the annotated translation (within the object's size)
                d = depth[mask > 127]
                d = d[d > 0]
                if len(d):
                    assert abs(np.median(d) - gt["cam_t_m2c"][2]) < 150


def test_generation_is_deterministic(generated, tmp_path) -> None:
    from training.generate import generate

    generate(tmp_path, "train", frames=2, seed=7)
    a = (generated / "000000" / "scene_gt.json").read_text()
    b = (tmp_path / "train" / "000000" / "scene_gt.json").read_text()
    assert a == b
    da = cv2.imread(str(generated / "000000/depth/000001.png"), cv2.IMREAD_UNCHANGED)
    db = cv2.imread(str(tmp_path / "train/000000/depth/000001.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(da, db)


def test_load_split_reads_it_back(generated) -> None:
    frames = load_split(generated)
    assert len(frames) == 2
    assert frames[0].K.shape == (3, 3)
    assert all(ins.mask_path.exists() for fr in frames for ins in fr.instances)
