"""MODEL_CARD.md of the imported Objectron models (written by ``training.import_objectron``)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import onnx

NOTICE = """\
MediaPipe Objectron models and the SSD-MobileNetV2 Open Images detector of the MediaPipe
Objectron solution. Copyright 2020 The MediaPipe Authors.
Licensed under the Apache License, Version 2.0 (LICENSE beside this file); you may not use these
files except in compliance with the License. Distributed on an "AS IS" BASIS, WITHOUT WARRANTIES
OR CONDITIONS OF ANY KIND, either express or implied.

Modified by the Sextant authors: converted from TFLite to ONNX with tflite2onnx 0.4.1, batch
axis made dynamic, float16 weights kept as float16 behind a Cast, and output nodes added that
rename, reorder and rescale the outputs (training/objectron_graphs.py)."""

COMMAND = (
    "pip install -e '.[import]' && python -m training.import_objectron --store model_store  "
    "# or: make import-objectron"
)


def _latency_ms(model: onnx.ModelProto, input_name: str, shape: tuple[int, ...]) -> float:
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random(shape, dtype=np.float32)
    sess.run(None, {input_name: x})
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        sess.run(None, {input_name: x})
        times.append((time.perf_counter() - t0) * 1000.0)
    return float(np.median(times))


def _size_mb(model: onnx.ModelProto) -> float:
    return len(model.SerializeToString()) / 1e6


def _sources(sources: dict[str, str]) -> str:
    return "\n".join(f"- `{name}`: sha256 `{digest}`" for name, digest in sources.items())


def _errors(errors: dict[str, float], units: dict[str, str]) -> str:
    rows = [f"| `{k}` | {v:.3g} | {units.get(k, '')} |" for k, v in errors.items()]
    return "\n".join(["| output | max abs difference | unit |", "|---|---|---|", *rows])


def pose_card(
    c: Any, sources: dict[str, str], errors: dict[str, float], model: onnx.ModelProto
) -> str:
    from training.import_objectron import PACKAGE, POSE_SIZE, VERSION

    b1 = _latency_ms(model, "image", (1, 3, POSE_SIZE, POSE_SIZE))
    b8 = _latency_ms(model, "image", (8, 3, POSE_SIZE, POSE_SIZE))
    return f"""# objectron-{c.name}

MediaPipe Objectron's **{c.name}** landmark model (`{c.tflite}`), converted to ONNX: for a
square crop around any {c.name} it predicts where the 9 keypoints of the object's 3D bounding box
project (the box centre and its 8 corners). Trained by Google on real photographs of the
Objectron dataset (AR-session videos with annotated 3D boxes); nobody here trained it. Category
level: it knows {c.name}s in general, not one {c.name}. Served by the pipeline
`objectron-{c.name}` (detector `objectron-detector`, object set `objectron`, object id
{c.object_id}); contract `keypoints2d` in docs/model-contracts.md.

## Source

- npm package `{PACKAGE}@{VERSION}` (Apache-2.0), fetched with `npm pack`
{_sources(sources)}
- Reproduce: `{COMMAND}`

## Graph

- Input `image` [B,3,{POSE_SIZE},{POSE_SIZE}]: RGB in [0, 1] (manifest: scale 1/255, mean 0,
  std 1); the crop is a square of 1.5 x the box's longer side, as MediaPipe scales its rect.
- Outputs `keypoints` [B,1,9,2]: the 9 points in crop-normalised units (Objectron's crop pixels
  / {POSE_SIZE}), reordered to the store's order (8 corners, x slowest, then the centre);
  `confidence` [B,1,9]: the model's box-presence score (a sigmoid) for all 9 points.
- ONNX opset 11, dynamic batch axis, {_size_mb(model):.1f} MB (float16 weights).
- onnxruntime, this machine (2 shared cores, intra_op_num_threads=2): batch 1 {b1:.1f} ms,
  batch 8 {b8:.1f} ms.

## Conversion error

onnxruntime vs the TFLite reference interpreter (ai-edge-litert) on two crops of scikit-image's
`coffee` photograph (stored, with the reference outputs, in `verification.npz`; the test
tests/bundled/test_objectron.py repeats the comparison without TFLite):

{_errors(errors, {"keypoints": "crop px", "keypoints_batch_vs_single": "crop-normalised"})}

## What it does and does not do

