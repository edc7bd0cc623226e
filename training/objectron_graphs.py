"""ONNX graph surgery that turns converted Objectron graphs into the store's contracts.

``tflite2onnx`` gives NCHW opset-11 graphs with the TFLite tensor names, batch 1 baked into their
shapes and Reshape constants, and float32 copies of weights that were float16 in the TFLite file.
The functions here (pure ``onnx``, no converter needed) make the batch axis dynamic, store such
weights as float16 again (a ``Cast`` in front: bit-identical, half the file), and append the
few nodes that rename and reshape the outputs into the ``keypoints2d`` and ``ssd`` contracts
(docs/model-contracts.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

BATCH = "B"
# below this many elements a weight stays float32 (biases, shape constants: no gain)
_FP16_MIN_SIZE = 64


def _const(name: str, value: np.ndarray) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))


def _set_batch(vi: onnx.ValueInfoProto) -> None:
    dims = vi.type.tensor_type.shape.dim
    dims[0].ClearField("dim_value")
    dims[0].dim_param = BATCH


def make_batch_dynamic(model: onnx.ModelProto) -> onnx.ModelProto:
    """Axis 0 of every input and output becomes ``B``; Reshape targets that hard-code batch 1
    in axis 0 copy it from their input instead (ONNX Reshape: 0 = keep that dimension).

    Intermediate shapes recorded by the converter (``value_info``) are dropped: they hold batch 1.
    """
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    for node in g.node:
        if node.op_type != "Reshape" or node.input[1] not in inits:
            continue
        shape = numpy_helper.to_array(inits[node.input[1]]).copy()
        if shape.ndim == 1 and len(shape) >= 2 and shape[0] == 1:
            shape[0] = 0
            # a constant may be shared: give this node its own
            name = f"{node.input[1]}__batch"
            if name not in inits:
                inits[name] = numpy_helper.from_array(shape.astype(np.int64), name)
                g.initializer.append(inits[name])
            node.input[1] = name
    for vi in [*g.input, *g.output]:
        _set_batch(vi)
    del g.value_info[:]
    return model


def store_weights_fp16(model: onnx.ModelProto) -> tuple[onnx.ModelProto, int]:
    """Float32 weights whose every value is a float16 value are stored as float16 and cast back
    at load (onnxruntime folds the ``Cast``); outputs are unchanged bit for bit.

    Returns the model and the number of weights so stored.
    """
    g = model.graph
    casts: list[onnx.NodeProto] = []
    kept: list[onnx.TensorProto] = []
    n = 0
    for t in g.initializer:
        a = numpy_helper.to_array(t)
        if t.data_type != TensorProto.FLOAT or a.size < _FP16_MIN_SIZE:
            kept.append(t)
            continue
        half = a.astype(np.float16)
        if not np.array_equal(half.astype(np.float32), a):
            kept.append(t)
            continue
        kept.append(numpy_helper.from_array(half, f"{t.name}__fp16"))
        casts.append(helper.make_node("Cast", [f"{t.name}__fp16"], [t.name], to=TensorProto.FLOAT))
        n += 1
    del g.initializer[:]
    g.initializer.extend(kept)
    nodes = [*casts, *g.node]
    del g.node[:]
    g.node.extend(nodes)
    return model, n


def _rename_input(g: onnx.GraphProto, old: str, new: str) -> None:
    for vi in g.input:
        if vi.name == old:
            vi.name = new
    for node in g.node:
        for i, name in enumerate(node.input):
            if name == old:
                node.input[i] = new


def _take_output(g: onnx.GraphProto, name: str) -> None:
    """Stop exposing ``name`` as a graph output (it stays an internal value)."""
    keep = [o for o in g.output if o.name != name]
    if len(keep) == len(g.output):
        raise ValueError(f"the graph has no output {name!r}")
    del g.output[:]
    g.output.extend(keep)


def _drop_unused_initializers(g: onnx.GraphProto) -> None:
    used = {name for node in g.node for name in node.input}
    kept = [t for t in g.initializer if t.name in used]
    del g.initializer[:]
    g.initializer.extend(kept)


def _finish(model: onnx.ModelProto, outputs: dict[str, list[int | str]]) -> onnx.ModelProto:
    g = model.graph
    for name, shape in outputs.items():
        g.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, shape))
    _drop_unused_initializers(g)
    onnx.checker.check_model(model)
    return model


# Objectron's landmark order is the box centre, then the 8 corners; the store's is the 8 corners
# (the same x-slowest order: (-,-,-), (-,-,+), (-,+,-), ...), then the centre
OBJECTRON_TO_STORE = [1, 2, 3, 4, 5, 6, 7, 8, 0]


def wrap_keypoints(
    model: onnx.ModelProto,
    *,
    image_input: str,
    landmarks: str,
    presence: str,
    input_size: int,
) -> onnx.ModelProto:
    """An Objectron landmark graph as a ``keypoints2d`` model with one class row.

    ``image_input`` [B,3,S,S] becomes ``image``; ``landmarks`` [B,18] (9 x, y in crop pixels,
    centre first) becomes ``keypoints`` [B,1,9,2] crop-normalised in the store's order;
    ``presence`` [B,1] (sigmoid) becomes ``confidence`` [B,1,9], one value for all 9 points.
    """
    g = model.graph
    _rename_input(g, image_input, "image")
    _take_output(g, landmarks)
    _take_output(g, presence)
    g.node.extend(
        [
            _const("kp_shape", np.array([-1, 1, 9, 2], np.int64)),
            helper.make_node("Reshape", [landmarks, "kp_shape"], ["kp_px"]),
            _const("kp_order", np.array(OBJECTRON_TO_STORE, np.int64)),
            helper.make_node("Gather", ["kp_px", "kp_order"], ["kp_px_store"], axis=2),
            _const("kp_side", np.array(float(input_size), np.float32)),
            helper.make_node("Div", ["kp_px_store", "kp_side"], ["keypoints"]),
            _const("conf_shape", np.array([-1, 1, 1], np.int64)),
            helper.make_node("Reshape", [presence, "conf_shape"], ["conf_one"]),
            _const("conf_k", np.array([1, 1, 9], np.int64)),
            helper.make_node("Expand", ["conf_one", "conf_k"], ["confidence"]),
        ]
    )
    return _finish(model, {"keypoints": [BATCH, 1, 9, 2], "confidence": [BATCH, 1, 9]})


def wrap_ssd(
    model: onnx.ModelProto,
    *,
    image_input: str,
    box_encodings: str,
    class_logits: str,
    anchors_cxcywh: np.ndarray,
    box_scale_yxhw: Sequence[float],
    columns: Sequence[Sequence[int]],
    real_classes: Sequence[int],
) -> onnx.ModelProto:
    """A TF Object Detection API SSD graph as an ``ssd`` detector.

    ``box_encodings`` [B,A,4] (ty, tx, th, tw, times ``box_scale_yxhw``) becomes ``box_deltas``
    [B,A,4] (dx, dy, dw, dh in anchor units); ``anchors_cxcywh`` (A, 4), network-input pixels,
    is emitted as ``anchors`` [B,A,4]. ``class_logits`` [B,A,L] becomes ``class_logits`` [B,A,C]:
    output class c is the maximum of the logit columns ``columns[c]``, kept only where it is the
    anchor's best among ``real_classes`` (the background column left out), else -1e4; so an
    anchor labelled another class (Bottle, Box) detects nothing, as in MediaPipe's
    TensorsToDetections, where each anchor takes its single best label.
    """
    g = model.graph
    _rename_input(g, image_input, "images")
    _take_output(g, box_encodings)
    _take_output(g, class_logits)
    a = len(anchors_cxcywh)
    nodes = [
        _const("box_scale", np.asarray(box_scale_yxhw, np.float32).reshape(1, 1, 4)),
        helper.make_node("Div", [box_encodings, "box_scale"], ["deltas_yxhw"]),
        _const("xy_order", np.array([1, 0, 3, 2], np.int64)),
        helper.make_node("Gather", ["deltas_yxhw", "xy_order"], ["box_deltas"], axis=2),
        _const("anchor_table", np.asarray(anchors_cxcywh, np.float32)[None]),
        helper.make_node("Shape", [box_encodings], ["enc_shape"]),
        helper.make_node("Expand", ["anchor_table", "enc_shape"], ["anchors"]),
        _const("real_idx", np.asarray(real_classes, np.int64)),
        helper.make_node("Gather", [class_logits, "real_idx"], ["real_logits"], axis=2),
        helper.make_node("ReduceMax", ["real_logits"], ["best_logit"], axes=[2], keepdims=1),
        _const("no_logit", np.array(-1e4, np.float32)),
    ]
    merged: list[str] = []
    for c, cols in enumerate(columns):
        nodes.append(_const(f"cls{c}_idx", np.asarray(cols, np.int64)))
        nodes.append(
            helper.make_node("Gather", [class_logits, f"cls{c}_idx"], [f"cls{c}_cols"], axis=2)
        )
        nodes.append(
            helper.make_node("ReduceMax", [f"cls{c}_cols"], [f"cls{c}_max"], axes=[2], keepdims=1)
        )
        merged.append(f"cls{c}_max")
    nodes += [
        helper.make_node("Concat", merged, ["target_logits"], axis=2),
        helper.make_node("Less", ["target_logits", "best_logit"], ["not_best"]),
        helper.make_node("Where", ["not_best", "no_logit", "target_logits"], ["class_logits"]),
    ]
    g.node.extend(nodes)
    c = len(columns)
    return _finish(
        model,
        {
            "box_deltas": [BATCH, a, 4],
            "class_logits": [BATCH, a, c],
            "anchors": [BATCH, a, 4],
        },
    )


def keypoints_like_wrapper(
    landmarks_px: np.ndarray, presence: np.ndarray, input_size: int
) -> dict[str, np.ndarray]:
    """What :func:`wrap_keypoints` makes of raw outputs ``[N,18]``, ``[N,1]`` (numpy, for the
    TFLite reference)."""
    kp = landmarks_px.reshape(-1, 1, 9, 2)[:, :, OBJECTRON_TO_STORE] / np.float32(input_size)
    conf = np.broadcast_to(presence.reshape(-1, 1, 1), (len(presence), 1, 9))
    return {"keypoints": kp.astype(np.float32), "confidence": conf.astype(np.float32)}


def ssd_like_wrapper(
    box_encodings: np.ndarray,
    class_logits: np.ndarray,
    *,
    anchors_cxcywh: np.ndarray,
    box_scale_yxhw: Sequence[float],
    columns: Sequence[Sequence[int]],
    real_classes: Sequence[int],
) -> dict[str, np.ndarray]:
    """What :func:`wrap_ssd` makes of raw outputs ``[N,A,4]``, ``[N,A,L]`` (numpy reference)."""
    deltas = (box_encodings / np.asarray(box_scale_yxhw, np.float32))[:, :, [1, 0, 3, 2]]
    best = class_logits[:, :, list(real_classes)].max(axis=2, keepdims=True)
    target = np.concatenate(
        [class_logits[:, :, list(cols)].max(axis=2, keepdims=True) for cols in columns], axis=2
    )
    logits = np.where(target < best, np.float32(-1e4), target)
    anchors = np.broadcast_to(anchors_cxcywh[None], (len(box_encodings), *anchors_cxcywh.shape))
    return {
        "box_deltas": deltas.astype(np.float32),
        "class_logits": logits.astype(np.float32),
        "anchors": anchors.astype(np.float32),
    }
