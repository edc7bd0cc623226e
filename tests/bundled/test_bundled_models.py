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
# each pipeline must get right; as shipped (pretrained detector and kp2d, round 4/5) they get 2/20
# (lmo-rgb) and 9/20 (lmo-rgbd), and the bars leave one instance of slack for other CPUs'
# floating point. Four frames are a small sample: the 150-frame test splits in the model cards
# are the accuracy figures (there lmo-rgb went from 11.6% to 15.1% ADD(-S) and lmo-rgbd from
# 40.3% to 45.4% with these models).
MIN_FOUND = {"lmo-rgb": 0.05, "lmo-rgbd": 0.40}


def frames() -> list[tuple[str, dict]]:
    gt = json.loads((EXAMPLES / "gt.json").read_text())
    return list(gt["frames"].items())


def test_the_bundled_store_loads_with_both_pipelines() -> None:
    store = load_store(STORE, onnx_session_factory(1, 1))
    assert store.default_pipeline == "lmo-rgb"
    assert {"lmo-rgb", "lmo-rgbd"} <= set(store.pipelines)
    assert store.models["lmo-kp2d"].manifest.kind == "keypoints2d"
    assert store.models["lmo-kp3d"].manifest.kind == "keypoints3d"
    objects = store.object_sets["lmo"].objects
    assert sorted(objects) == [1, 5, 6, 8, 9, 10, 11, 12]
    for path in STORE.glob("models/*/*/model.onnx"):
        assert path.stat().st_size <= 20 * 1024 * 1024, path


@pytest.mark.slow
@pytest.mark.parametrize("pipeline", ["lmo-rgb", "lmo-rgbd"])
def test_pipelines_find_the_objects_of_the_example_frames(pipeline: str) -> None:
    # no warm-up: it calls all nine models of the store at every batch size, which only
    # latency needs
    runner = InProcessPipeline(
        STORE, pipeline, onnx={"intra_op_threads": 1}, batching={"warmup": False}
    )
    objects = runner.pipeline.objects.objects
    camera = json.loads((EXAMPLES / "camera.json").read_text())
    found = total = 0
    try:
        for name, frame in frames():
            rgb = (EXAMPLES / name).read_bytes()
            depth = (EXAMPLES / frame["depth"]).read_bytes()
            result, _ = runner.estimate_bytes(rgb, depth, camera)
            for gt in frame["objects"]:
                if gt["visib_fract"] < 0.3:
                    continue
                total += 1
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
                if errs and min(errs) < FOUND_AT * obj.diameter_mm:
                    found += 1
    finally:
        runner.close()
    assert total >= 10
    assert found / total >= MIN_FOUND[pipeline], f"{pipeline}: found {found} of {total}"
