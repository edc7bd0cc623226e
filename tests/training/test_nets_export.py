"""The bundled networks produce the contract tensors and export to ONNX with a dynamic batch."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest

torch = pytest.importorskip("torch", reason="the networks need the [train] extra's torch")

from training.nets import (  # noqa: E402
    Detector,
    Keypoints2D,
    Keypoints3D,
    MobileDetector,
    MobileKeypoints2D,
)
from training.train_detector import build_targets  # noqa: E402


def _export(model, inputs: dict, outputs: list[str], path) -> None:
    torch.onnx.export(
        model,
        tuple(torch.from_numpy(v) for v in inputs.values()),
        str(path),
        input_names=list(inputs),
        output_names=outputs,
        dynamic_axes={n: {0: "batch"} for n in [*inputs, *outputs]},
        opset_version=17,
        dynamo=False,
    )


@pytest.mark.parametrize("batch", [1, 3])
def test_pose_models_export_with_dynamic_batch(tmp_path, batch) -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    kp2 = Keypoints2D(size=32, width=8).eval()
    kp3 = Keypoints3D(size=32, width=8).eval()
    img = rng.normal(size=(2, 3, 32, 32)).astype(np.float32)
    pts = rng.normal(0, 0.05, size=(2, 64, 3)).astype(np.float32)
    _export(kp2, {"image": img}, ["keypoints", "confidence"], tmp_path / "kp2.onnx")
    _export(kp3, {"image": img, "points": pts}, ["keypoints", "confidence"], tmp_path / "kp3.onnx")
    img_b = rng.normal(size=(batch, 3, 32, 32)).astype(np.float32)
    pts_b = rng.normal(0, 0.05, size=(batch, 64, 3)).astype(np.float32)
    for path, feed, model in (
        (tmp_path / "kp2.onnx", {"image": img_b}, kp2),
        (tmp_path / "kp3.onnx", {"image": img_b, "points": pts_b}, kp3),
    ):
        kp, conf = ort.InferenceSession(str(path)).run(None, feed)
        with torch.no_grad():
            ref = model(*(torch.from_numpy(v) for v in feed.values()))
        assert kp.shape[:3] == (batch, 8, 9) and conf.shape == (batch, 8, 9)
        assert np.all((conf >= 0) & (conf <= 1))
        assert np.abs(kp - ref[0].numpy()).max() < 1e-4


@pytest.mark.parametrize("cls", [Keypoints2D, MobileKeypoints2D])
def test_keypoint_decode_is_the_weighted_mean_and_spread_of_the_votes(cls) -> None:
    # forward() computes them as matrix products over cells-last planes (the fast ONNX graph);
    # the reference is the direct formula over forward_votes' [B,C,K,M,2] votes
    torch.manual_seed(1)
    model = (cls(size=32, width=8) if cls is Keypoints2D else cls(pretrained=False)).eval()
    size = model.size
    img = torch.randn(3, 3, size, size)
    with torch.no_grad():
        votes, wts, _ = model.forward_votes(img)
        kp, conf = model(img)
    w = wts[:, :, None, :, None].double()
    v = votes.double()
    ref_kp = (v * w).sum(3)
    spread = ((v - ref_kp.unsqueeze(3)) ** 2 * w).sum(3).sum(-1).clamp(min=1e-12).sqrt()
    assert votes.shape == (3, model.c, model.k, (size // 4) ** 2, 2)
    assert torch.allclose(kp.double(), ref_kp, atol=1e-5)
    assert torch.allclose(conf.double(), torch.exp(-spread / 0.05), atol=1e-5)


def test_detector_output_layout_and_export(tmp_path) -> None:
    torch.manual_seed(0)
    det = Detector(width=8).eval()
    x = np.random.default_rng(1).normal(size=(2, 3, 64, 96)).astype(np.float32)
    _export(det, {"images": x}, ["output0"], tmp_path / "det.onnx")
    out = ort.InferenceSession(str(tmp_path / "det.onnx")).run(None, {"images": x[:1]})[0]
    anchors = (64 // 8) * (96 // 8) + (64 // 16) * (96 // 16)
    assert out.shape == (1, 12, anchors)
    assert np.all((out[:, 4:] >= 0) & (out[:, 4:] <= 1))


def test_detector_targets_decode_back_to_the_boxes() -> None:
    """Feeding the training targets in as the raw head reproduces the boxes (encode/decode)."""
    det = Detector(width=8)
    boxes = [torch.tensor([[2.0, 10.0, 12.0, 40.0, 30.0]])]  # class 2, xyxy in input pixels
    heat, reg, wt = build_targets(boxes, (64, 96), 8, (0.0, 1e9), 8)
    raw = torch.cat(
        [torch.logit(torch.from_numpy(heat).clamp(1e-4, 1 - 1e-4)), torch.from_numpy(reg)], 1
    )
    det.forward_raw = lambda x: [raw, torch.full((1, 12, 4, 6), -10.0)]  # type: ignore[method-assign]
    out = det(torch.zeros(1, 3, 64, 96))[0].numpy()
    best = out[4:].max(0).argmax()
    assert out[4:, best].argmax() == 2
    cx, cy, w, h = out[:4, best]
    assert np.allclose(
        [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], [10, 12, 40, 30], atol=1e-3
    )


def test_pretrained_backbone_models_export_with_dynamic_batch(tmp_path) -> None:
    """The MobileNetV2 detector and 2D keypoint model (random weights: no weights package
    needed) keep their contracts through ONNX, and frozen blocks stay in eval mode."""
    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    det = MobileDetector(width=16, pretrained=False)
    kp2 = MobileKeypoints2D(size=64, width=16, pretrained=False)
    for m in (det, kp2):
        m.train()
        assert not m.backbone.features[0].training  # frozen BatchNorms keep their statistics
        assert m.backbone.features[-1].training or m.frozen >= len(m.backbone.features) - 1
        m.eval()
    x = rng.normal(size=(2, 3, 96, 128)).astype(np.float32)
    _export(det, {"images": x}, ["output0"], tmp_path / "det.onnx")
    out = ort.InferenceSession(str(tmp_path / "det.onnx")).run(None, {"images": x[:1]})[0]
    assert out.shape == (1, 12, (96 // 8) * (128 // 8) + (96 // 16) * (128 // 16))
    crops = rng.normal(size=(3, 3, 64, 64)).astype(np.float32)
    _export(kp2, {"image": crops[:2]}, ["keypoints", "confidence"], tmp_path / "kp2.onnx")
    kp, conf = ort.InferenceSession(str(tmp_path / "kp2.onnx")).run(None, {"image": crops})
    with torch.no_grad():
        ref_kp, _ = kp2(torch.from_numpy(crops))
    assert kp.shape == (3, 8, 9, 2) and conf.shape == (3, 8, 9)
    assert np.abs(kp - ref_kp.numpy()).max() < 1e-4


@pytest.mark.parametrize("arch", ["vectorfield", "nocs"])
def test_dense_map_models_export_on_a_stride_4_map(tmp_path, arch: str) -> None:
    """The vector-field (unit vectors, mask) and NOCS (coordinates in 0..1, mask) models."""
    from training.nets import MobileNOCS, MobileVectorField

    torch.manual_seed(0)
    net = (MobileVectorField if arch == "vectorfield" else MobileNOCS)(
        size=64, width=16, pretrained=False
    ).eval()
    names = ["mask", "vectors"] if arch == "vectorfield" else ["nocs", "mask"]
    crops = np.random.default_rng(3).normal(size=(3, 3, 64, 64)).astype(np.float32)
    _export(net, {"image": crops[:2]}, names, tmp_path / "m.onnx")
    out = dict(
        zip(
            names,
            ort.InferenceSession(str(tmp_path / "m.onnx")).run(None, {"image": crops}),
            strict=True,
        )
    )
    assert out["mask"].shape == (3, 8, 16, 16) and np.all((out["mask"] >= 0) & (out["mask"] <= 1))
    if arch == "vectorfield":
        vec = out["vectors"]
        assert vec.shape == (3, 8, 18, 16, 16)
        assert np.allclose(np.hypot(vec[:, :, 0::2], vec[:, :, 1::2]), 1.0, atol=1e-4)
    else:
        assert out["nocs"].shape == (3, 8, 3, 16, 16)
        assert np.all((out["nocs"] >= 0) & (out["nocs"] <= 1))
    with torch.no_grad():
        ref = dict(zip(names, net(torch.from_numpy(crops)), strict=True))
    for name in names:
        assert np.abs(out[name] - ref[name].numpy()).max() < 1e-4


def test_vector_field_targets_vote_back_to_the_keypoints_in_the_service() -> None:
    """The training targets, given to the service's solver as the model's output, give back
    the keypoints: the training and the service agree on where each map cell sits."""
    from service.geometry.transforms import box_keypoints_mm, project_points
    from service.kinds.solve import CropContext, solve_vectorfield
    from service.pipeline.preprocess import crop_window
    from service.store.manifest import SolverSettings
    from service.store.objects import ObjectModel
    from service.testing.stores import BOX_MM, DIAMETER_MM, R_TRUE, T_TRUE_MM, K, detection_box
    from training.nets import MobileVectorField
    from training.train_pose import unit_vectors_to

    vf = MobileVectorField(size=128, width=8, pretrained=False)
    obj = ObjectModel(7, "box", DIAMETER_MM, BOX_MM, box_keypoints_mm(BOX_MM), (), ())
    ctx = CropContext(crop_window(detection_box()[1], 1.2), obj, K, SolverSettings(), 128)
    kp = ctx.window.to_crop_norm(project_points(obj.keypoints_mm, R_TRUE, T_TRUE_MM, K))
    cells = torch.stack([vf.cell_x, vf.cell_y])
    target = unit_vectors_to(torch.from_numpy(kp).float()[None], cells)[0].numpy()
    m = cells.shape[-1]
    outputs = {"mask": np.ones((m, m), np.float32), "vectors": target.reshape(-1, m, m)}
    sol = solve_vectorfield(outputs, ctx)
    assert np.allclose(sol.t_cam_from_obj_mm, T_TRUE_MM, atol=1.0)


def test_dense_pose_model_exports_and_reads_each_points_pixel(tmp_path) -> None:
    """The DenseFusion-style model: unit quaternions, confidences in 0..1, ONNX == torch at
    another batch size, and its per-point outputs depend on where each point lies in the crop
    (the colour feature is sampled at ``points_uv``)."""
    from training.nets import MobileDensePose

    torch.manual_seed(0)
    net = MobileDensePose(size=64, width=16, pretrained=False).eval()
    rng = np.random.default_rng(4)
    feed = {
        "image": rng.normal(size=(3, 3, 64, 64)).astype(np.float32),
        "points": rng.normal(0, 0.03, size=(3, 32, 3)).astype(np.float32),
        "points_uv": rng.uniform(0, 63, size=(3, 32, 2)).astype(np.float32),
    }
    names = ["rotation", "translation", "confidence"]
    _export(net, {k: v[:2] for k, v in feed.items()}, names, tmp_path / "d.onnx")
    out = ort.InferenceSession(str(tmp_path / "d.onnx")).run(None, feed)
    rot, trans, conf = out
    assert rot.shape == (3, 8, 32, 4) and trans.shape == (3, 8, 32, 3) and conf.shape == (3, 8, 32)
    assert np.allclose(np.linalg.norm(rot, axis=-1), 1.0, atol=1e-5)
    assert np.all((conf >= 0) & (conf <= 1))
    with torch.no_grad():
        ref = net(*(torch.from_numpy(v) for v in feed.values()))
    for got, want in zip(out, ref, strict=True):
        assert np.abs(got - want.numpy()).max() < 1e-4
    moved = {**feed, "points_uv": feed["points_uv"][:, ::-1].copy()}
    other = ort.InferenceSession(str(tmp_path / "d.onnx")).run(None, moved)[2]
    assert np.abs(other - conf).max() > 1e-6


def test_quaternion_matrices_match_the_service() -> None:
    from service.geometry.transforms import matrix_from_quat_xyzw
    from training.nets import quat_xyzw_to_matrix

    q = np.random.default_rng(5).normal(size=(6, 4))
    got = quat_xyzw_to_matrix(torch.from_numpy(q)).numpy()
    for qi, Ri in zip(q, got, strict=True):
        assert np.allclose(Ri, matrix_from_quat_xyzw(qi / np.linalg.norm(qi)), atol=1e-12)
