"""The performance report: ``make bench`` -> ``docs/performance.md`` and its plots.

In one run on one machine: (1) raw onnxruntime throughput of the pipeline's two models at batch
1/8/32; (2) the in-process pipeline (decode -> detect -> crop -> pose -> solve through
``Runtime`` + ``PosePipeline.estimate``), one frame at a time and N frames concurrently; (3) the
service over HTTP (``sextant bench`` against a server started here on 127.0.0.1); (4) a naive
FastAPI app (batch 1, no queues) and the same pipeline under LitServe's batching; (5) scaling with
objects per image and image size; then the geometry micro-benchmarks, and the targets.

    python benchmarks/perf_report.py [--store model_store] [--inputs examples] [--quick]

With no pipelines in ``--store`` it builds the test suite's fixture store (tiny constant graphs)
and says so: such figures measure the serving machinery, not a trained model.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import httpx  # noqa: E402
import numpy as np  # noqa: E402

from service.api.requests import RawPose, decode_pose  # noqa: E402
from service.api.schemas import PoseOptions  # noqa: E402
from service.bench.cli import run_bench  # noqa: E402
from service.bench.inputs import load_inputs  # noqa: E402
from service.bench.plot import Series, line_chart, side_by_side, write_png  # noqa: E402
from service.bench.report import format_table, machine_info  # noqa: E402
from service.pipeline.detector import Detections  # noqa: E402
from service.pipeline.runner import PosePipeline, PoseQuery  # noqa: E402
from service.runtime import Runtime  # noqa: E402
from service.settings import Settings  # noqa: E402

BATCHES = (1, 8, 32)
OBJECT_COUNTS = (1, 4, 8)
Frame = tuple[bytes, bytes | None, dict[str, Any]]


# -- setup -----------------------------------------------------------------------------------
def resolve_store(store: Path, tmp: Path) -> tuple[Path, str | None]:
    if (store / "pipelines").is_dir() and any((store / "pipelines").glob("*.json")):
        return store, None
    from tests.support.stores import build_store

    fixture = tmp / "fixture_store"
    build_store(fixture)
    return fixture, (
        f"`{store}` has no pipelines yet, so this run used the test suite's **fixture store** "
        "(tiny constant ONNX graphs built by `tests/support/stores.py`): the figures measure the "
        "serving machinery (HTTP, decoding, batching, geometry), not a trained model."
    )


def resolve_inputs(inputs: Path, tmp: Path) -> Path:
    if inputs.is_dir() and (inputs / "camera.json").is_file():
        return inputs
    from tests.support.stores import scene_images

    folder = tmp / "inputs"
    folder.mkdir(exist_ok=True)
    rgb, depth, _ = scene_images()
    (folder / "scene.png").write_bytes(rgb)
    (folder / "scene_depth.png").write_bytes(depth)
    from tests.support.stores import CAMERA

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


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def served(cmd: list[str], ready_url: str, log: Path, timeout_s: float = 180.0) -> Iterator[None]:
    """Run a server in its own process group until the block ends; wait for ``ready_url``."""
    env = {**os.environ, "SEXTANT_LOG_LEVEL": "warning", "PYTHONPATH": str(ROOT)}
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            end = time.monotonic() + timeout_s
            while True:
                if proc.poll() is not None:
                    raise RuntimeError(f"{cmd[1]} exited: {log.read_text()[-2000:]}")
                try:
                    if httpx.get(ready_url, timeout=1.0).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > end:
                    raise RuntimeError(f"{cmd[1]} not ready after {timeout_s:g} s")
                time.sleep(0.3)
            yield
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)


# -- (1) raw onnxruntime -----------------------------------------------------------------------
def raw_model_throughput(rt: Runtime, p: PosePipeline, budget_s: float) -> list[dict[str, Any]]:
    rng = np.random.default_rng(0)
    rows = []
    for model in (p.detector, p.pose_model):
        for b in BATCHES:
            feeds = {}
            for spec in model.manifest.inputs:
                shape = [b] + [
                    d if d > 0 else max(model.manifest.preprocess.num_points, 1)
                    for d in spec.shape[1:]
                ]
                feeds[spec.name] = rng.standard_normal(shape).astype(spec.dtype)
            for _ in range(2):
                model.session.run(feeds)
            times: list[float] = []
            start = time.perf_counter()
            while time.perf_counter() - start < budget_s or len(times) < 3:
                t0 = time.perf_counter()
                model.session.run(feeds)
                times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            rows.append(
                {
                    "model": model.manifest.name,
                    "role": model.manifest.role,
                    "batch": b,
                    "calls": len(times),
                    "ms_per_call": med * 1e3,
                    "items_per_s": b / med,
                }
            )
    return rows


# -- (2) in-process pipeline ---------------------------------------------------------------------
async def _one_frame(rt: Runtime, p: PosePipeline, frame: Frame) -> tuple[float, int]:
    t0 = time.perf_counter()
    raw = RawPose(frame[0], frame[1], frame[2], PoseOptions(), 0.0)
    d = await asyncio.to_thread(decode_pose, raw, rt.settings)
    q = PoseQuery(
        rgb=d.rgb,
        K=d.camera.K(),
        deadline=time.monotonic() + 60.0,
        depth_mm=d.depth_mm if p.needs_depth else None,
    )
    result = await p.estimate(q)
    return (time.perf_counter() - t0) * 1e3, result.batch_detector


async def inprocess_step(
    rt: Runtime, p: PosePipeline, frames: list[Frame], n: int, duration_s: float, warmup_s: float
) -> dict[str, Any]:
    lat: list[float] = []
    batches: list[int] = []
    t_start = time.monotonic()
    measure_at, end = t_start + warmup_s, t_start + warmup_s + duration_s
    t_last = measure_at

    async def worker(k: int) -> None:
        nonlocal t_last
        i = k
        while time.monotonic() < end:
            started = time.monotonic()
            ms, b = await _one_frame(rt, p, frames[i % len(frames)])
            i += n
            if started >= measure_at:
                lat.append(ms)
                batches.append(b)
                t_last = max(t_last, time.monotonic())

    await asyncio.gather(*(worker(k) for k in range(n)))
    window = max(t_last - measure_at, 1e-9)
    return {
        "concurrency": n,
        "frames": len(lat),
        "throughput_fps": len(lat) / window,
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "mean_det_batch": float(np.mean(batches)),
    }


# -- (5) scaling -------------------------------------------------------------------------------
def _query(rt: Runtime, p: PosePipeline, frame: Frame, max_det: int = 50) -> PoseQuery:
    d = decode_pose(RawPose(frame[0], frame[1], frame[2], PoseOptions(), 0.0), rt.settings)
    return PoseQuery(
        rgb=d.rgb,
        K=d.camera.K(),
        deadline=time.monotonic() + 600.0,
        depth_mm=d.depth_mm if p.needs_depth else None,
        max_detections=max_det,
    )


def objects_scaling(rt: Runtime, p: PosePipeline, frame: Frame, budget_s: float) -> list[dict]:
    """Crop, pose-model and solve time for K copies of the frame's best detection."""
    q = _query(rt, p, frame, max_det=max(OBJECT_COUNTS))
    det = p.detector_worker.run_now([p.detector_job(q.rgb)])[0]
    if isinstance(det, Exception) or len(det) == 0:
        h, w = q.rgb.shape[:2]
        det = Detections(
            np.array([[w * 0.4, h * 0.4, w * 0.6, h * 0.6]]), np.array([0.9]), np.array([0])
        )
    best = int(np.argmax(det.scores))
    rows = []
    for k in OBJECT_COUNTS:
        dk = Detections(
            np.repeat(det.boxes_xyxy[best : best + 1], k, axis=0),
            np.full(k, float(det.scores[best])),
            np.repeat(det.class_idx[best : best + 1], k),
        )
        crop_ms, pose_ms, solve_ms = [], [], []
        start = time.perf_counter()
        while time.perf_counter() - start < budget_s or len(solve_ms) < 5:
            t0 = time.perf_counter()
            crops = p.crops(q, dk)
            t1 = time.perf_counter()
            outs = p.pose_worker.run_now([c.job for c in crops]) if crops else []
            t2 = time.perf_counter()
            _, s_ms, _ = p.solve_all(crops, list(outs), q)
            crop_ms.append((t1 - t0) * 1e3)
            pose_ms.append((t2 - t1) * 1e3)
            solve_ms.append(s_ms)
        rows.append(
            {
                "objects": k,
                "crops": len(crops),
                "crop_ms": statistics.median(crop_ms),
                "pose_ms": statistics.median(pose_ms),
                "solve_ms": statistics.median(solve_ms),
            }
        )
    return rows


