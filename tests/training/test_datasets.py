"""The training sets read a BOP split with the service's reader and crop as the service does."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the training sets need the [train] extra's torch")

from service.geometry.transforms import box_keypoints_mm, project_points  # noqa: E402
from service.pipeline.preprocess import crop_and_resize, crop_window  # noqa: E402
from training import datasets  # noqa: E402
from training.bop_write import Annotation, SceneWriter  # noqa: E402
from training.crops import box_points, normalise  # noqa: E402
from training.datasets import Cache, DetectorSet, PoseSet, build_cache, jitter_box  # noqa: E402
from training.lmo import models_info  # noqa: E402

K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
T_MM = np.array([20.0, -10.0, 600.0])


def _split(root: Path) -> Path:
    """A one-frame BOP split under ``root``: one object instance, 60 x 70 px, 600 mm away."""
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    depth = np.zeros((480, 640), np.uint16)
    mask = np.zeros((480, 640), bool)
    mask[200:260, 330:400] = True
    depth[mask] = 600
    writer = SceneWriter(root / "train" / "000000")
    writer.add(0, rgb, depth, K, [Annotation(1, R, T_MM, mask, mask)], jpeg_quality=95)
    writer.close()
    return root / "train"


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Cache:
    root = tmp_path_factory.mktemp("bop")
    return Cache(build_cache(_split(root), root / "cache"))


def test_cache_is_built_once_by_side_by_side_builders(
    cache: Cache, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two trainings starting on one split: one writes the cache, the other waits for it (they
    used to write the same memory-mapped files at once and one died of SIGBUS)."""
    split = _split(tmp_path)
    writes: list[int] = []
    real = datasets._write_cache

    def slow_write(*args: object) -> None:
        writes.append(threading.get_ident())
        time.sleep(0.2)  # long enough for the other builder to arrive while this one writes
        real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(datasets, "_write_cache", slow_write)
    out = tmp_path / "cache"
    with ThreadPoolExecutor(2) as pool:
        dirs = list(pool.map(lambda _: build_cache(split, out), range(2)))
    assert dirs == [out, out] and len(writes) == 1
    assert np.array_equal(Cache(out).rgb, cache.rgb)


def test_cache_holds_the_frame_and_instance(cache: Cache) -> None:
    assert cache.rgb.shape == (1, 480, 640, 3) and cache.depth[0, 230, 350] == 600
    assert (cache.inst[0] == 1).sum() == 60 * 70
    row = cache.instances[0]
    assert row["cls"] == 0 and row["px_visib"] == 60 * 70 and row["visib"] == 1.0
    assert row["bbox_visib"].tolist() == [330, 200, 70, 60]  # BOP x, y, w, h
    assert np.allclose(row["t_mm"], T_MM) and np.allclose(cache.K[0], K)


def test_pose_crop_is_the_service_crop_to_the_bit(cache: Cache, lmo_dir: Path) -> None:
    ds = PoseSet(cache, 64, 1.2, 64, augment=False, mask_size=16, lmo_dir=lmo_dir)
    item = ds[0]
    box_xyxy = (330.0, 200.0, 400.0, 260.0)
    window = crop_window(box_xyxy, 1.2)
    served = normalise(crop_and_resize(np.asarray(cache.rgb[0]), window, 64))
    assert np.array_equal(item["image"].numpy(), served)
    # keypoint targets are the projected box keypoints in the service's crop coordinates
    kp_px = project_points(box_keypoints_mm(models_info(lmo_dir)[1]), R, T_MM, K)
    assert np.allclose(window.to_image_px(item["kp2d"].numpy()), kp_px, atol=1e-3)
    assert item["mask"].shape == (16, 16) and item["mask"].sum() > 100
    pts, c, _, _ = box_points(np.asarray(cache.depth[0]), K, np.array(box_xyxy), 64)
    assert np.allclose(item["points"].numpy(), pts) and item["point_on_obj"].all()
    # 3D targets: the keypoints in the camera frame, metres, minus the points' centroid
    kp_cam_m = (box_keypoints_mm(models_info(lmo_dir)[1]) @ R.T + T_MM) / 1000.0
    assert np.allclose(item["kp3d"].numpy(), kp_cam_m - c, atol=1e-6)


def test_jitter_keeps_an_xyxy_box_near_the_original() -> None:
    box = np.array([330.0, 200.0, 400.0, 260.0])
    assert np.allclose(jitter_box(np.random.default_rng(0), box, 0.0), box)
    j = jitter_box(np.random.default_rng(1), box, 0.15)
    assert j[0] < j[2] and j[1] < j[3] and np.abs(j - box).max() < 40


def test_detector_set_letterboxes_the_visible_box(cache: Cache) -> None:
    image, boxes = DetectorSet(cache, (256, 320), augment=False)[0]
    assert tuple(image.shape) == (3, 256, 320)
    s = 0.5  # 640 x 480 into 320 x 256: scale 0.5, 8 px padding above and below
    assert np.allclose(boxes.numpy(), [[0, 330 * s, 200 * s + 8, 400 * s, 260 * s + 8]])


