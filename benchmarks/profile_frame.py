"""Where a frame's time goes: py-spy profiles of the service at c=1 and at saturation.

    python benchmarks/profile_frame.py [--seconds 15] [--store model_store] [--pipeline NAME]
        [--out-json profile.json] [--keep-raw DIR]        (make profile)

(a) **c=1 in process**: ``InProcessPipeline`` (``service/inprocess.py``) in a child process runs
the example frames one after another while ``py-spy record --format raw`` samples it; the
service's own per-stage timings (``PipelineResult.timings_ms`` and the decode time) give
medians and means. (b) **saturation over HTTP**: ``sextant serve`` on a free port, loaded by the
project's load generator (``service/bench/loadgen.py``, closed loop, concurrency 16) while
py-spy samples the server; req/s, p50 and p99 come from the load generator's samples. Each
situation first runs ``--baseline`` seconds without py-spy (to show what the profiler costs),
and after the recording ``--gil-seconds`` with ``py-spy --gil`` (the share of time the GIL is
held, and by what).

The collapsed stacks are folded into self-time and inclusive-time shares per function and per
stage bucket (:data:`BUCKETS`, by the rules in :data:`RULES`) and printed as markdown;
docs/performance-profile.md holds one run and its analysis. Samples of waiting threads (locks,
queues, epoll) are told apart by their stacks (:func:`state_of`) and left out of the shares.
py-spy sees Python threads only: the other threads of onnxruntime's intra-op pool are native and
never sampled, so each situation also reports the process's CPU time (from /proc).

Needs py-spy (the ``bench`` extra, which ``make bench`` and ``make profile`` install) and the
right to attach to a child process (root, or ``kernel.yama.ptrace_scope`` 0).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import profile_spy as spy  # noqa: E402
from benchmarks.profile_fold import Folded  # noqa: E402
from benchmarks.profile_report import markdown  # noqa: E402

PY_SPY_HINT = (
    "py-spy not found: install the bench extra (`make bench` does, or "
    "`.venv/bin/pip install -e '.[bench]'`; py-spy alone: `pip install py-spy==0.4.3`)"
)
SERVER_ENV = {"SEXTANT_LOG_LEVEL": "warning", "PYTHONPATH": str(ROOT)}
READY_TIMEOUT_S = 180.0
# -- (a) c=1 in process ------------------------------------------------------------------------
Frame = tuple[bytes, bytes | None, dict[str, Any]]


def read_frames(folder: Path, with_depth: bool) -> list[Frame]:
    """The frames of an examples/-style folder, as ``benchmarks/perf_report.py`` reads them."""
    from benchmarks.perf_report import read_frames as read

    frames = read(folder, with_depth)
    if not frames:
        raise SystemExit(f"{folder}: no frames (*.png, *.jpg and camera.json)")
    return frames


def inprocess_worker(a: argparse.Namespace) -> int:
    """The child of (a): warm up, print READY, run the frames one at a time until stdin
    closes, then write every frame's start, end and timings to ``a.worker``."""
    from service.inprocess import InProcessPipeline

    pipe = InProcessPipeline(a.store, a.pipeline)
    frames = read_frames(a.inputs, pipe.pipeline.needs_depth)
    stop = threading.Event()

    def wait_for_eof() -> None:
        sys.stdin.read()
        stop.set()

    def one(i: int) -> list[Any]:
        rgb, depth, camera = frames[i % len(frames)]
        t0 = time.monotonic()
        result, decode_ms = pipe.estimate_bytes(rgb, depth, camera)
        t1 = time.monotonic()
        return [t0, t1, {"decode": decode_ms, **result.timings_ms, "total": (t1 - t0) * 1e3}]

    threading.Thread(target=wait_for_eof, daemon=True).start()
    i, warm_until = 0, time.monotonic() + a.warmup
    while time.monotonic() < warm_until and not stop.is_set():
        one(i)
        i += 1
    print("READY", flush=True)
    done = []
    while not stop.is_set():
        done.append(one(i))
        i += 1
    info = {
        "pipeline": pipe.pipeline.name,
        "kind": pipe.pipeline.kind,
        "intra_op_threads": pipe.settings.onnx.intra_op_threads,
        "done": done,
    }
    Path(a.worker).write_text(json.dumps(info))
    pipe.close()
    return 0


def _wait_for_ready(proc: subprocess.Popen[str], timeout_s: float) -> None:
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.strip() == "READY":
                ready.set()
                return

    threading.Thread(target=read, daemon=True).start()
    end = time.monotonic() + timeout_s
    while not ready.wait(0.2):
        if proc.poll() is not None:
            raise RuntimeError(f"the in-process worker exited with {proc.returncode}")
        if time.monotonic() > end:
            raise RuntimeError(f"the in-process worker was not ready after {timeout_s:g} s")


