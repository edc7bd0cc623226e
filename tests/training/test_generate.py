"""A tiny deterministic generation writes well-formed BOP files, in both shadings
(training/generate.py)."""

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


def _files(split: Path) -> dict[str, bytes]:
    return {str(p.relative_to(split)): p.read_bytes() for p in split.rglob("*") if p.is_file()}


def test_phong_is_the_default_shading(generated, tmp_path, lmo_dir: Path) -> None:
    from training.generate import generate

    generate(tmp_path, "train", frames=2, seed=7, lmo_dir=lmo_dir, shading="phong")
    assert _files(tmp_path / "train") == _files(generated)  # every file, byte for byte


def test_pbr_renders_the_same_layouts_as_a_valid_split(generated, tmp_path, lmo_dir) -> None:
    from training.generate import generate

    generate(tmp_path, "train", frames=2, seed=7, lmo_dir=lmo_dir, shading="pbr")
    split = tmp_path / "train"
    ds = open_dataset(tmp_path, "train")
    assert ds.scene_ids == [0] and ds.image_ids(0) == [0, 1]
    phong, pbr = _files(generated), _files(split)
    assert sorted(phong) == sorted(pbr)
    # the frame's own random stream is untouched: same poses and masks, other colours
    assert pbr["000000/scene_gt.json"] == phong["000000/scene_gt.json"]
    assert all(pbr[k] == phong[k] for k in phong if k.startswith("000000/mask_visib/"))
    for im in (0, 1):
        a = cv2.imread(str(generated / f"000000/rgb/{im:06d}.jpg")).astype(int)
        b = cv2.imread(str(split / f"000000/rgb/{im:06d}.jpg")).astype(int)
        assert b.shape == (480, 640, 3) and 10 < b.mean() < 245
        assert np.abs(a - b).mean() > 2
        assert ds.depth_mm(0, im) is not None and ds.gt(0, im)


def test_shading_is_checked(tmp_path, lmo_dir: Path) -> None:
    from training.generate import generate

    with pytest.raises(ValueError, match="shading"):
        generate(tmp_path, "train", frames=1, seed=0, lmo_dir=lmo_dir, shading="raytraced")


def test_gradient_sky_is_a_seamless_panorama() -> None:
    from training.textures import gradient_sky

    sky = gradient_sky(np.random.default_rng(3), 64, 32)
    assert sky.shape == (32, 64, 3) and sky.dtype == np.uint8
    # blurred around the seam: the two edge columns differ no more than neighbouring ones
    seam = np.abs(sky[:, 0].astype(int) - sky[:, -1]).max()
    assert seam <= np.abs(np.diff(sky.astype(int), axis=1)).max() + 1


def test_distractors_are_drawn_at_their_size(egl_renderer_factory, lmo_dir: Path) -> None:
    """The distractor primitives (3-16 cm) show in the frames and occlude like objects: over a
    few dense frames some pixels carry a distractor's id (100 + j) at the objects' distance."""
    from training.generate import FrameGenerator

    egl_renderer_factory(8, 8, camera_K(load_camera(lmo_dir)))  # skip early without EGL
    gen = FrameGenerator("dense", lmo_dir=lmo_dir)
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    render = gen.r.render

    def spy(draws, light, **kw):  # type: ignore[no-untyped-def]
        out = render(draws, light, **kw)
        if len(draws) > 1 and kw.get("need_color", True):
            seen.append((out[2], out[1]))
        return out

    gen.r.render = spy  # type: ignore[method-assign]
    for i in range(4):
        gen.make(np.random.default_rng([3, i]))
    ids = np.concatenate([inst[inst >= 100] for inst, _ in seen])
    assert ids.size > 500, "no distractor pixels in 4 dense frames"
    depths = np.concatenate([d[inst >= 100] for inst, d in seen])
    assert 0.2 < float(np.median(depths)) < 2.5  # metres, like the objects
