"""The performance report: ``make bench`` -> ``docs/performance.md`` and its plots.

In one run on one machine: (1) raw onnxruntime throughput of the pipeline's two models at batch
1/8/32; (2) the in-process pipeline (decode -> detect -> crop -> pose -> solve through
``Runtime`` + ``PosePipeline.estimate``), one frame at a time and N frames concurrently; (3) the
service over HTTP (``sextant bench`` against a server started here on 127.0.0.1); (4) a naive
FastAPI app (batch 1, no queues) and the same pipeline under LitServe's batching; (5) scaling with
objects per image and image size; then the geometry micro-benchmarks, the GPU section (1 and 2
on onnxruntime's CUDA provider, ``bench_gpu.py``; skipped without one) and the targets.

    python benchmarks/perf_report.py [--store model_store] [--inputs examples] [--quick]

With no pipelines in ``--store`` it builds the test suite's fixture store (tiny constant graphs)
and says so: such figures measure the serving machinery, not a trained model.

The sections live beside this file: ``perf_inprocess.py`` (1, 2, 5), ``perf_http.py`` (3, 4) and
``perf_markdown.py`` (the targets, the page and its plots).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_gpu import gpu_section  # noqa: E402
from benchmarks.perf_http import http_sections  # noqa: E402
from benchmarks.perf_inprocess import Frame, inprocess_sections  # noqa: E402
from benchmarks.perf_markdown import evaluate_targets, write_markdown, write_plots  # noqa: E402
from service.bench.cli import parse_duration  # noqa: E402
from service.bench.report import machine_info  # noqa: E402
from service.runtime import Runtime  # noqa: E402
from service.settings import Settings  # noqa: E402


# -- setup -----------------------------------------------------------------------------------
def resolve_store(store: Path, tmp: Path) -> tuple[Path, str | None]:
    if (store / "pipelines").is_dir() and any((store / "pipelines").glob("*.json")):
        return store, None
    from service.testing.stores import build_store  # needs onnx: only without real pipelines

    fixture = tmp / "fixture_store"
    build_store(fixture)
    return fixture, (
        f"`{store}` has no pipelines yet, so this run used the test suite's **fixture store** "
        "(tiny constant ONNX graphs built by `service/testing/stores.py`): the figures measure the "
        "serving machinery (HTTP, decoding, batching, geometry), not a trained model."
    )


def resolve_inputs(inputs: Path, tmp: Path) -> Path:
    if inputs.is_dir() and (inputs / "camera.json").is_file():
        return inputs
    from service.testing.stores import CAMERA, scene_images

    folder = tmp / "inputs"
    folder.mkdir(exist_ok=True)
    rgb, depth, _ = scene_images()
    (folder / "scene.png").write_bytes(rgb)
    (folder / "scene_depth.png").write_bytes(depth)
    (folder / "camera.json").write_text(json.dumps(CAMERA))
    return folder


def read_frames(folder: Path, with_depth: bool) -> list[Frame]:
    camera = json.loads((folder / "camera.json").read_text())
    frames: list[Frame] = []
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in (".png", ".jpg", ".jpeg") or p.stem.endswith("_depth"):
            continue
        d = folder / f"{p.stem}_depth.png"
        frames.append(
            (p.read_bytes(), d.read_bytes() if with_depth and d.is_file() else None, camera)
        )
    return frames


# -- geometry, arguments, main ---------------------------------------------------------------
def geometry_section() -> str | None:
    script = ROOT / "benchmarks" / "bench_geometry.py"
    if not script.is_file():
        return None
    print("[perf] geometry micro-benchmarks", file=sys.stderr)
    try:
        done = subprocess.run(
            [sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True, timeout=300
        )
    except subprocess.TimeoutExpired:
        return "(bench_geometry.py did not finish within 300 s)"
    return (
        done.stdout if done.returncode == 0 else f"(exit {done.returncode})\n{done.stderr[-2000:]}"
    )


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, default=Path("model_store"))
    ap.add_argument("--inputs", type=Path, default=Path("examples"))
    ap.add_argument("--pipeline", default=None, help="default: the store's default pipeline")
    ap.add_argument("--duration", type=parse_duration, default=None, help="per step (default 8s)")
    ap.add_argument("--quick", action="store_true", help="short steps, for a smoke run")
    ap.add_argument("--out", type=Path, default=Path("docs/performance.md"))
    ap.add_argument("--no-geometry", action="store_true", help="skip bench_geometry.py")
    a = ap.parse_args(argv)
    a.command = "python benchmarks/perf_report.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    a.duration = a.duration or (1.5 if a.quick else 8.0)
    a.warmup = 0.5 if a.quick else 2.0
    a.budget = 0.3 if a.quick else 1.5
    a.concurrency = [1, 4, 16] if a.quick else [1, 2, 4, 8, 16, 32, 64]
    a.inproc = [1, 16] if a.quick else [1, 8, 32]
    a.sizes = (0.5, 1.0, 2.0) if a.quick else (0.5, 1.0, 2.0, 3.0)
    return a


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    t0 = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="sextant-perf-"))
    try:
        store, note = resolve_store(a.store, tmp)
        inputs = resolve_inputs(a.inputs, tmp)
        probe = Runtime(Settings.model_validate({"store": store, "batching": {"warmup": False}}))
        needs_depth = probe.pipeline(a.pipeline).needs_depth
        del probe
        frames = read_frames(inputs, needs_depth)
        r: dict[str, Any] = {
            "command": a.command.strip(),
            "quick": a.quick,
            "store": str(a.store),
            "store_note": note,
            "inputs": str(inputs),
            "frames": len(frames),
            "with_depth": needs_depth,
            "machine": machine_info(),
            "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        }
        with_depth = frames if needs_depth else read_frames(inputs, True)
        r.update(asyncio.run(inprocess_sections(store, a.pipeline, frames, a, with_depth)))
        r["settings"] = {"intra_op_threads": r.pop("intra_op_threads")}
        # one line and no figures without onnxruntime's CUDA provider (benchmarks/bench_gpu.py)
        r["gpu"] = asyncio.run(gpu_section(store, a.pipeline, frames, a))
        print(f"[perf] {r['gpu'].get('skipped') or 'GPU section done'}", file=sys.stderr)
        http_sections(store, inputs, r, a)
        r["geometry"] = None if a.no_geometry else geometry_section()
        r["targets"] = evaluate_targets(r)
        r["wall_s"] = time.monotonic() - t0
        img_dir = a.out.parent / a.out.stem
        write_plots(r, img_dir)
        write_markdown(r, a.out, img_dir)
        (img_dir / "results.json").write_text(json.dumps(r, indent=1, default=str) + "\n")
        print(f"[perf] wrote {a.out} and {img_dir}/ in {r['wall_s']:.0f} s", file=sys.stderr)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