def _check_native(py_spy: str, pid: int, a: argparse.Namespace) -> None:
    if a.native and not spy.native_works(py_spy, pid):
        print("[profile] py-spy --native fails here: Python frames only", file=sys.stderr)
        a.native = False


def _spy_sync(cmd: list[str], seconds: float) -> str:
    """Run py-spy; its messages (on stdout, "Samples: N Errors: M" among them) and errors."""
    done = subprocess.run(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=seconds + 120
    )
    return done.stdout


def profile_inprocess(py_spy: str, a: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    out_json, raw, raw_gil = (
        tmp / "inprocess.json",
        tmp / "inprocess.txt",
        tmp / "inprocess-gil.txt",
    )
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(out_json)]
    cmd += ["--store", str(a.store), "--inputs", str(a.inputs), "--warmup", str(a.warmup)]
    if a.pipeline:
        cmd += ["--pipeline", a.pipeline]
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env={**os.environ, **SERVER_ENV},
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    gil_err = ""
    try:
        _wait_for_ready(proc, READY_TIMEOUT_S)
        _check_native(py_spy, proc.pid, a)
        t_base, cpu_base = time.monotonic(), spy.proc_cpu_s(proc.pid)
        if a.baseline > 0:
            print(f"[profile] (a) c=1 in process: {a.baseline:g} s unprofiled", file=sys.stderr)
            time.sleep(a.baseline)
        load_before, cpu0, t0 = spy.load_avg(), spy.proc_cpu_s(proc.pid), time.monotonic()
        print(f"[profile] (a) c=1 in process, pid {proc.pid}: {a.seconds:g} s", file=sys.stderr)
        err = _spy_sync(spy.py_spy_command(py_spy, proc.pid, a.seconds, raw, a), a.seconds)
        t1, cpu1 = time.monotonic(), spy.proc_cpu_s(proc.pid)
        if a.gil_seconds > 0:
            print(f"[profile] (a) GIL holders: {a.gil_seconds:g} s", file=sys.stderr)
            cmd = spy.py_spy_command(py_spy, proc.pid, a.gil_seconds, raw_gil, a, gil=True)
            gil_err = _spy_sync(cmd, a.gil_seconds)
        assert proc.stdin is not None
        proc.stdin.close()
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    rec = spy.recording(spy._read_raw(raw, err), err, a.seconds, a.rate, t1 - t0)
    if a.gil_seconds > 0:
        rec["gil"] = spy.gil_recording(spy._read_raw(raw_gil, gil_err), a.gil_seconds, a.rate)
    work = json.loads(out_json.read_text())
    done = [spy.Done(s, e, True, t) for s, e, t in work["done"]]
    rec.update(
        pipeline=work["pipeline"],
        kind=work["kind"],
        intra_op_threads=work["intra_op_threads"],
        profiled=spy.window_stats(done, t0, t1),
        unprofiled=spy.window_stats(done, t_base, t0) if a.baseline > 0 else None,
        process_cpu_cores=spy._cores(cpu0, cpu1, t1 - t0),
        process_cpu_cores_unprofiled=spy._cores(cpu_base, cpu0, t0 - t_base),
        load_avg_before=load_before,
        load_avg_after=spy.load_avg(),
    )
    return rec


# -- (b) saturation over HTTP ----------------------------------------------------------------
def pipeline_info(store: Path, name: str | None) -> tuple[str, bool]:
    from service.runtime import Runtime
    from service.settings import Settings

    probe = Runtime(Settings.model_validate({"store": store, "batching": {"warmup": False}}))
    p = probe.pipeline(name)
    return p.name, p.needs_depth


async def _spy(cmd: list[str]) -> str:
    """Run py-spy; its messages (on stdout, "Samples: N Errors: M" among them) and errors."""
    proc = await asyncio.create_subprocess_exec(
        *cmd, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT
    )
    out, _ = await proc.communicate()
    return out.decode(errors="replace")


