"""At most ``max_instances`` detections per object reach the pose stage: the best-scored ones."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from service.errors import ManifestError
from service.kinds.detect import Detections
from service.pipeline.runner import PoseQuery
from service.runtime import Runtime
from service.testing.stores import OBJECT_ID, K, Scenario
from tests.conftest import make_settings

BOXES = np.array([[100, 100, 180, 170], [300, 200, 380, 260], [400, 50, 470, 120]], float)
SCORES = np.array([0.5, 0.9, 0.7])


def _store(
    scenario: Scenario,
    tmp_path: Path,
    *,
    per_object: int | None = None,
    pipeline_cap: int | None = None,
) -> Path:
    root = tmp_path / "store"
    shutil.copytree(scenario.store, root)
    objects = root / "objects/test/objects.json"
    doc = json.loads(objects.read_text())
    if per_object is not None:
        doc["objects"][0]["max_instances"] = per_object
    objects.write_text(json.dumps(doc))
    if pipeline_cap is not None:
        p = root / "pipelines/test-keypoints2d.json"
        man = json.loads(p.read_text())
        man["max_instances_per_object"] = pipeline_cap
        p.write_text(json.dumps(man))
    return root


def _crop_scores(root: Path, max_detections: int = 50) -> list[float]:
    rt = Runtime(make_settings(root, batching={"warmup": False}))
    pipeline = rt.pipeline("test-keypoints2d")
    row = pipeline.detector.manifest.classes.index(OBJECT_ID)
    det = Detections(BOXES, SCORES, np.full(3, row, np.int64))
    q = PoseQuery(
        rgb=np.zeros((480, 640, 3), np.uint8),
        K=K,
        deadline=time.monotonic() + 5,
        max_detections=max_detections,
    )
    return [c.score for c in pipeline.crops(q, det)]


def test_without_a_cap_every_detection_is_kept(scenario: Scenario, tmp_path: Path) -> None:
    assert _crop_scores(_store(scenario, tmp_path)) == [0.9, 0.7, 0.5]


def test_the_object_sets_max_instances_keeps_the_best_scored(
    scenario: Scenario, tmp_path: Path
) -> None:
    assert _crop_scores(_store(scenario, tmp_path, per_object=1)) == [0.9]
    assert _crop_scores(_store(scenario, tmp_path / "2", per_object=2)) == [0.9, 0.7]


def test_the_pipeline_setting_overrides_the_object_set(scenario: Scenario, tmp_path: Path) -> None:
    root = _store(scenario, tmp_path, per_object=1, pipeline_cap=2)
    assert _crop_scores(root) == [0.9, 0.7]
    assert _crop_scores(root, max_detections=1) == [0.9]  # the request's limit still holds


def test_a_cap_below_one_is_refused_at_load(scenario: Scenario, tmp_path: Path) -> None:
    root = _store(scenario, tmp_path, per_object=0)
    with pytest.raises(ManifestError) as info:
        Runtime(make_settings(root, batching={"warmup": False}))
    assert info.value.field == "objects.0.max_instances"