def test_nocs_targets_fit_back_to_the_pose_in_the_service(cache: Cache, lmo_dir: Path) -> None:
    """The NOCS targets of a crop, given to the service's solver as a 16 x 16 map of a 64 px
    crop with the frame's depth, give back the true pose, and so do they without the depth
    (PnP): training and service agree on the cell pixels and the NOCS box."""
    from service.kinds.solve import CropContext, solve_nocs
    from service.store.manifest import SolverSettings
    from service.store.objects import ObjectModel

    item = PoseSet(cache, 64, 1.2, 0, augment=False, mask_size=16, nocs=True, lmo_dir=lmo_dir)[0]
    valid = item["nocs_valid"].numpy()
    assert valid.shape == (16, 16) and valid.sum() > 100
    assert np.array_equal(item["nocs"].numpy(), item["nocs_sym"].numpy())  # ape: no symmetry
    info = models_info(lmo_dir)[1]
    box = {k: info[k] for k in ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")}
    obj = ObjectModel(1, "ape", info["diameter"], box, box_keypoints_mm(info), (), ())
    window = crop_window((330.0, 200.0, 400.0, 260.0), 1.2)
    depth = np.asarray(cache.depth[0]).astype(np.float32)
    ctx = CropContext(window, obj, K, SolverSettings(), 64, depth_mm=depth)
    sol = solve_nocs({"nocs": item["nocs"].numpy(), "mask": valid}, ctx)
    assert np.allclose(sol.R_cam_from_obj, R, atol=1e-6)
    assert np.allclose(sol.t_cam_from_obj_mm, T_MM, atol=1e-3)
    # and from the cells' pixels alone (RGB pipelines: nocs_solver "pnp")
    rgb_ctx = CropContext(window, obj, K, SolverSettings(nocs_solver="pnp"), 64)
    sol = solve_nocs({"nocs": item["nocs"].numpy(), "mask": valid}, rgb_ctx)
    assert sol.method == "nocs_pnp_ransac_lm"
    assert np.allclose(sol.R_cam_from_obj, R, atol=1e-4)
    assert np.allclose(sol.t_cam_from_obj_mm, T_MM, atol=0.05)


def test_dense_targets_solve_back_to_the_pose_in_the_service(cache: Cache, lmo_dir: Path) -> None:
    """A dense-pose crop's points_uv are the points' pixels in the service's crop, and the true
    pose written as every point's prediction (the loss's zero) is the service's answer."""
    from service.geometry.transforms import quat_xyzw_from_matrix
    from service.kinds.solve import CropContext, solve_densepose
    from service.store.manifest import SolverSettings
    from service.store.objects import ObjectModel
    from training.train_pose import dense_loss

    ds = PoseSet(cache, 64, 1.2, 64, augment=False, lmo_dir=lmo_dir, points_uv=True)
    item = ds[0]
    box_xyxy = (330.0, 200.0, 400.0, 260.0)
    window = crop_window(box_xyxy, 1.2)
    pts, c, v, u = box_points(np.asarray(cache.depth[0]), K, np.array(box_xyxy), 64)
    uv_image = window.to_image_px(item["points_uv"].numpy() / 64)  # input pixel i: x0 + i*side/S
    assert np.allclose(uv_image, np.stack([u, v], 1), atol=1e-3)
    n = len(pts)
    quat = np.tile(quat_xyzw_from_matrix(R), (n, 1))
    offsets = T_MM / 1000.0 - (pts + c)  # from each point to the object's origin
    info = models_info(lmo_dir)[1]
    box = {k: info[k] for k in ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")}
    obj = ObjectModel(1, "ape", info["diameter"], box, box_keypoints_mm(info), (), ())
    ctx = CropContext(window, obj, K, SolverSettings(), 64, pts_centred_m=pts, centroid_m=c)
    outputs = {"rotation": quat, "translation": offsets, "confidence": np.ones(n)}
    sol = solve_densepose(outputs, ctx)
    assert np.allclose(sol.R_cam_from_obj, R, atol=1e-6)
    assert np.allclose(sol.t_cam_from_obj_mm, T_MM, atol=1e-3)

    # the same prediction has zero pose error in the training loss
    class Exact(torch.nn.Module):
        def forward_raw(self, image, points, points_uv):
            b = len(points)
            q = torch.from_numpy(quat).float().expand(b, 8, n, 4)
            t = torch.from_numpy(offsets).float().expand(b, 8, n, 3)
            return q, t, torch.full((b, 8, n), 5.0), torch.full((b, n), 5.0)

    batch = {k: val[None] for k, val in item.items()}
    _, logs = dense_loss(Exact(), batch)  # type: ignore[arg-type]
    assert logs["err_mm"] < 1e-3 and logs["best_mm"] < 1e-3
