"""Export the trained checkpoints to ONNX (opset 17, dynamic batch axis), check onnxruntime
against torch on fixed inputs, and time onnxruntime at batch 1/8/32.

    python -m training.export [--store model_store] [--only lmo-kp2d]

Writes ``<store>/models/<name>/1/model.onnx`` and ``training/evals/<name>.export.json``
(committed: the model cards are written from it).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from training.nets import build_detector
from training.paths import CKPT_DIR, EVALS_DIR, WEIGHTS_DIR
from training.train_pose import build_model
from training.trainer import load_checkpoint


def count_macs(model: nn.Module, inputs: tuple[torch.Tensor, ...]) -> int:
    """Multiply-accumulates of the Conv/Linear layers for one forward pass at batch 1."""
    total = [0]

    def hook(mod: nn.Module, inp: tuple, out: torch.Tensor) -> None:
        if isinstance(mod, nn.Conv2d):
            k = mod.kernel_size[0] * mod.kernel_size[1] * mod.in_channels // mod.groups
            total[0] += int(out.numel() // out.shape[0] * k)
        elif isinstance(mod, nn.Conv1d):
            total[0] += int(out.numel() // out.shape[0] * mod.kernel_size[0] * mod.in_channels)
        elif isinstance(mod, nn.Linear):
            total[0] += int(out.numel() // out.shape[0] * mod.in_features)

    hs = [
        m.register_forward_hook(hook)
        for m in model.modules()
        if isinstance(m, nn.Conv2d | nn.Conv1d | nn.Linear)
    ]
    with torch.no_grad():
        model(*[x[:1] for x in inputs])
    for h in hs:
        h.remove()
    return total[0]


def example_inputs(name: str, extra: dict, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Fixed random inputs of the model's contract names."""
    rng = np.random.default_rng(seed)
    if name == "lmo-detector":
        h, w = extra["input_hw"]
        return {"images": rng.normal(size=(batch, 3, h, w)).astype(np.float32)}
    s = extra["size"]
    out = {"image": rng.normal(size=(batch, 3, s, s)).astype(np.float32)}
    if extra["num_points"]:
        pts = rng.normal(0, 0.04, size=(batch, extra["num_points"], 3)).astype(np.float32)
        out["points"] = pts - pts.mean(1, keepdims=True)
        if extra.get("points_uv"):
            uv = rng.uniform(-4, s + 4, size=(batch, extra["num_points"], 2))
            out["points_uv"] = uv.astype(np.float32)
    return out


# training.train_pose config for a checkpoint's recorded architecture
_POSE_KINDS = {
    "mobilenetv2": "kp2d",
    "mobilenetv2_vf": "pvnet",
    "mobilenetv2_nocs": "nocs",
    "mobilenetv2_dense": "dense",
}
# the ONNX output names of each model (docs/model-contracts.md)
OUTPUT_NAMES = {
    "lmo-detector": ["output0"],
    "lmo-pvnet": ["mask", "vectors"],
    "lmo-nocs": ["nocs", "mask"],
    "lmo-dense": ["rotation", "translation", "confidence"],
}


def load_trained(name: str) -> tuple[nn.Module, dict]:
    path = CKPT_DIR / f"{name}.pt"
    if not path.exists():  # a fresh clone: the committed fp16 weights
        path = WEIGHTS_DIR / f"{name}.fp16.pt"
    ck = torch.load(path, map_location="cpu", weights_only=False)
    extra = ck["extra"]
    if name == "lmo-detector":
        model: nn.Module = build_detector(
            extra.get("arch", "scratch"), extra["width"], pretrained=False
        )
    else:
        kind = _POSE_KINDS.get(extra.get("arch", "scratch"), "kp2d_scratch")
        if name == "lmo-kp3d":
            kind = "kp3d"
        model = build_model(kind, extra.get("width"), pretrained=False)
    load_checkpoint(path, model)
    model.eval()
    return model, {**extra, "epochs": ck["epoch"], "wall_s": ck["wall_s"], "history": ck["history"]}


def _declare_output_shapes(path: Path, shapes: list[tuple[int, ...]]) -> None:
    """Write the fixed non-batch dims of the outputs into the graph (the tracer leaves them
    symbolic after flatten/cat), so the manifest check sees the real shapes."""
    import onnx

    m = onnx.load(str(path))
    for out, shape in zip(m.graph.output, shapes, strict=True):
        dims = out.type.tensor_type.shape.dim
        dims[0].dim_param = "batch"
        for d, v in zip(list(dims)[1:], shape, strict=True):
            d.dim_value = int(v)
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def export_one(name: str, store: Path, threads: int = 2) -> dict:
    import onnxruntime as ort

    model, extra = load_trained(name)
    inputs = example_inputs(name, extra, 4)
    in_names = list(inputs)
    out_names = OUTPUT_NAMES.get(name, ["keypoints", "confidence"])
    dest = store / "models" / name / "1" / "model.onnx"
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_suffix(".onnx.tmp")  # replaced atomically once checked: a serving store
    tens = tuple(torch.from_numpy(v) for v in inputs.values())
    dyn = {n: {0: "batch"} for n in in_names + out_names}
    torch.onnx.export(
        model,
        tens,
        str(tmp),
        input_names=in_names,
        output_names=out_names,
        dynamic_axes=dyn,
        opset_version=17,
        dynamo=False,
    )
    with torch.no_grad():
        ref = model(*tens)
    ref = ref if isinstance(ref, tuple) else (ref,)
    _declare_output_shapes(tmp, [tuple(r.shape[1:]) for r in ref])
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(str(tmp), so, providers=["CPUExecutionProvider"])
    got = sess.run(None, inputs)
    diff = max(float(np.abs(r.numpy() - g).max()) for r, g in zip(ref, got, strict=True))
    timings = {}
    for b in (1, 8, 32):
        feed = example_inputs(name, extra, b, seed=1)
        sess.run(None, feed)
        ts = []
        for _ in range(7 if b < 32 else 5):
            t0 = time.perf_counter()
            sess.run(None, feed)
            ts.append((time.perf_counter() - t0) * 1000)
        timings[str(b)] = float(np.median(ts))
    os.replace(tmp, dest)
    info = {
        "name": name,
        "file": str(dest),
        "size_bytes": dest.stat().st_size,
        "params": int(sum(p.numel() for p in model.parameters())),
        "macs": count_macs(model, tens),
        "max_abs_diff": diff,
        "ort_ms": timings,
        "ort_threads": threads,
        "inputs": {k: list(v.shape[1:]) for k, v in inputs.items()},
        "outputs": {n: list(o.shape[1:]) for n, o in zip(out_names, got, strict=True)},
        **{k: v for k, v in extra.items() if k != "history"},
        "final_losses": extra["history"][-1] if extra["history"] else {},
    }
    EVALS_DIR.mkdir(parents=True, exist_ok=True)
    (EVALS_DIR / f"{name}.export.json").write_text(json.dumps(info, indent=1))
    return info


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Export trained models to ONNX")
    ap.add_argument("--store", default="model_store")
    ap.add_argument("--only", action="append")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    names = a.only or ["lmo-detector", "lmo-kp2d", "lmo-kp3d", "lmo-pvnet", "lmo-nocs", "lmo-dense"]
    for n in names:
        info = export_one(n, Path(a.store), a.threads)
        print(
            json.dumps(
                {
                    k: info[k]
                    for k in ("name", "size_bytes", "params", "macs", "max_abs_diff", "ort_ms")
                }
            )
        )


if __name__ == "__main__":
    main()