async def size_scaling(
    rt: Runtime, p: PosePipeline, frame: Frame, factors: tuple[float, ...], budget_s: float
) -> list[dict]:
    rgb = cv2.imdecode(np.frombuffer(frame[0], np.uint8), cv2.IMREAD_COLOR)
    depth = (
        cv2.imdecode(np.frombuffer(frame[1], np.uint8), cv2.IMREAD_UNCHANGED)
        if frame[1] is not None
        else None
    )
    ext = ".jpg" if frame[0][:2] == b"\xff\xd8" else ".png"
    rows = []
    for f in factors:
        size = (round(rgb.shape[1] * f), round(rgb.shape[0] * f))
        img = cv2.imencode(ext, cv2.resize(rgb, size, interpolation=cv2.INTER_AREA))[1].tobytes()
        dep = (
            cv2.imencode(".png", cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST))[
                1
            ].tobytes()
            if depth is not None
            else None
        )
        cam = {k: (v * f if k in ("fx", "fy", "cx", "cy") else v) for k, v in frame[2].items()}
        if "width" in cam:
            cam.update(width=size[0], height=size[1])
        lat = []
        start = time.perf_counter()
        await _one_frame(rt, p, (img, dep, cam))
        while time.perf_counter() - start < budget_s or len(lat) < 5:
            lat.append((await _one_frame(rt, p, (img, dep, cam)))[0])
        rows.append(
            {
                "width": size[0],
                "height": size[1],
                "megapixels": size[0] * size[1] / 1e6,
                "p50_ms": statistics.median(lat),
                "frames": len(lat),
            }
        )
    return rows


