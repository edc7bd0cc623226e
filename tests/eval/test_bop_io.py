"""Tests of service.eval.bop_io and service.eval.ply on hand-built files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from service.errors import InputError
from service.eval.bop_io import (
    ResultRow,
    Target,
    load_targets,
    open_dataset,
    read_results_csv,
    targets_from_gt,
    write_results_csv,
)
from service.eval.ply import load_ply
from tests.eval.synthetic_bop import GTS, K, box_mesh, write_ply_binary


def test_open_dataset_reads_gt_camera_and_info(dataset: Path) -> None:
    ds = open_dataset(dataset)
    assert ds.models_dir.name == "models_eval"
    assert ds.scene_ids == [1, 2]
    assert ds.image_ids(1) == [0, 1]
    gts = ds.gt(1, 1)
    assert [g.obj_id for g in gts] == [1, 1, 2]
    assert [g.visib_fract for g in gts] == [1.0, 0.05, 0.8]
    np.testing.assert_allclose(gts[2].R_cam_from_obj, GTS[4].R)
    np.testing.assert_allclose(gts[2].t_cam_from_obj_mm, GTS[4].t)
    np.testing.assert_allclose(ds.K(1, 0), K)
    assert ds.camera(1, 0) == {"fx": 200.0, "fy": 200.0, "cx": 64.0, "cy": 48.0, "depth_scale": 1.0}
    depth = ds.depth_mm(1, 0)
    assert depth is not None and depth.shape == (96, 128) and depth.max() == 1000.0
    assert ds.image_size(1, 0) == (128, 96)
    assert ds.models_info[2]["symmetries_discrete"]
    assert ds.model(1).faces.shape == (12, 3)


def test_split_folder_itself_and_models_fallback(dataset: Path, tmp_path: Path) -> None:
    ds = open_dataset(dataset / "test")  # scenes directly; models found in the parent
    assert ds.scene_ids == [1, 2]
    root = tmp_path / "ds"
    shutil.copytree(dataset, root)
    (root / "models_eval").rename(root / "models")
    assert open_dataset(root).models_dir.name == "models"
    with pytest.raises(InputError):
        open_dataset(root, split="val")
    shutil.rmtree(root / "models")
    with pytest.raises(InputError):
        open_dataset(root)


def test_targets_from_gt_and_from_file(dataset: Path, tmp_path: Path) -> None:
    ds = open_dataset(dataset)
    tg = targets_from_gt(ds)
    # the obj 1 instance of image 1 that is 5% visible is no target (visib_fract < 0.1)
    assert tg == [
        Target(1, 0, 1, 1),
        Target(1, 0, 2, 1),
        Target(1, 1, 1, 1),
        Target(1, 1, 2, 1),
        Target(2, 3, 1, 1),
    ]
    assert targets_from_gt(ds, visib_min=0.0)[2] == Target(1, 1, 1, 2)
    p = tmp_path / "test_targets_bop19.json"
    p.write_text(json.dumps([{"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 2}]))
    assert load_targets(p) == [Target(1, 1, 1, 2)]
    p.write_text(json.dumps([{"scene_id": 1}]))
    with pytest.raises(InputError):
        load_targets(p)


def test_results_csv_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    rows = [
        ResultRow(
            1,
            2,
            3,
            float(rng.random()),
            rng.normal(size=(3, 3)),
            rng.normal(size=3) * 500,
            0.123456789,
        )
        for _ in range(4)
    ]
    rows.append(ResultRow(48, 7, 15, 0.5, np.eye(3), np.array([1.0, -2.0, 1e-9]), -1.0))
    p = tmp_path / "out" / "res.csv"
    write_results_csv(p, rows)
    assert p.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    back = read_results_csv(p)
    assert len(back) == len(rows)
    for a, b in zip(rows, back, strict=True):
        assert (a.scene_id, a.im_id, a.obj_id, a.score, a.time_s) == (
            b.scene_id,
            b.im_id,
            b.obj_id,
            b.score,
            b.time_s,
        )
        np.testing.assert_array_equal(a.R_cam_from_obj, b.R_cam_from_obj)
        np.testing.assert_array_equal(a.t_cam_from_obj_mm, b.t_cam_from_obj_mm)


def test_results_csv_reads_bop_toolkit_style_numbers(tmp_path: Path) -> None:
    p = tmp_path / "r.csv"
    p.write_text(
        "scene_id,im_id,obj_id,score,R,t,time\n2,3,1,0.9,1 0 0 0 1 0 0 0 1,10.5 -3 800,0.25\n"
    )
    (row,) = read_results_csv(p)
    assert row.obj_id == 1 and row.time_s == 0.25
    np.testing.assert_array_equal(row.t_cam_from_obj_mm, [10.5, -3, 800])


@pytest.mark.parametrize(
    "body",
    [
        "scene_id,im_id,obj_id,score,R,t\n",
        "scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,1 0 0,1 2 3,1\n",
        "scene_id,im_id,obj_id,score,R,t,time\n1,2,x,0.5,1 0 0 0 1 0 0 0 1,1 2 3,1\n",
    ],
)
def test_results_csv_errors(tmp_path: Path, body: str) -> None:
    p = tmp_path / "bad.csv"
    p.write_text(body)
    with pytest.raises(InputError):
        read_results_csv(p)


def test_ply_ascii_and_binary_agree(tmp_path: Path) -> None:
    v, f = box_mesh()
    write_ply_binary(tmp_path / "b.ply", v, f)
    lines = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(v)}",
        "property float x",
        "property float y",
        "property float z",
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "element face 6",
        "property list uchar int vertex_indices",
        "end_header",
    ]
    lines += [f"{x} {y} {z} 10 20 30" for x, y, z in v]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines += ["4 " + " ".join(map(str, q)) for q in quads]  # quads: fan-triangulated
    (tmp_path / "a.ply").write_text("\n".join(lines) + "\n")
    a, b = load_ply(tmp_path / "a.ply"), load_ply(tmp_path / "b.ply")
    np.testing.assert_allclose(a.vertices_mm, b.vertices_mm)
    assert a.faces.shape == b.faces.shape == (12, 3)
    assert a.colors is not None and a.colors[0].tolist() == [10, 20, 30]
    assert b.colors is None


def test_ply_errors(tmp_path: Path) -> None:
    p = tmp_path / "x.ply"
    p.write_text("not a ply\n")
    with pytest.raises(InputError):
        load_ply(p)
    with pytest.raises(InputError):
        load_ply(tmp_path / "missing.ply")


def test_lmo_models_eval_binary_ply(lmo_dir: Path) -> None:
    models_eval = lmo_dir / "models_eval"
    info = json.loads((models_eval / "models_info.json").read_text())
    mesh = load_ply(models_eval / "obj_000010.ply")
    assert mesh.faces.shape[1] == 3 and len(mesh.vertices_mm) > 100
    assert mesh.faces.max() < len(mesh.vertices_mm) and mesh.normals is None
    extent = mesh.vertices_mm.max(axis=0) - mesh.vertices_mm.min(axis=0)
    np.testing.assert_allclose(
        extent, [info["10"][k] for k in ("size_x", "size_y", "size_z")], rtol=0.02
    )


def test_lmo_models_ascii_ply_with_normals_and_colours(lmo_dir: Path) -> None:
    info = json.loads((lmo_dir / "models" / "models_info.json").read_text())
    mesh = load_ply(lmo_dir / "models" / "obj_000001.ply")
    assert mesh.normals is not None and mesh.normals.shape == mesh.vertices_mm.shape
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-3)
    assert mesh.colors is not None and mesh.colors.dtype == np.uint8
    # the ape is brownish red: red dominates
    assert mesh.colors[:, 0].mean() > mesh.colors[:, 2].mean()
    lo = np.array([info["1"][k] for k in ("min_x", "min_y", "min_z")])
    size = np.array([info["1"][k] for k in ("size_x", "size_y", "size_z")])
    np.testing.assert_allclose(mesh.vertices_mm.min(axis=0), lo, atol=1e-3)
    np.testing.assert_allclose(mesh.vertices_mm.max(axis=0) - lo, size, atol=1e-3)


def test_ply_ascii_face_with_texture_coordinates(tmp_path: Path) -> None:
    text = "\n".join(
        [
            "ply",
            "format ascii 1.0",
            "element vertex 3",
            "property float x",
            "property float y",
            "property float z",
            "element face 1",
            "property list uchar int vertex_indices",
            "property list uchar float texcoord",
            "end_header",
            "0 0 0",
            "1 0 0",
            "0 1 0",
            "3 0 1 2 6 0 0 1 0 0 1",
        ]
    )
    (tmp_path / "t.ply").write_text(text + "\n")
    mesh = load_ply(tmp_path / "t.ply")
    assert mesh.faces.tolist() == [[0, 1, 2]]
