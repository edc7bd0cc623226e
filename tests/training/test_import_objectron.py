"""The Objectron importer's pieces without npm, TFLite or the network: SSD anchor math, the
graph surgery on tiny ONNX graphs, the packed-assets reader, verification, the store entries."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from service.store.contracts import check_contract
from service.store.loader import load_store, onnx_session_factory
from service.store.manifest import ModelManifest
from training import import_objectron as imp
from training import objectron_graphs as graphs
from training.ssd_anchors import OIDV4_ANCHORS, SsdAnchorOptions, ssd_anchors


def run(model: onnx.ModelProto, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    return dict(zip(names, sess.run(names, feeds), strict=True))


# -- anchors ------------------------------------------------------------------------------------
def test_the_oidv4_anchors_are_the_models_1917() -> None:
    a = ssd_anchors(OIDV4_ANCHORS)
    assert a.shape == (1917, 4)
    # layer 0: stride 16 on 300 px -> 19 x 19 cells, 3 shapes: (1.0, 0.1), (2.0, 0.2), (0.5, 0.2)
    r2 = np.sqrt(2.0)
    np.testing.assert_allclose(
        a[:3],
        [[0.5 / 19, 0.5 / 19, 0.1, 0.1], [0.5 / 19, 0.5 / 19, 0.2 * r2, 0.2 / r2]]
        + [[0.5 / 19, 0.5 / 19, 0.2 / r2, 0.2 * r2]],
        rtol=1e-6,
    )
    assert 19 * 19 * 3 == 1083 and np.allclose(a[1083, :2], [0.05, 0.05])  # layer 1: 10 x 10
    # last layer: one cell, 5 ratios at scale 0.95, then the interpolated sqrt(0.95 * 1.0)
    np.testing.assert_allclose(a[-1], [0.5, 0.5, np.sqrt(0.95), np.sqrt(0.95)], rtol=1e-6)
    assert np.all(a[:, 2:] > 0) and np.all((a[:, :2] > 0) & (a[:, :2] < 1))


def test_layers_of_one_stride_are_merged_and_interpolation_can_be_off() -> None:
    o = SsdAnchorOptions(
        input_size_hw=(64, 64),
        min_scale=0.2,
        max_scale=0.8,
        strides=(32, 32, 64),
        aspect_ratios=(1.0,),
        interpolated_scale_aspect_ratio=0.0,
    )
    a = ssd_anchors(o)
    # stride 32: 2 x 2 cells, two shapes each (layers 0 and 1 merged); stride 64: one cell
    assert a.shape == (2 * 2 * 2 + 1, 4)
    np.testing.assert_allclose(a[0], [0.25, 0.25, 0.2, 0.2])
    np.testing.assert_allclose(a[1], [0.25, 0.25, 0.5, 0.5])
    np.testing.assert_allclose(a[-1], [0.5, 0.5, 0.8, 0.8])


# -- graph surgery --------------------------------------------------------------------------------
def tiny_converted_graph(weight: np.ndarray) -> onnx.ModelProto:
    """What tflite2onnx gives, in small: batch 1 in the shapes and in a Reshape constant."""
    nodes = [
        helper.make_node("Conv", ["input_1", "w"], ["y"], kernel_shape=[1, 1]),
        helper.make_node("Transpose", ["y"], ["y_nhwc"], perm=[0, 2, 3, 1]),
        helper.make_node("Reshape", ["y_nhwc", "shape"], ["Identity_1"]),
        helper.make_node("ReduceMean", ["y"], ["m"], axes=[1, 2, 3], keepdims=0),
        helper.make_node("Reshape", ["m", "shape1"], ["m2"]),
        helper.make_node("Sigmoid", ["m2"], ["Identity"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info("input_1", TensorProto.FLOAT, [1, 3, 3, 2])],
        [
            helper.make_tensor_value_info("Identity_1", TensorProto.FLOAT, [1, 18]),
            helper.make_tensor_value_info("Identity", TensorProto.FLOAT, [1, 1]),
        ],
        [
            numpy_helper.from_array(weight, "w"),
            numpy_helper.from_array(np.array([1, 18], np.int64), "shape"),
            numpy_helper.from_array(np.array([1, 1], np.int64), "shape1"),
        ],
        value_info=[helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 3, 2])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 11)])
    model.ir_version = 7
    return model


def fp16_weight(seed: int = 0) -> np.ndarray:
    return (
        np.random.default_rng(seed).normal(size=(3, 3, 1, 1)).astype(np.float16).astype(np.float32)
    )


def test_batch_becomes_dynamic_and_a_batch_equals_single_calls() -> None:
    model = graphs.make_batch_dynamic(tiny_converted_graph(fp16_weight()))
    x = np.random.default_rng(1).random((5, 3, 3, 2), dtype=np.float32)
    batch = run(model, {"input_1": x})
    assert batch["Identity_1"].shape == (5, 18)
    for i in range(5):
        one = run(model, {"input_1": x[i : i + 1]})
        np.testing.assert_allclose(one["Identity_1"], batch["Identity_1"][i : i + 1], atol=1e-6)
    assert model.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "B"


def test_float16_storage_is_lossless_and_halves_the_weights() -> None:
    big = np.random.default_rng(2).normal(size=(3, 3, 8, 8)).astype(np.float16).astype(np.float32)
    nodes = [helper.make_node("Conv", ["x", "w"], ["y"], pads=[4, 4, 4, 4], kernel_shape=[8, 8])]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["B", 3, 4, 4])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
        [numpy_helper.from_array(big, "w")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 11)])
    x = np.random.default_rng(3).random((2, 3, 4, 4), dtype=np.float32)
    before = run(model, {"x": x})["y"]
    size_before = model.ByteSize()
    half, n = graphs.store_weights_fp16(model)
    assert n == 1 and half.ByteSize() < 0.6 * size_before
    np.testing.assert_array_equal(run(half, {"x": x})["y"], before)
    # a weight that float16 cannot hold stays float32
    inexact = helper.make_model(
        helper.make_graph(
            nodes,
            "g",
            list(graph.input),
            list(graph.output),
            [numpy_helper.from_array(big + 1e-5, "w")],
        ),
        opset_imports=[helper.make_opsetid("", 11)],
    )
    assert graphs.store_weights_fp16(inexact)[1] == 0


def test_the_keypoint_wrapper_reorders_and_normalises() -> None:
    raw = graphs.make_batch_dynamic(tiny_converted_graph(fp16_weight()))
    x = np.random.default_rng(4).random((3, 3, 3, 2), dtype=np.float32)
    before = run(raw, {"input_1": x})
    model = graphs.wrap_keypoints(
        graphs.make_batch_dynamic(tiny_converted_graph(fp16_weight())),
        image_input="input_1",
        landmarks="Identity_1",
        presence="Identity",
        input_size=224,
    )
    out = run(model, {"image": x})
    want = graphs.keypoints_like_wrapper(before["Identity_1"], before["Identity"], 224)
    np.testing.assert_allclose(out["keypoints"], want["keypoints"], rtol=1e-6)
    np.testing.assert_allclose(out["confidence"], want["confidence"], rtol=1e-6)
    # the store's centre (index 8) is Objectron's landmark 0, in crop-normalised units
    np.testing.assert_allclose(
        out["keypoints"][:, 0, 8], before["Identity_1"][:, :2] / 224, rtol=1e-6
    )
    to_store = graphs.OBJECTRON_TO_STORE
    assert to_store[-1] == 0 and sorted(to_store) == list(range(9))
    assert [o.name for o in model.graph.output] == ["keypoints", "confidence"]


def tiny_ssd(anchors: int, labels: int) -> onnx.ModelProto:
    """Input -> two random-weight heads shaped like the SSD's raw outputs."""
    rng = np.random.default_rng(5)
    wa = rng.normal(size=(2 * 2 * 3, anchors * 4)).astype(np.float32)
    wb = rng.normal(size=(2 * 2 * 3, anchors * labels)).astype(np.float32) * 3
    nodes = [
        helper.make_node("Reshape", ["normalized_input_image_tensor", "flat"], ["f"]),
        helper.make_node("MatMul", ["f", "wa"], ["ea"]),
        helper.make_node("Reshape", ["ea", "sa"], ["raw_outputs/box_encodings"]),
        helper.make_node("MatMul", ["f", "wb"], ["eb"]),
        helper.make_node("Reshape", ["eb", "sb"], ["raw_outputs/class_predictions"]),
    ]
    graph = helper.make_graph(
        nodes,
        "ssd",
        [
            helper.make_tensor_value_info(
                "normalized_input_image_tensor", TensorProto.FLOAT, [1, 3, 2, 2]
            )
        ],
        [
            helper.make_tensor_value_info(
                "raw_outputs/box_encodings", TensorProto.FLOAT, [1, anchors, 4]
            ),
            helper.make_tensor_value_info(
                "raw_outputs/class_predictions", TensorProto.FLOAT, [1, anchors, labels]
            ),
        ],
        [
            numpy_helper.from_array(np.array([1, 12], np.int64), "flat"),
            numpy_helper.from_array(wa, "wa"),
            numpy_helper.from_array(wb, "wb"),
            numpy_helper.from_array(np.array([1, anchors, 4], np.int64), "sa"),
            numpy_helper.from_array(np.array([1, anchors, labels], np.int64), "sb"),
        ],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 11)])