class ObservedTransport(httpx.AsyncBaseTransport):
    """The load generator's HTTP transport, wrapped (``run_step(transport=...)``): it notes each
    pose request's start, end, status, stage timings and batch sizes, so that the load can be
    stopped (cancelled) whenever the recordings are done, however long py-spy takes."""

    def __init__(self, concurrency: int, path: str = "/v1/pose") -> None:
        limits = httpx.Limits(
            max_connections=concurrency + 2, max_keepalive_connections=concurrency + 2
        )
        self.inner = httpx.AsyncHTTPTransport(limits=limits)
        self.path = path
        self.done: list[spy.Done] = []
        self.batches: list[tuple[float, int | None, list[int]]] = []

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        t0 = time.monotonic()
        response = await self.inner.handle_async_request(request)
        if request.url.path != self.path:
            return response
        body = await response.aread()  # the client finds it read, and reads it no more
        t1 = time.monotonic()
        ok, timings = response.status_code == 200, None
        if ok:
            with contextlib.suppress(ValueError):
                doc = json.loads(body)
                timings = doc.get("timings_ms") if isinstance(doc, dict) else None
                batch = doc.get("batch") if isinstance(doc, dict) else None
                if isinstance(batch, dict):
                    self.batches.append((t1, batch.get("detector"), list(batch.get("pose", ()))))
        self.done.append(spy.Done(t0, t1, ok, timings if isinstance(timings, dict) else None))
        return response

    async def aclose(self) -> None:
        await self.inner.aclose()

    def batch_means(self, lo: float, hi: float) -> dict[str, float | None]:
        det = [d for t, d, _ in self.batches if lo <= t < hi and d is not None]
        pose = [b for t, _, p in self.batches if lo <= t < hi for b in p]
        return {
            "mean_detector_batch": round(statistics.mean(det), 2) if det else None,
            "mean_pose_batch": round(statistics.mean(pose), 2) if pose else None,
        }


async def _load_and_record(
    url: str, reqs: list[Any], py_spy: str, pid: int, tmp: Path, a: argparse.Namespace
) -> dict[str, Any]:
    """The load generator's closed loop at ``a.concurrency``: warm-up, ``a.baseline`` s
    unprofiled, ``a.seconds`` of py-spy's ticks, ``a.gil_seconds`` of GIL holders, then the
    load is stopped. py-spy counts ticks, not seconds: when it cannot keep up (native stacks
    of a busy server) a recording takes longer than asked, and the load lasts as long."""
    from service.bench.loadgen import StepConfig, run_step

    transport = ObservedTransport(a.concurrency)
    cfg = StepConfig(a.concurrency, duration_s=24 * 3600.0)  # until cancelled
    step = asyncio.create_task(run_step(url, reqs, cfg, progress=None, transport=transport))
    try:
        await asyncio.sleep(a.http_warmup)
        t_base, cpu_base, self_base = time.monotonic(), spy.proc_cpu_s(pid), spy.self_cpu_s()
        await asyncio.sleep(a.baseline)
        t0, cpu0, self0, load0 = (
            time.monotonic(),
            spy.proc_cpu_s(pid),
            spy.self_cpu_s(),
            spy.load_avg(),
        )
        err = await _spy(spy.py_spy_command(py_spy, pid, a.seconds, tmp / "http.txt", a))
        t1, cpu1, self1 = time.monotonic(), spy.proc_cpu_s(pid), spy.self_cpu_s()
        gil_err = ""
        if a.gil_seconds > 0:
            cmd = spy.py_spy_command(py_spy, pid, a.gil_seconds, tmp / "http-gil.txt", a, gil=True)
            gil_err = await _spy(cmd)
        if step.done():  # the load generator failed: say how
            step.result()
    finally:
        step.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await step
    done = transport.done
    return {
        "err": err,
        "gil_err": gil_err,
        "py_spy_wall_s": round(t1 - t0, 2),
        "profiled": spy.window_stats(done, t0, t1),
        "unprofiled": spy.window_stats(done, t_base, t0) if a.baseline > 0 else None,
        "server_cpu_cores": spy._cores(cpu0, cpu1, t1 - t0),
        "server_cpu_cores_unprofiled": spy._cores(cpu_base, cpu0, t0 - t_base),
        "loadgen_cpu_cores": spy._cores(self0, self1, t1 - t0),
        "loadgen_cpu_cores_unprofiled": spy._cores(self_base, self0, t0 - t_base),
        "load_avg_before": load0,
        "batch_from_responses": transport.batch_means(t0, t1),
    }


