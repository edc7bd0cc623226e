"""The performance report's GPU section: the store's models on onnxruntime's CUDA provider.

    python benchmarks/bench_gpu.py [--store model_store] [--inputs examples] [--quick]
    make bench-gpu

On one GPU: the GPU's name (``nvidia-smi``); (1) raw onnxruntime throughput of the pipeline's two
models (the bundled store's ``lmo-detector`` and ``lmo-kp2d``) at batch 1/8/32 through the
service's own session (``onnx.execution_provider=cuda``, so IO binding), median ms per call and
items/s; (2) the in-process pipeline's frames/s with N frames in flight on that provider, measured
as the CPU figure of ``perf_inprocess.py`` is; and the target ">= 200 frames/s end to end on a GPU".
It prints the section as markdown (``--json FILE`` also writes the figures).

Without ``CUDAExecutionProvider`` (the CPU build of onnxruntime, or no GPU) it prints one line,
"GPU section skipped: ...", and exits 0. The GPU build is the ``gpu`` extra (docs/performance.md,
"GPU"). ``make bench`` runs the same section and puts it in docs/performance.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.perf_inprocess import (  # noqa: E402
    Frame,
    inprocess_step,
    raw_model_throughput,
)
from service.runtime import Runtime  # noqa: E402
from service.settings import Settings  # noqa: E402
from service.store.sessions import PROVIDER_NAMES  # noqa: E402

TARGET_FPS = 200.0
TARGET = f">= {TARGET_FPS:.0f} frames/s end to end on a GPU (in-process pipeline)"


def provider_state(provider: str = "cuda") -> tuple[bool, list[str]]:
    """Whether this onnxruntime build offers ``provider``'s execution provider, and what it has."""
    import onnxruntime as ort

    available = list(ort.get_available_providers())
    return PROVIDER_NAMES[provider] in available, available


def skip_line(available: list[str], provider: str = "cuda") -> str:
    return (
        f"GPU section skipped: {PROVIDER_NAMES[provider]} not available "
        f"(providers: {', '.join(available)})"
    )