def test_the_ssd_wrapper_matches_its_numpy_twin_and_keeps_only_best_labels() -> None:
    anchors = np.random.default_rng(6).uniform(5, 50, (7, 4)).astype(np.float32)
    spec = {
        "anchors_cxcywh": anchors,
        "box_scale_yxhw": (10.0, 10.0, 5.0, 5.0),
        "columns": [[1, 2], [4]],
        "real_classes": [1, 2, 3, 4, 5],
    }
    raw = graphs.make_batch_dynamic(tiny_ssd(7, 6))
    x = np.random.default_rng(7).normal(size=(3, 3, 2, 2)).astype(np.float32)
    before = run(raw, {"normalized_input_image_tensor": x})
    model = graphs.wrap_ssd(
        graphs.make_batch_dynamic(tiny_ssd(7, 6)),
        image_input="normalized_input_image_tensor",
        box_encodings="raw_outputs/box_encodings",
        class_logits="raw_outputs/class_predictions",
        **spec,
    )
    out = run(model, {"images": x})
    want = graphs.ssd_like_wrapper(
        before["raw_outputs/box_encodings"], before["raw_outputs/class_predictions"], **spec
    )
    for name in ("box_deltas", "class_logits", "anchors"):
        np.testing.assert_allclose(out[name], want[name], rtol=1e-5, atol=1e-6)
    logits = before["raw_outputs/class_predictions"]
    best = logits[:, :, 1:].argmax(axis=2) + 1
    kept = out["class_logits"] > -1e3
    np.testing.assert_array_equal(kept[:, :, 0], np.isin(best, [1, 2]))
    np.testing.assert_array_equal(kept[:, :, 1], best == 4)
    np.testing.assert_allclose(
        out["box_deltas"][..., 0], before["raw_outputs/box_encodings"][..., 1] / 10
    )