# -- report ------------------------------------------------------------------------------------
def _f(v: float | None, nd: int = 1) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def _at(steps: list[dict], c: int) -> dict | None:
    return next((s for s in steps if s["concurrency"] == c), None)


def evaluate_targets(r: dict[str, Any]) -> list[tuple[str, str, bool | None]]:
    svc = r["http"].get("sextant") or []
    naive = r["http"].get("naive") or []
    lit = r["http"].get("litserve") or []
    inproc = r["inprocess"]
    out: list[tuple[str, str, bool | None]] = []
    sat = max((s["throughput_rps"] for s in svc), default=None)
    batched = max((s["throughput_fps"] for s in inproc if s["concurrency"] > 1), default=None)
    if sat is not None and batched:
        out.append(
            (
                "service throughput at saturation >= 90% of in-process batched",
                f"{sat:.1f} vs {batched:.1f} req/s ({100 * sat / batched:.0f}%)",
                sat >= 0.9 * batched,
            )
        )
    s16, n16 = _at(svc, 16), _at(naive, 16)
    if s16 and n16 and n16["throughput_rps"] > 0:
        ratio = s16["throughput_rps"] / n16["throughput_rps"]
        out.append(
            (
                ">= 1.5x the naive baseline at concurrency 16",
                f"{s16['throughput_rps']:.1f} vs {n16['throughput_rps']:.1f} req/s ({ratio:.2f}x)",
                ratio >= 1.5,
            )
        )
    if svc and lit and any(s["latency_ms"] for s in lit):
        peak = max((s for s in lit if s["latency_ms"]), key=lambda s: s["throughput_rps"])
        ok = [
            s
            for s in svc
            if s["latency_ms"] and s["latency_ms"]["p99"] <= peak["latency_ms"]["p99"]
        ]
        best = max(ok, key=lambda s: s["throughput_rps"], default=None)
        met = best is not None and best["throughput_rps"] >= peak["throughput_rps"]
        detail = (
            f"LitServe peak {peak['throughput_rps']:.1f} req/s at p99 "
            f"{peak['latency_ms']['p99']:.1f} ms (c={peak['concurrency']}); service best at "
            f"p99 <= that: "
            + (f"{best['throughput_rps']:.1f} req/s (c={best['concurrency']})" if best else "none")
        )
        out.append((">= LitServe's throughput at equal or lower p99", detail, met))
    s1 = _at(svc, 1)
    single = _at(inproc, 1)
    if s1 and s1["latency_ms"] and single:
        out.append(
            (
                "p50 at concurrency 1 <= in-process single-frame latency + 3 ms",
                f"{s1['latency_ms']['p50']:.1f} vs {single['p50_ms']:.1f} + 3 ms",
                s1["latency_ms"]["p50"] <= single["p50_ms"] + 3.0,
            )
        )
    objs = r["objects"]
    if len(objs) >= 2:
        slope = float(np.polyfit([o["objects"] for o in objs], [o["solve_ms"] for o in objs], 1)[0])
        out.append(
            (
                "each extra object per image costs <= 0.5 ms of solve time",
                f"{slope:.3f} ms per object (least-squares slope)",
                slope <= 0.5,
            )
        )
    return out