def gpu_name(device_id: int = 0) -> str | None:
    """The GPU's name from ``nvidia-smi``, or None without one."""
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return None
    try:
        done = subprocess.run(
            [exe, "--query-gpu=name", "--format=csv,noheader"],
            capture_output=True,
            text=True,
            timeout=20,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    names = [ln.strip() for ln in done.stdout.splitlines() if ln.strip()]
    if done.returncode != 0 or not names:
        return None
    return names[device_id] if device_id < len(names) else ", ".join(names)


async def measure(
    store: Path,
    pipeline: str | None,
    frames: list[Frame],
    a: argparse.Namespace,
    *,
    provider: str = "cuda",
    device_id: int = 0,
) -> dict[str, Any]:
    """Sections (1) and (2) of the CPU report on a ``Runtime`` whose sessions run on
    ``provider``: the same functions, the same budgets."""
    onnx = {"execution_provider": provider, "device_id": device_id}
    rt = Runtime(Settings.model_validate({"store": store, "onnx": onnx}))
    p = rt.pipeline(pipeline)
    await rt.start()
    try:
        model = rt.store.models[p.detector.manifest.name]
        out: dict[str, Any] = {
            "provider": getattr(model.session, "execution_provider", PROVIDER_NAMES[provider]),
            "device_id": device_id,
            "pipeline": p.name,
        }
        print(f"[perf] GPU (1) raw onnxruntime on {out['provider']}", file=sys.stderr)
        out["raw"] = raw_model_throughput(rt, p, a.budget)
        print("[perf] GPU (2) in-process pipeline", file=sys.stderr)
        out["inprocess"] = [
            await inprocess_step(rt, p, frames, n, a.duration, a.warmup) for n in a.inproc
        ]
    finally:
        await rt.stop()
    return out


async def gpu_section(*args: Any, provider: str = "cuda", device_id: int = 0) -> dict[str, Any]:
    """:func:`measure`'s results (same arguments), or ``{"skipped": reason}`` where the
    provider is missing."""
    ok, available = provider_state(provider)
    if not ok:
        return {"skipped": skip_line(available, provider), "providers": available}
    out = await measure(*args, provider=provider, device_id=device_id)
    out["gpu"] = gpu_name(device_id) or "unknown (no nvidia-smi)"
    return out


def gpu_target(g: dict[str, Any] | None) -> tuple[str, str, bool | None]:
    """The targets table's GPU row: met, not met, or skipped (None)."""
    if not g or g.get("skipped") or not g.get("inprocess"):
        reason = (g or {}).get("skipped") or "GPU section not run"
        return TARGET, reason.replace("GPU section skipped: ", "skipped: "), None
    best = max(g["inprocess"], key=lambda s: s["throughput_fps"])
    detail = (
        f"{best['throughput_fps']:.1f} frames/s at {best['concurrency']} in flight "
        f"({g['provider']}, {g['gpu']})"
    )
    return TARGET, detail, best["throughput_fps"] >= TARGET_FPS


# how to get the figures (and the service) on a GPU: the section's fixed text
HOWTO = [
    "`onnx.execution_provider` (`SEXTANT_ONNX__EXECUTION_PROVIDER`) `cuda` or `tensorrt` runs "
    "every model on onnxruntime's CUDA or TensorRT provider, on GPU `onnx.device_id`; "
    "`/v1/models` shows each model's `execution_provider`. It needs onnxruntime's GPU build in "
    "place of the CPU one (the two install the same `onnxruntime` package), with the CUDA and "
    "cuDNN libraries that release names:",
    "",
    "```",
    "pip uninstall -y onnxruntime && pip install 'onnxruntime-gpu==1.32.0'   # the `gpu` extra",
    "```",
    "",
    "(a later `pip install -e .` brings the CPU build back). A provider that the installed "
    "onnxruntime lacks, or that drops out when a session is created (its libraries failed to "
    "load), stops the start-up with a settings error naming it; the service never falls back "
    "to the CPU by itself. On the GPU each batch goes through an IO binding (inputs copied "
    "from host memory once, outputs allocated by onnxruntime on the device and copied back "
    "once); on the CPU it is a plain `session.run`. TensorRT runs in the graphs' own precision "
    "(fp16 off) and builds its engine during the warm-up, again each time a larger batch "
    "arrives (minutes, on big graphs).",
    "",
    "The figures below: `make bench-gpu` (`python benchmarks/bench_gpu.py`, one command, about "
    "a minute; `--quick` for a smoke run), or this report's run where CUDA is available.",
    "",
]


def gpu_markdown(g: dict[str, Any] | None, command: str) -> list[str]:
    """The report's "GPU" section, as lines of markdown."""
    L = ["## GPU", "", *HOWTO]
    if not g or g.get("skipped"):
        L += [f"**{(g or {}).get('skipped') or 'GPU section not run.'}**", ""]
        return L
    name, detail, met = gpu_target(g)
    L += [
        f"Command: `{command}`. GPU: **{g['gpu']}**, onnxruntime provider `{g['provider']}` "
        f"(device {g['device_id']}), pipeline `{g['pipeline']}`; inputs bound through IO binding.",
        "",
        "Raw onnxruntime, median call time on random inputs:",
        "",
        "| model | role | batch | ms / call | items / s |",
        "|---|---|---:|---:|---:|",
    ]
    for row in g["raw"]:
        L.append(
            f"| {row['model']} | {row['role']} | {row['batch']} | {row['ms_per_call']:.2f} | "
            f"{row['items_per_s']:.1f} |"
        )
    L += [
        "",
        "In-process pipeline (decode -> detect -> crop -> pose -> solve), N frames in flight:",
        "",
        "| frames in flight | frames | frames / s | p50 ms | p99 ms | mean detector batch |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for s in g["inprocess"]:
        L.append(
            f"| {s['concurrency']} | {s['frames']} | {s['throughput_fps']:.1f} | "
            f"{s['p50_ms']:.1f} | {s['p99_ms']:.1f} | {s['mean_det_batch']:.2f} |"
        )
    verdict = "met" if met else "not met"
    L += ["", f"Target {name}: **{verdict}** ({detail}).", ""]
    return L


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, default=Path("model_store"))
    ap.add_argument("--inputs", type=Path, default=Path("examples"))
    ap.add_argument("--pipeline", default=None, help="default: the store's default pipeline")
    ap.add_argument("--provider", choices=("cuda", "tensorrt"), default="cuda")
    ap.add_argument("--device-id", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="short steps, for a smoke run")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    a = ap.parse_args(argv)
    args = argv if argv is not None else sys.argv[1:]
    a.command = ("python benchmarks/bench_gpu.py " + " ".join(args)).strip()
    a.duration = 1.5 if a.quick else 8.0
    a.warmup = 0.5 if a.quick else 2.0
    a.budget = 0.3 if a.quick else 1.5
    a.inproc = [1, 16] if a.quick else [1, 8, 32, 64]
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    ok, available = provider_state(a.provider)
    if not ok:
        print(skip_line(available, a.provider))
        return 0
    from benchmarks.perf_report import read_frames, resolve_inputs, resolve_store

    tmp = Path(tempfile.mkdtemp(prefix="sextant-gpu-"))
    try:
        store, note = resolve_store(a.store, tmp)
        if note:
            print(f"> **Note.** {note}\n")
        probe = Runtime(Settings.model_validate({"store": store, "batching": {"warmup": False}}))
        needs_depth = probe.pipeline(a.pipeline).needs_depth
        del probe
        frames = read_frames(resolve_inputs(a.inputs, tmp), needs_depth)
        g = asyncio.run(
            gpu_section(store, a.pipeline, frames, a, provider=a.provider, device_id=a.device_id)
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("\n".join(gpu_markdown(g, a.command)))
    if a.json is not None:
        a.json.write_text(json.dumps(g, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