# -- the package, verification and the store -----------------------------------------------------
def test_packed_assets_are_cut_at_the_loaders_offsets(tmp_path: Path) -> None:
    blob = b"???\nMug\n" + b"TFL3-model-bytes"
    (tmp_path / imp.ASSETS_DATA).write_bytes(blob)
    files = [
        {"filename": "/labels.txt", "start": 0, "end": 8},
        {"filename": "/third_party/x/model.tflite", "start": 8, "end": len(blob)},
    ]
    (tmp_path / imp.ASSETS_LOADER).write_text(
        f"var x = 1; loadPackage({json.dumps({'files': files, 'remote_package_size': len(blob)})});"
    )
    assets = imp.packed_assets(tmp_path)
    assert assets == {"labels.txt": b"???\nMug\n", "model.tflite": b"TFL3-model-bytes"}
    assert imp.label_columns(assets["labels.txt"].decode()) == ["???", "Mug"]
    files[1]["end"] = len(blob) + 1
    (tmp_path / imp.ASSETS_LOADER).write_text(f"loadPackage({json.dumps({'files': files})})")
    with pytest.raises(ValueError, match="outside"):
        imp.packed_assets(tmp_path)


def test_verify_passes_an_equal_model_and_fails_a_wrong_one() -> None:
    inputs = np.random.default_rng(8).integers(0, 256, (2, 4, 4, 3), dtype=np.uint8)

    def reference(x: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "Identity_1": np.tile(x.mean(axis=(1, 2, 3))[:, None], (1, 18)) * 224,
            "Identity": x.mean(axis=(1, 2, 3))[:, None],
        }

    def to_contract(raw: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return graphs.keypoints_like_wrapper(raw["Identity_1"], raw["Identity"], 224)

    def good(x: np.ndarray) -> dict[str, np.ndarray]:
        return to_contract(reference(x))

    def off_by_a_pixel(x: np.ndarray) -> dict[str, np.ndarray]:
        out = good(x)
        return {**out, "keypoints": out["keypoints"] + 1.0 / 224}

    bars = {"keypoints": imp.MAX_KEYPOINT_ERROR_PX, "confidence": imp.MAX_SCORE_ERROR}
    norm = lambda u8: u8.astype(np.float32) / 255.0  # noqa: E731
    v = imp.verify(inputs, norm, reference, good, to_contract, bars, scale={"keypoints": 224.0})
    assert v.errors["keypoints"] == 0.0 and v.reference["keypoints"].shape == (2, 1, 9, 2)
    with pytest.raises(ValueError, match="keypoints"):
        imp.verify(
            inputs, norm, reference, off_by_a_pixel, to_contract, bars, scale={"keypoints": 224.0}
        )


def test_the_manifests_meet_their_contracts_and_the_entries_load(tmp_path: Path) -> None:
    check_contract(ModelManifest.model_validate(imp.detector_manifest(1917)), path="det")
    for c in imp.CATEGORIES:
        check_contract(ModelManifest.model_validate(imp.pose_manifest(c)), path=c.name)
    imp.write_store_entries(tmp_path)
    # with the real models beside them, the written object set and pipelines make a store
    root = Path(__file__).resolve().parents[2] / "model_store/models"
    (tmp_path / "models").mkdir()
    for name in ["objectron-detector", *(f"objectron-{c.name}" for c in imp.CATEGORIES)]:
        (tmp_path / "models" / name).symlink_to(root / name)
    store = load_store(tmp_path, onnx_session_factory(1, 1))
    assert sorted(store.pipelines) == sorted(f"objectron-{c.name}" for c in imp.CATEGORIES)
    cup = store.object_sets["objectron"].objects[1]
    assert cup.name == "cup" and cup.scale_axis == 1 and cup.box_size_mm[1] == 95.0
    committed = json.loads((root.parent / "objects/objectron/objects.json").read_text())
    assert committed == imp.object_set()  # the committed store is what the importer writes
