"""The object set and pipelines written by training/build_store.py follow the contract."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from service.geometry.transforms import box_keypoints_mm
from service.store import objects
from training.build_store import N_SURFACE_POINTS, write_object_set, write_pipelines
from training.lmo import OBJ_IDS, all_keypoints_mm, load_mesh, models_info


def test_box_keypoints_order_x_slowest_then_centre(lmo_dir: Path) -> None:
    info = models_info(lmo_dir)[1]
    kp = box_keypoints_mm(info)
    assert kp.shape == (9, 3)
    lo = np.array([info["min_x"], info["min_y"], info["min_z"]])
    hi = lo + np.array([info["size_x"], info["size_y"], info["size_z"]])
    assert np.allclose(kp[0], lo) and np.allclose(kp[7], hi)
    assert np.allclose(kp[1], [lo[0], lo[1], hi[2]])  # z fastest
    assert np.allclose(kp[4], [hi[0], lo[1], lo[2]])  # x slowest
    assert np.allclose(kp[8], (lo + hi) / 2)
    assert np.array_equal(all_keypoints_mm(lmo_dir)[0], kp.astype(np.float32))


def test_object_set_is_well_formed(tmp_path: Path, lmo_dir: Path) -> None:
    path = write_object_set(tmp_path, lmo_dir)
    data = json.loads(path.read_text())
    assert data["name"] == "lmo"
    assert [o["id"] for o in data["objects"]] == list(OBJ_IDS)
    names = [o["name"] for o in data["objects"]]
    assert names == ["ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"]
    for o in data["objects"]:
        pts = np.load(path.parent / o["points"])
        n_vertices = len(load_mesh(o["id"], lmo_dir, sub="models_eval").vertices_mm)
        assert pts.dtype == np.float32 and pts.shape == (min(n_vertices, N_SURFACE_POINTS), 3)
        assert len(o["keypoints_mm"]) == 9
        # the surface sample lies inside the box (mm, object frame)
        b = o["box_mm"]
        lo = np.array([b["min_x"], b["min_y"], b["min_z"]])
        hi = lo + np.array([b["size_x"], b["size_y"], b["size_z"]])
        assert np.all(pts >= lo - 1.0) and np.all(pts <= hi + 1.0)
    syms = {o["name"]: len(o["symmetries_discrete"]) for o in data["objects"]}
    assert syms["eggbox"] >= 1 and syms["glue"] >= 1 and syms["ape"] == 0


def test_service_loads_the_object_set(tmp_path: Path, lmo_dir: Path) -> None:
    write_object_set(tmp_path, lmo_dir)
    loaded = objects.load_object_set(tmp_path / "objects" / "lmo")
    assert sorted(loaded.objects) == list(OBJ_IDS)
    assert loaded.objects[1].pts_obj_mm is not None


def test_exactly_one_default_pipeline(tmp_path: Path) -> None:
    write_pipelines(tmp_path)
    pipes = [json.loads(p.read_text()) for p in (tmp_path / "pipelines").glob("*.json")]
    assert sorted(p["name"] for p in pipes) == ["lmo-rgb", "lmo-rgbd"]
    assert [p["name"] for p in pipes if p["default"]] == ["lmo-rgb"]
    assert {p["pose_model"] for p in pipes} == {"lmo-kp2d", "lmo-kp3d"}


def test_lmo_rgbd_moves_to_nocs_once_it_is_exported(tmp_path: Path) -> None:
    """With lmo-nocs in the store lmo-rgbd runs it, lmo-rgb-nocs runs it from RGB alone, and
    lmo-kp3d keeps a pipeline of its own; the vector-field and dense-pose models get theirs once
    exported."""
    for name in ("lmo-nocs", "lmo-pvnet", "lmo-kp3d", "lmo-dense"):
        (tmp_path / "models" / name).mkdir(parents=True)
    write_pipelines(tmp_path)
    manifests = {
        p["name"]: p
        for p in (json.loads(f.read_text()) for f in (tmp_path / "pipelines").glob("*.json"))
    }
    pipes = {name: p["pose_model"] for name, p in manifests.items()}
    # the RGB-D pipelines refine on the depth unless the request says refine=none
    refined = {n: p["refine"] for n, p in manifests.items() if p.get("refine", "none") != "none"}
    assert refined == {"lmo-rgbd": "icp", "lmo-dense": "icp"}
    assert pipes == {
        "lmo-rgb": "lmo-kp2d",
        "lmo-rgbd": "lmo-nocs",
        "lmo-rgb-nocs": "lmo-nocs",
        "lmo-pvnet": "lmo-pvnet",
        "lmo-kp3d": "lmo-kp3d",
        "lmo-dense": "lmo-dense",
    }
    # the same NOCS model from RGB alone: PnP on its coordinates, no depth needed
    solvers = {n: p["solver"].get("nocs_solver", "umeyama") for n, p in manifests.items()}
    assert solvers["lmo-rgb-nocs"] == "pnp" and solvers["lmo-rgbd"] == "umeyama"
