"""Tiny ONNX graphs whose outputs encode a known answer (test fixtures only, never shipped).

Every graph reads its batch size from its first input and broadcasts constant per-item outputs
to it, so the service can batch them like real models.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17


@dataclass(frozen=True)
class DetectorAnswer:
    """What a fixture detector finds in every image: boxes in its input pixels, their classes."""

    input_hw: tuple[int, int]
    boxes_in_xyxy: np.ndarray  # (N, 4)
    class_idx: list[int]
    num_classes: int = 1
    score: float = 0.9

    def boxes_cxcywh(self) -> np.ndarray:
        """(N, 4) the boxes as centre x, centre y, width, height, input pixels."""
        x1, y1, x2, y2 = np.asarray(self.boxes_in_xyxy, np.float64).reshape(-1, 4).T
        return np.stack([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], axis=1)


def _const(name: str, value: np.ndarray) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))


def _broadcast_nodes(
    input_name: str, out_name: str, per_item: np.ndarray, prefix: str
) -> list[onnx.NodeProto]:
    """Nodes making ``out_name`` = ``per_item`` repeated along a batch axis of ``input_name``."""
    item = np.ascontiguousarray(per_item[None])
    return [
        _const(f"{prefix}_value", item),
        helper.make_node("Shape", [input_name], [f"{prefix}_inshape"]),
        _const(f"{prefix}_zero", np.array([0], np.int64)),
        _const(f"{prefix}_one", np.array([1], np.int64)),
        helper.make_node(
            "Slice", [f"{prefix}_inshape", f"{prefix}_zero", f"{prefix}_one"], [f"{prefix}_b"]
        ),
        _const(f"{prefix}_dims", np.array(per_item.shape, np.int64)),
        helper.make_node("Concat", [f"{prefix}_b", f"{prefix}_dims"], [f"{prefix}_shape"], axis=0),
        helper.make_node("Expand", [f"{prefix}_value", f"{prefix}_shape"], [out_name]),
    ]


def _vi(name: str, dtype: int, shape: list[int | str]) -> onnx.ValueInfoProto:
    return helper.make_tensor_value_info(name, dtype, shape)


def constant_model(
    path: Path,
    inputs: dict[str, list[int | str]],
    outputs: dict[str, np.ndarray],
    *,
    extra_nodes: list[onnx.NodeProto] | None = None,
    extra_outputs: dict[str, list[int | str]] | None = None,
    hide: tuple[str, ...] = (),
) -> Path:
    """A graph with float32 ``inputs`` (batch axis 'B') and constant per-item ``outputs``.

    Names in ``hide`` are computed like outputs but kept internal (inputs to ``extra_nodes``).
    """
    first = next(iter(inputs))
    nodes: list[onnx.NodeProto] = []
    outs = []
    for i, (name, value) in enumerate(outputs.items()):
        nodes += _broadcast_nodes(first, name, value, f"o{i}")
        dtype = TensorProto.INT64 if value.dtype == np.int64 else TensorProto.FLOAT
        if name not in hide:
            outs.append(_vi(name, dtype, ["B", *value.shape]))
    nodes += extra_nodes or []
    for name, shape in (extra_outputs or {}).items():
        outs.append(_vi(name, TensorProto.FLOAT, shape))
    graph = helper.make_graph(
        nodes, "fixture", [_vi(n, TensorProto.FLOAT, s) for n, s in inputs.items()], outs
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path


def yolov8_detector(
    path: Path, answer: DetectorAnswer, *, anchors: int = 16, busy_matmuls: int = 0
) -> Path:
    """Raw head [B, 4+C, A]: one confident anchor per given box, the rest empty.

    ``busy_matmuls`` > 0 adds that many input-dependent matrix products whose result is
    multiplied by zero into the output: a slow model with the same answer.
    """
    num_classes = answer.num_classes
    head = np.zeros((4 + num_classes, anchors), np.float32)
    head[2:4] = 1.0  # tiny but valid boxes for the empty anchors
    n = len(answer.class_idx)
    head[:4, :n] = answer.boxes_cxcywh().T
    head[4 + np.asarray(answer.class_idx, np.int64), np.arange(n)] = answer.score
    h, w = answer.input_hw
    if busy_matmuls == 0:
        return constant_model(path, {"images": ["B", 3, h, w]}, {"output0": head})
    rng = np.random.default_rng(0)
    nodes = [
        _const("busy_shape", np.array([-1, w], np.int64)),
        helper.make_node("Reshape", ["images", "busy_shape"], ["busy_0"]),
    ]
    for i in range(busy_matmuls):
        weight = (rng.standard_normal((w, w)) / np.sqrt(w)).astype(np.float32)
        nodes += [
            _const(f"busy_w{i}", weight),
            helper.make_node("MatMul", [f"busy_{i}", f"busy_w{i}"], [f"busy_{i + 1}"]),
        ]
    nodes += [
        helper.make_node("ReduceSum", [f"busy_{busy_matmuls}"], ["busy_sum"], keepdims=0),
        _const("busy_zero", np.zeros((), np.float32)),
        helper.make_node("Mul", ["busy_sum", "busy_zero"], ["busy_nil"]),
        helper.make_node("Add", ["head_plain", "busy_nil"], ["output0"]),
    ]
    return constant_model(
        path,
        {"images": ["B", 3, h, w]},
        {"head_plain": head},
        extra_nodes=nodes,
        extra_outputs={"output0": ["B", 4 + num_classes, anchors]},
        hide=("head_plain",),
    )


def densepose_model(
    path: Path,
    size: int,
    num_points: int,
    quat_xyzw: np.ndarray,
    t_minus_c_m: np.ndarray,
    confidence: np.ndarray,
    *,
    uv_weights: tuple[float, float] | None = None,
) -> Path:
    """Per-point outputs; ``translation = (t - c) - points`` is computed from the input.

    With ``uv_weights`` ``(wu, wv)`` the graph also takes ``points_uv`` [B, N, 2] and its
    ``confidence`` is ``confidence + wu * u + wv * v`` per point: what reached the model shows
    in the pose's confidence.
    """
    n = num_points
    rot = np.tile(np.asarray(quat_xyzw, np.float32), (1, n, 1))
    conf = np.asarray(confidence, np.float32).reshape(1, n)
    extra = [
        _const("tc", np.asarray(t_minus_c_m, np.float32).reshape(1, 1, 1, 3)),
        _const("axis1", np.array([1], np.int64)),
        helper.make_node("Unsqueeze", ["points", "axis1"], ["points_c"]),
        helper.make_node("Sub", ["tc", "points_c"], ["translation"]),
    ]
    inputs: dict[str, list[int | str]] = {"image": ["B", 3, size, size], "points": ["B", n, 3]}
    constants = {"rotation": rot}
    computed: dict[str, list[int | str]] = {"translation": ["B", 1, n, 3]}
    if uv_weights is None:
        constants["confidence"] = conf
    else:
        inputs["points_uv"] = ["B", n, 2]
        constants["confidence_base"] = conf
        computed["confidence"] = ["B", 1, n]
        extra += [
            _const("uv_w", np.asarray(uv_weights, np.float32).reshape(2, 1)),
            helper.make_node("MatMul", ["points_uv", "uv_w"], ["uv_score"]),  # [B, N, 1]
            helper.make_node("Transpose", ["uv_score"], ["uv_score_t"], perm=[0, 2, 1]),
            helper.make_node("Add", ["confidence_base", "uv_score_t"], ["confidence"]),
        ]
    return constant_model(
        path,
        inputs,
        constants,
        extra_nodes=extra,
        extra_outputs=computed,
        hide=("confidence_base",),
    )


def end2end_detector(path: Path, answer: DetectorAnswer, *, slots: int = 8) -> Path:
    """End-to-end outputs padded to ``slots`` rows: boxes [B,M,4], scores [B,M], labels [B,M]."""
    boxes = np.zeros((slots, 4), np.float32)
    scores = np.zeros(slots, np.float32)
    labels = np.zeros(slots, np.int64)
    n = len(answer.boxes_in_xyxy)
    boxes[:n], scores[:n], labels[:n] = answer.boxes_in_xyxy, answer.score, answer.class_idx
    h, w = answer.input_hw
    return constant_model(
        path, {"images": ["B", 3, h, w]}, {"boxes": boxes, "scores": scores, "labels": labels}
    )


def ssd_detector(path: Path, answer: DetectorAnswer, *, anchors: int = 16) -> Path:
    """The ``ssd`` kind's outputs: one anchor per given box (exactly its box, zero deltas) with
    the class logit of ``score``, the rest tiny anchors with hopeless logits."""
    h, w = answer.input_hw
    class_idx, score = answer.class_idx, answer.score
    table = np.tile(np.array([[w / 2, h / 2, 1.0, 1.0]], np.float32), (anchors, 1))
    logits = np.full((anchors, answer.num_classes), -12.0, np.float32)
    deltas = np.zeros((anchors, 4), np.float32)
    n = len(class_idx)
    table[:n] = answer.boxes_cxcywh()
    logits[np.arange(n), class_idx] = np.log(score / (1.0 - score))
    # a second anchor per box, shifted and scaled through the deltas: NMS keeps the first
    for a, c in enumerate(class_idx):
        b = len(class_idx) + a
        if b < anchors:
            table[b] = table[a]
            deltas[b] = [0.05, -0.05, np.log(1.1), np.log(0.95)]
            logits[b, c] = np.log(0.8 / 0.2)
    return constant_model(
        path,
        {"images": ["B", 3, h, w]},
        {"box_deltas": deltas, "class_logits": logits, "anchors": table},
    )
