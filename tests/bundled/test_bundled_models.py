"""The shipped models: they load through the store and find the objects of the shipped frames.

``examples/`` holds held-out synthetic RGB-D frames (another seed than training) with ground
truth. The bars below are regression bars for the models as shipped, stated in ADD(-S) terms;
the models' accuracy on the full held-out split is in their MODEL_CARD.md.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.geometry.metrics import add_or_adds
from service.inprocess import InProcessPipeline
from service.store.loader import load_store, onnx_session_factory

ROOT = Path(__file__).resolve().parents[2]
STORE = ROOT / "model_store"
EXAMPLES = ROOT / "examples"

# a pose is correct when its ADD(-S) is under this fraction of the object's diameter (the
# papers' 10% criterion)
FOUND_AT = 0.1
# the least fraction of the 20 ground-truth instances (visib_fract >= 0.3) of the example frames
# each pipeline must get right, and the largest median over them of the best pose's ADD(-S) /
# diameter (no pose: infinite). As shipped (detector round 8 at score threshold 0.2, the
# compiled PnP with its POSIT seed) they get 4/20, median 0.50 d (lmo-rgb: kp2d round 7),
# 2/20, 1.10 d (lmo-pvnet round 5, the FPS keypoints; round 3 had 2/20, 1.09 d, round 2
# 1/20, 1.96 d), 16/20, 0.008 d (lmo-rgbd:
# lmo-nocs round 6 + ICP; 17/20 with round 5), 9/20, 0.13 d (lmo-kp3d), 14/20, 0.020 d
# (lmo-dense round 3 + ICP; round 2 had 13/20, 0.021 d) and 1/20, 0.46 d (lmo-rgb-nocs:
# lmo-nocs round 6 by PnP, no depth; 0.40 d with the SQPnP seed of session 8);
# the bars leave one instance of slack (none where that would leave no bar) and ~25% on the
# median for other CPUs' floating point.
# Four frames are a small sample: the 150-frame test splits in the model cards are the figures.
MIN_FOUND = {
    "lmo-rgb": 0.15,
    "lmo-rgb-nocs": 0.05,
    "lmo-pvnet": 0.05,
    "lmo-rgbd": 0.75,
    "lmo-kp3d": 0.40,
    "lmo-dense": 0.65,
}
MAX_MEDIAN = {
    "lmo-rgb": 0.63,
    "lmo-rgb-nocs": 0.57,
    "lmo-pvnet": 1.36,
    "lmo-rgbd": 0.01,
    "lmo-kp3d": 0.16,
    "lmo-dense": 0.025,
}


def frames() -> list[tuple[str, dict]]:
    gt = json.loads((EXAMPLES / "gt.json").read_text())
    return list(gt["frames"].items())


def test_the_bundled_store_loads_with_every_lmo_pipeline() -> None:
    store = load_store(STORE, onnx_session_factory(1, 1))
    assert store.default_pipeline == "lmo-rgb"
    assert set(MIN_FOUND) <= set(store.pipelines)
    kinds = {"lmo-kp2d": "keypoints2d", "lmo-kp3d": "keypoints3d", "lmo-pvnet": "vectorfield"}
    for name, kind in {**kinds, "lmo-nocs": "nocs", "lmo-dense": "densepose"}.items():
        assert store.models[name].manifest.kind == kind
    objects = store.object_sets["lmo"].objects
    assert sorted(objects) == [1, 5, 6, 8, 9, 10, 11, 12]
    for path in STORE.glob("models/*/*/model.onnx"):
        assert path.stat().st_size <= 20 * 1024 * 1024, path


@pytest.mark.slow
@pytest.mark.parametrize("pipeline", sorted(MIN_FOUND))
def test_pipelines_find_the_objects_of_the_example_frames(pipeline: str) -> None:
    # no warm-up: it calls all eleven models of the store at every batch size, which only
    # latency needs
    runner = InProcessPipeline(
        STORE, pipeline, onnx={"intra_op_threads": 1}, batching={"warmup": False}
    )
    objects = runner.pipeline.objects.objects
    camera = json.loads((EXAMPLES / "camera.json").read_text())
    rel: list[float] = []  # per instance: the best pose's ADD(-S) / diameter (inf: none)
    try:
        for name, frame in frames():
            rgb = (EXAMPLES / name).read_bytes()
            depth = (EXAMPLES / frame["depth"]).read_bytes()
            result, _ = runner.estimate_bytes(rgb, depth, camera)
            for gt in frame["objects"]:
                if gt["visib_fract"] < 0.3:
                    continue
                obj = objects[gt["obj_id"]]
                R_gt = np.asarray(gt["R"], float).reshape(3, 3)
                t_gt = np.asarray(gt["t_mm"], float)
                errs = [
                    add_or_adds(
                        p.R_cam_from_obj,
                        p.t_cam_from_obj_m * 1000.0,
                        R_gt,
                        t_gt,
                        obj.pts_obj_mm,
                        symmetric=obj.symmetric,
                    )
                    for p in result.poses
                    if p.object_id == gt["obj_id"]
                ]
                rel.append(min(errs) / obj.diameter_mm if errs else np.inf)
    finally:
        runner.close()
    total, found = len(rel), int(np.sum(np.array(rel) < FOUND_AT))
    median = float(np.median(rel))
    assert total >= 10
    print(f"{pipeline}: found {found} of {total}, median ADD(-S) {median:.3f} d")
    assert found / total >= MIN_FOUND[pipeline], f"{pipeline}: found {found} of {total}"
    assert median <= MAX_MEDIAN[pipeline], f"{pipeline}: median ADD(-S) {median:.3f} d"


def test_lmo_rgb_nocs_solves_from_rgb_alone() -> None:
    """The NOCS model behind lmo-rgbd, solved by PnP: no depth needed, and none used."""
    runner = InProcessPipeline(
        STORE, "lmo-rgb-nocs", onnx={"intra_op_threads": 1}, batching={"warmup": False}
    )
    name, frame = frames()[0]
    rgb = (EXAMPLES / name).read_bytes()
    depth = (EXAMPLES / frame["depth"]).read_bytes()
    camera = json.loads((EXAMPLES / "camera.json").read_text())
    try:
        assert runner.pipeline.needs_depth is False
        alone, _ = runner.estimate_bytes(rgb, None, camera)
        given, _ = runner.estimate_bytes(rgb, depth, camera)
    finally:
        runner.close()
    assert alone.poses and {p.solver.method for p in alone.poses} == {"nocs_pnp_ransac_lm"}
    assert [p.t_cam_from_obj_m.tolist() for p in alone.poses] == [
        p.t_cam_from_obj_m.tolist() for p in given.poses
    ]
