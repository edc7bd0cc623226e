"""A tiny deterministic generation writes well-formed BOP files (training/generate.py)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.eval.bop_io import open_dataset
from training.lmo import camera_K, load_camera


@pytest.fixture(scope="module")
def generated(tmp_path_factory, egl_renderer_factory, lmo_dir: Path) -> Path:
    from training.generate import generate

    egl_renderer_factory(8, 8, camera_K(load_camera(lmo_dir)))  # skip early without EGL
    out = tmp_path_factory.mktemp("syn")
    generate(out, "train", frames=2, seed=7, lmo_dir=lmo_dir)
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


def test_generation_is_deterministic(generated, tmp_path, lmo_dir: Path) -> None:
    from training.generate import generate

    generate(tmp_path, "train", frames=2, seed=7, lmo_dir=lmo_dir)
    a = (generated / "000000" / "scene_gt.json").read_text()
    b = (tmp_path / "train" / "000000" / "scene_gt.json").read_text()
    assert a == b
    da = cv2.imread(str(generated / "000000/depth/000001.png"), cv2.IMREAD_UNCHANGED)
    db = cv2.imread(str(tmp_path / "train/000000/depth/000001.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(da, db)


def test_the_service_reads_it_as_a_bop_dataset(generated, lmo_dir: Path) -> None:
    ds = open_dataset(generated.parent, "train")  # models_eval/ was copied beside the split
    assert ds.models_info == {
        int(k): v
        for k, v in json.loads((lmo_dir / "models_eval" / "models_info.json").read_text()).items()
    }
    assert ds.scene_ids == [0] and ds.image_ids(0) == [0, 1]
    assert np.allclose(ds.K(0, 1), camera_K(load_camera(lmo_dir)))
    for im_id in (0, 1):
        gts = ds.gt(0, im_id)
        assert gts and all(g.px_count_visib is not None for g in gts)
        assert all(ds.mask_visib_path(0, im_id, k).exists() for k in range(len(gts)))
        depth = ds.depth_mm(0, im_id)
        assert depth is not None and depth.shape == (480, 640)