def profile_http(py_spy: str, a: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    from service.bench.inputs import load_inputs
    from service.testing.server import free_port, running, sextant_command

    name, needs_depth = pipeline_info(a.store, a.pipeline)
    reqs = load_inputs(a.inputs, pipeline=name, with_depth=needs_depth)
    port = free_port()
    with running(
        sextant_command(a.store, port),
        port,
        timeout_s=READY_TIMEOUT_S,
        env=SERVER_ENV,
        cwd=ROOT,
        name="sextant",
    ) as server:
        _check_native(py_spy, server.pid, a)
        print(
            f"[profile] (b) HTTP c={a.concurrency}, server pid {server.pid}: "
            f"{a.http_warmup:g} s warm-up, {a.baseline:g} s unprofiled, {a.seconds:g} s "
            f"profiled, {a.gil_seconds:g} s GIL holders",
            file=sys.stderr,
        )
        got = asyncio.run(_load_and_record(server.url, reqs, py_spy, server.pid, tmp, a))
    err, gil_err, wall = got.pop("err"), got.pop("gil_err"), got.pop("py_spy_wall_s")
    rec = spy.recording(spy._read_raw(tmp / "http.txt", err), err, a.seconds, a.rate, wall)
    if a.gil_seconds > 0:
        text = spy._read_raw(tmp / "http-gil.txt", gil_err)
        rec["gil"] = spy.gil_recording(text, a.gil_seconds, a.rate)
    rec.update(got, pipeline=name, concurrency=a.concurrency, load_avg_after=spy.load_avg())
    return rec


# -- arguments, main ---------------------------------------------------------------------------
def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="recorded per situation")
    ap.add_argument("--store", type=Path, default=Path("model_store"))
    ap.add_argument("--pipeline", default=None, help="default: the store's default pipeline")
    ap.add_argument("--inputs", type=Path, default=Path("examples"))
    ap.add_argument("--out-json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--keep-raw", type=Path, default=None, help="keep py-spy's raw files here")
    ap.add_argument("--rate", type=int, default=200, help="py-spy samples per second")
    ap.add_argument("--concurrency", type=int, default=16, help="HTTP closed-loop workers")
    ap.add_argument("--warmup", type=float, default=3.0, help="in-process warm-up, seconds")
    ap.add_argument("--http-warmup", type=float, default=2.0, help="HTTP warm-up, seconds")
    ap.add_argument("--baseline", type=float, default=5.0,
                    help="unprofiled seconds before each spy.recording (0: none)")  # fmt: skip
    ap.add_argument("--only", choices=["inprocess", "http"], default=None)
    ap.add_argument("--no-native", dest="native", action="store_false",
                    help="Python frames only (py-spy --native is tried by default)")  # fmt: skip
    ap.add_argument("--gil-seconds", type=float, default=5.0,
                    help="then record the GIL holder only, this long (0: skip)")  # fmt: skip
    ap.add_argument("--nonblocking", action="store_true",
                    help="py-spy --nonblocking (so --no-native): no pauses")  # fmt: skip
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.nonblocking:
        a.native = False
    a.command = "python benchmarks/profile_frame.py " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    return a


def _public(rec: dict[str, Any]) -> dict[str, Any]:
    folded: Folded = rec.pop("folded")
    rec["buckets"] = folded.bucket_table()
    rec["top"] = folded.top_functions()
    return rec


def main(argv: list[str] | None = None) -> int:
    a = parse_args(argv)
    if a.worker:
        return inprocess_worker(a)
    py_spy = spy.find_py_spy()
    if py_spy is None:
        print(PY_SPY_HINT, file=sys.stderr)
        return 2
    if not (a.store / "pipelines").is_dir():
        print(f"{a.store}: no pipelines/ folder (is this the model store?)", file=sys.stderr)
        return 2
    from service.bench.report import machine_info

    version = subprocess.run([py_spy, "--version"], capture_output=True, text=True).stdout
    r: dict[str, Any] = {
        "command": a.command.strip(),
        "machine": machine_info(),
        "py_spy_version": version.split()[-1] if version.strip() else "?",
        "rate": a.rate,
        "seconds": a.seconds,
        "gil_seconds": a.gil_seconds,
        "load_avg_start": spy.load_avg(),
    }
    tmp = Path(tempfile.mkdtemp(prefix="sextant-profile-"))
    try:
        if a.only in (None, "inprocess"):
            r["inprocess"] = profile_inprocess(py_spy, a, tmp)
        if a.only in (None, "http"):
            r["http"] = profile_http(py_spy, a, tmp)
        r["native"] = a.native
        r["load_avg_end"] = spy.load_avg()
        if a.keep_raw:
            a.keep_raw.mkdir(parents=True, exist_ok=True)
            for f in tmp.glob("*.txt"):
                shutil.copy(f, a.keep_raw / f.name)
        for key in ("inprocess", "http"):
            if key in r:
                r[key] = _public(r[key])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(markdown(r), end="")
    if a.out_json:
        a.out_json.write_text(json.dumps(r, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