def write_markdown(r: dict[str, Any], out: Path, img_dir: Path) -> None:
    rel = os.path.relpath(img_dir, out.parent)
    L: list[str] = []
    m = r["machine"]
    L += [
        "# Performance",
        "",
        f"Generated by `{r['command']}` on {r['date']} in {r['wall_s']:.0f} s.",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores available (1-minute load average "
        f"{m['load_avg_1m']} at the start), Python {m['python']}. Store "
        f"`{r['store']}`, pipeline `{r['pipeline']}` ({r['kind']}), inputs `{r['inputs']}` "
        f"({r['frames']} frames{', with depth' if r['with_depth'] else ''}). Load generator, "
        "servers and models share the same cores, so HTTP figures include the client's CPU.",
        "",
    ]
    if r["store_note"]:
        L += [f"> **Note.** {r['store_note']}", ""]
    if r["quick"]:
        L += [
            "> **Quick run** (`--quick`): short steps for a smoke test; do not quote these "
            "figures.",
            "",
        ]
    L += ["## Targets", "", "| target | measured | met |", "|---|---|---|"]
    for name, detail, met in r["targets"]:
        L.append(f"| {name} | {detail} | {'yes' if met else 'no' if met is not None else '–'} |")
    L += [
        "",
        "## 1. Raw onnxruntime throughput (in process, no HTTP, no decoding)",
        "",
        f"Command: `{r['command']}` (section 1): `session.run` on random inputs, "
        f"{r['settings']['intra_op_threads']} intra-op threads, median call time.",
        "",
        "| model | role | batch | ms / call | items / s |",
        "|---|---|---:|---:|---:|",
    ]
    for row in r["raw"]:
        L.append(
            f"| {row['model']} | {row['role']} | {row['batch']} | {row['ms_per_call']:.2f} | "
            f"{row['items_per_s']:.1f} |"
        )
    for role in ("detector", "pose"):
        rows = [x for x in r["raw"] if x["role"] == role]
        if rows:
            b = max(rows, key=lambda x: x["items_per_s"])
            L.append(
                f"\nBest batch size for the {role}: **{b['batch']}** "
                f"({b['items_per_s']:.1f} items/s)."
            )
    L += [
        "",
        f"![raw onnxruntime throughput]({rel}/raw_onnxruntime.png)",
        "",
        "## 2. In-process pipeline (decode -> detect -> crop -> pose -> solve)",
        "",
        "`Runtime` + `PosePipeline.estimate` in one asyncio loop, N frames in flight, batching "
        "workers as configured by the store; no HTTP.",
        "",
        "| frames in flight | frames | frames / s | p50 ms | p99 ms | mean detector batch |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for s in r["inprocess"]:
        L.append(
            f"| {s['concurrency']} | {s['frames']} | {s['throughput_fps']:.1f} | "
            f"{s['p50_ms']:.1f} | {s['p99_ms']:.1f} | {s['mean_det_batch']:.2f} |"
        )
    L += [
        "",
        "## 3. The service over HTTP",
        "",
        f"Server: `{r['servers']['sextant']}`. Load: `{r['bench_command']}` "
        "(closed loop, client-measured latency; server split = medians of `timings_ms`).",
        "",
    ]
    L.append(format_table(r["http"].get("sextant") or []))
    L += ["## 4. Alternatives on the same models and inputs", ""]
    for name, title in (
        ("naive", "Naive FastAPI, batch 1 per request (`benchmarks/naive_app.py`)"),
        ("litserve", "LitServe with batching (`benchmarks/litserve_app.py`)"),
    ):
        L += [f"### {title}", "", f"Server: `{r['servers'].get(name, '–')}`.", ""]
        if r["http"].get(name) is None:
            L += [f"Not measured: {r['errors'].get(name, 'skipped')}", ""]
        else:
            L.append(format_table(r["http"][name]))
    L += [
        f"![throughput and p99 against concurrency]({rel}/http.png)",
        "",
        "## 5. Scaling",
        "",
        "Objects per image: the frame's best detection repeated K times (identical crops), "
        "timed per stage in process.",
        "",
        "| objects | crop ms | pose model ms (one call) | solve ms |",
        "|---:|---:|---:|---:|",
    ]
    for o in r["objects"]:
        L.append(
            f"| {o['objects']} | {o['crop_ms']:.2f} | {o['pose_ms']:.2f} | {o['solve_ms']:.3f} |"
        )
    L += [
        "",
        "Image size: the first frame resized (intrinsics scaled), one frame at a time.",
        "",
        "| size | megapixels | p50 ms |",
        "|---|---:|---:|",
    ]
    for s in r["sizes"]:
        L.append(f"| {s['width']}x{s['height']} | {s['megapixels']:.2f} | {s['p50_ms']:.1f} |")
    L += ["", f"![scaling]({rel}/scaling.png)", ""]
    if r.get("geometry"):
        L += [
            "## Geometry micro-benchmarks",
            "",
            "Command: `python benchmarks/bench_geometry.py`",
            "",
            "```",
            r["geometry"].rstrip(),
            "```",
            "",
        ]
    out.write_text("\n".join(L) + "\n", encoding="utf-8")


def write_plots(r: dict[str, Any], img_dir: Path) -> None:
    img_dir.mkdir(parents=True, exist_ok=True)
    raw = [
        Series(
            name,
            [x["batch"] for x in r["raw"] if x["model"] == name],
            [x["items_per_s"] for x in r["raw"] if x["model"] == name],
        )
        for name in dict.fromkeys(x["model"] for x in r["raw"])
    ]
    write_png(
        str(img_dir / "raw_onnxruntime.png"),
        line_chart(raw, title="onnxruntime, in process", x_label="batch size", y_label="items/s"),
    )
    http = {k: v for k, v in r["http"].items() if v}
    thr = [
        Series(k, [s["concurrency"] for s in v], [s["throughput_rps"] for s in v])
        for k, v in http.items()
    ]
    p99 = [
        Series(
            k,
            [s["concurrency"] for s in v],
            [(s["latency_ms"] or {}).get("p99", float("nan")) for s in v],
        )
        for k, v in http.items()
    ]
    write_png(
        str(img_dir / "http.png"),
        side_by_side(
            line_chart(thr, title="throughput over HTTP", x_label="concurrency", y_label="req/s"),
            line_chart(p99, title="p99 latency (client)", x_label="concurrency", y_label="ms"),
        ),
    )
    objs, sizes = r["objects"], r["sizes"]
    k = [o["objects"] for o in objs]
    left = line_chart(
        [
            Series("solve", k, [o["solve_ms"] for o in objs]),
            Series("pose model", k, [o["pose_ms"] for o in objs]),
            Series("crop", k, [o["crop_ms"] for o in objs]),
        ],
        title="per stage vs objects per image",
        x_label="objects",
        y_label="ms",
        log2_x=False,
    )
    right = line_chart(
        [Series("p50", [s["megapixels"] for s in sizes], [s["p50_ms"] for s in sizes])],
        title="latency vs image size",
        x_label="megapixels",
        y_label="ms",
        log2_x=False,
    )
    write_png(str(img_dir / "scaling.png"), side_by_side(left, right))


# -- main --------------------------------------------------------------------------------------
async def inprocess_sections(
    store: Path, pipeline: str | None, frames: list[Frame], a: argparse.Namespace
) -> dict[str, Any]:
    rt = Runtime(Settings.model_validate({"store": store}))
    p = rt.pipeline(pipeline)
    await rt.start()
    try:
        out: dict[str, Any] = {"intra_op_threads": rt.settings.onnx.intra_op_threads}
        print("[perf] (1) raw onnxruntime", file=sys.stderr)
        out["raw"] = raw_model_throughput(rt, p, a.budget)
        print("[perf] (2) in-process pipeline", file=sys.stderr)
        out["inprocess"] = [
            await inprocess_step(rt, p, frames, n, a.duration, a.warmup) for n in a.inproc
        ]
        print("[perf] (5) scaling", file=sys.stderr)
        out["objects"] = objects_scaling(rt, p, frames[0], a.budget)
        out["sizes"] = await size_scaling(rt, p, frames[0], a.sizes, a.budget)
        out["pipeline"], out["kind"], out["needs_depth"] = p.name, p.kind, p.needs_depth
    finally:
        await rt.stop()
    return out


def http_sections(
    store: Path, inputs: Path, r: dict[str, Any], a: argparse.Namespace, tmp: Path
) -> None:
    py = sys.executable
    reqs = load_inputs(inputs, pipeline=r["pipeline"], with_depth=r["needs_depth"])
    servers = {
        "sextant": (
            [
                py,
                "-m",
                "service.cli",
                "serve",
                "--host",
                "127.0.0.1",
                "--port",
                "{port}",
                "--store",
                str(store),
            ],
            "/readyz",
        ),
        "naive": (
            [
                py,
                "benchmarks/naive_app.py",
                "--store",
                str(store),
                "--pipeline",
                r["pipeline"],
                "--port",
                "{port}",
            ],
            "/readyz",
        ),
        "litserve": (
            [
                py,
                "benchmarks/litserve_app.py",
                "--store",
                str(store),
                "--pipeline",
                r["pipeline"],
                "--port",
                "{port}",
            ],
            "/health",
        ),
    }
    r["http"], r["servers"], r["errors"] = {}, {}, {}
    for name, (cmd, ready) in servers.items():
        port = free_port()
        cmd = [c.replace("{port}", str(port)) for c in cmd]
        r["servers"][name] = " ".join(["python" if c == py else c for c in cmd])
        print(f"[perf] ({3 if name == 'sextant' else 4}) {name} over HTTP", file=sys.stderr)
        try:
            with served(cmd, f"http://127.0.0.1:{port}{ready}", tmp / f"{name}.log"):
                report = asyncio.run(
                    run_bench(
                        f"http://127.0.0.1:{port}",
                        reqs,
                        concurrency=a.concurrency,
                        duration_s=a.duration,
                        warmup_s=a.warmup,
                        label=name,
                    )
                )
            r["http"][name] = report["steps"]
        except (RuntimeError, OSError) as exc:
            r["http"][name] = None
            r["errors"][name] = str(exc).splitlines()[-1][:300] if str(exc) else repr(exc)
    r["bench_command"] = (
        f"sextant bench --url http://127.0.0.1:PORT --inputs {inputs} --concurrency "
        + ",".join(map(str, a.concurrency))
        + f" --duration {a.duration:g}s --warmup {a.warmup:g}s"
        + f" --pipeline {r['pipeline']}"
        + ("" if r["needs_depth"] else " --no-depth")
    )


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
    from service.bench.cli import parse_duration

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
        r.update(asyncio.run(inprocess_sections(store, a.pipeline, frames, a)))
        r["settings"] = {"intra_op_threads": r.pop("intra_op_threads")}
        http_sections(store, inputs, r, a, tmp)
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