- Does: 9 projected box keypoints of a {c.name} ({c.about} is the typical size the object set
  assumes), from RGB alone; the service fits a box of free proportions to them (EPnP + LM) and
  scales it by the request's `size_m`, the depth image, or the typical size, in that order.
- Does not: know the object's size (one RGB image fixes a pose only up to scale: a translation
  assumes the `size_m` of the response); tell one {c.name} from another; handle more than one
  object per crop (one set of keypoints per crop); detect: the detector or the request's
  `boxes` give the crops. Objectron's video tracking and temporal smoothing are not used: each
  request is a single frame. Trained on phone videos of {c.name}s, mostly upright; other
  views or heavy occlusion give poor keypoints. The box's y axis is the object's up axis.

## Licence

Apache-2.0 (LICENSE beside this file).

```
{NOTICE}
```
"""


def detector_card(
    sources: dict[str, str],
    errors: dict[str, float],
    labels: list[str],
    categories: Sequence[Any],
    model: onnx.ModelProto,
) -> str:
    from training.import_objectron import DET_SIZE, DETECTOR_ASSET, PACKAGE, VERSION

    b1 = _latency_ms(model, "images", (1, 3, DET_SIZE, DET_SIZE))
    b4 = _latency_ms(model, "images", (4, 3, DET_SIZE, DET_SIZE))
    mapping = "; ".join(f"{', '.join(c.labels)} -> {c.name} (id {c.object_id})" for c in categories)
    units = {"box_deltas": "anchor units", "class_logits": "logit", "box_px": "input px"}
    return f"""# objectron-detector

The 2D detector of MediaPipe's Objectron solution: an SSD-MobileNetV2 trained by Google on Open
Images v4 (`{DETECTOR_ASSET}`, packed inside the npm package's assets file), converted to
ONNX. Shared by the four `objectron-*` pipelines; contract `ssd` in docs/model-contracts.md.

## Source

- npm package `{PACKAGE}@{VERSION}` (Apache-2.0), fetched with `npm pack`; the TFLite file sits
  inside `objectron_solution_packed_assets.data` at the offsets its loader script lists
{_sources(sources)}
- Reproduce: `{COMMAND}`

## Graph

- Input `images` [B,3,{DET_SIZE},{DET_SIZE}]: RGB in [-1, 1] (scale 1/255, mean 0.5, std 0.5).
  MediaPipe stretches the image to {DET_SIZE} x {DET_SIZE}; the service letterboxes it (grey
  padding), which the model tolerates.
- The model's {len(labels) - 1} Open Images classes (plus background): {", ".join(labels[1:])}.
  Kept as the service's classes: {mapping}. An anchor counts for a category only where the
  category's label is its best of all {len(labels) - 1} (as MediaPipe's TensorsToDetections
  labels an anchor with its single best class), so a Bottle is not a weak cup.
- Outputs `box_deltas` [B,1917,4] (dx, dy, dw, dh in anchor units: the TF Object Detection API's
  encodings divided by its scales 10, 10, 5, 5), `class_logits` [B,1917,{len(categories)}]
  (before the sigmoid; -1e4 where the anchor's best class is another), `anchors` [B,1917,4]
  (cx, cy, w, h in input pixels: MediaPipe's SsdAnchorsCalculator options for this model,
  `training/ssd_anchors.py`). The service decodes: sigmoid, score >= 0.4, OpenCV NMS at IoU 0.4.
- ONNX opset 11, dynamic batch axis, {_size_mb(model):.1f} MB (float16 weights).
- onnxruntime, this machine (2 shared cores, intra_op_num_threads=2): batch 1 {b1:.1f} ms,
  batch 4 {b4:.1f} ms.

## Conversion error

onnxruntime vs the TFLite reference interpreter on scikit-image's `coffee` photograph,
letterboxed, and its mirror image (`verification.npz`; tests/bundled/test_objectron.py repeats
the comparison without TFLite):

{_errors(errors, units)}

## What it does and does not do

- Does: boxes of mugs and coffee cups, footwear, chairs and cameras in ordinary photographs.
- Does not: find small objects well (300 x 300 input: an object under ~40 px in a VGA image is
  often missed; give its box in the request's `boxes` instead); it is the 2016-era
  SSD-MobileNetV2, not a modern detector; its scores on a good detection are often only
  0.5-0.6.

## Licence

Apache-2.0 (LICENSE beside this file).

```
{NOTICE}
```
"""
