"""Checking converted models against the TFLite reference interpreter (``ai-edge-litert``):
both run on the same inputs, the converted one also as single calls, and the largest difference
per output is measured and bounded. Used by ``training.import_objectron``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx

Runner = Callable[[np.ndarray], dict[str, np.ndarray]]  # NHWC float32 batch -> raw outputs


def tflite_runner(path: Path) -> Runner:
    """The TFLite reference interpreter on ``path``, one image at a time (its batch is 1)."""
    from ai_edge_litert.interpreter import Interpreter

    it = Interpreter(model_path=str(path))
    it.allocate_tensors()
    (inp,) = it.get_input_details()
    outs = it.get_output_details()

    def run(x_nhwc: np.ndarray) -> dict[str, np.ndarray]:
        rows: dict[str, list[np.ndarray]] = {d["name"]: [] for d in outs}
        for x in x_nhwc:
            it.set_tensor(inp["index"], x[None].astype(np.float32))
            it.invoke()
            for d in outs:
                rows[d["name"]].append(it.get_tensor(d["index"])[0].copy())
        return {k: np.stack(v) for k, v in rows.items()}

    return run


def onnx_runner(model: onnx.ModelProto, input_name: str) -> Runner:
    import onnxruntime as ort

    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]

    def run(x_nhwc: np.ndarray) -> dict[str, np.ndarray]:
        x = np.ascontiguousarray(x_nhwc.transpose(0, 3, 1, 2), dtype=np.float32)
        return dict(zip(names, sess.run(names, {input_name: x}), strict=True))

    return run


@dataclass(frozen=True)
class Verification:
    """Reference outputs (the TFLite model's, in the contract's form) and measured errors."""

    inputs_half_u8: np.ndarray  # (N, S/2, S/2, 3) RGB; the model input is this doubled
    reference: dict[str, np.ndarray]
    errors: dict[str, float]


def double(half_u8: np.ndarray) -> np.ndarray:
    """(N, h, w, 3) -> (N, 2h, 2w, 3): each pixel repeated 2 x 2 (stored inputs are halved)."""
    return np.repeat(np.repeat(half_u8, 2, axis=1), 2, axis=2)


def verify(
    inputs_half_u8: np.ndarray,
    normalise: Callable[[np.ndarray], np.ndarray],
    reference: Runner,
    candidate: Runner,
    to_contract: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]],
    bars: dict[str, float],
    scale: dict[str, float] | None = None,
) -> Verification:
    """Run both models on the inputs (the candidate as one batch and one by one) and measure
    the largest difference per output (times ``scale``: crop pixels for keypoints); raise
    ``ValueError`` above ``bars`` or when a batch differs from single calls."""
    x = normalise(double(inputs_half_u8))
    ref = to_contract(reference(x))
    got = candidate(x)
    singles = [candidate(x[i : i + 1]) for i in range(len(x))]
    errors: dict[str, float] = {}
    for name, bar in bars.items():
        err = float(np.abs(got[name] - ref[name]).max()) * (scale or {}).get(name, 1.0)
        errors[name] = err
        if not err <= bar:
            raise ValueError(f"output {name!r} differs from the TFLite reference by {err:.3g}")
        one = np.concatenate([s[name] for s in singles])
        batch_err = float(np.abs(one - got[name]).max())
        errors[f"{name}_batch_vs_single"] = batch_err
        if batch_err > 1e-4:
            raise ValueError(f"output {name!r}: a batch differs from single calls ({batch_err})")
    return Verification(inputs_half_u8, ref, errors)
