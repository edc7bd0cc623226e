"""A bounded soak test: ``make soak`` (10 min) or ``python benchmarks/soak.py --duration 60s``.

Starts its own server on 127.0.0.1 (a free port) with the bundled ``model_store`` when it holds
pipelines, else with the test fixture store built in a temporary folder (the output says which).
Then:

1. a closed-loop probe (``--probe-concurrency`` clients back to back for ``--probe``) finds the
   saturation throughput;
2. an open-loop run sends requests at a constant ``--load`` fraction (default 0.7) of it for
   ``--duration``, on a fixed schedule that does not wait for answers, sampling the server's RSS
   from ``/proc/<pid>/status`` every second and the latency per ``--window``.

It reports errors (any non-200 or transport failure), p99 drift (last window against the first
window after ``--warmup``) and RSS growth over the same span, against the targets: zero errors,
RSS growth < 10 %, p99 drift < 20 %. Exits 1 when a target is missed, 2 when the server fails.
The last stdout line is a JSON summary.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service.bench.cli import parse_duration  # noqa: E402
from service.testing.server import ServerFailed, free_port, running, sextant_command  # noqa: E402

TARGET_RSS_GROWTH = 0.10
TARGET_P99_DRIFT = 0.20


@dataclass
class Window:
    start_s: float
    latencies_ms: list[float] = field(default_factory=list)
    errors: int = 0
    rss_mb: list[float] = field(default_factory=list)

    def p(self, q: float) -> float:
        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else float("nan")


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def choose_store(tmp: Path) -> tuple[Path, str, bytes, dict[str, Any]]:
    """(store, description, rgb bytes, camera) for the bundled store or the fixture store."""
    bundled = ROOT / "model_store"
    if any((bundled / "pipelines").glob("*.json")):
        camera = json.loads((ROOT / "examples/camera.json").read_text())
        camera = {k: camera[k] for k in ("fx", "fy", "cx", "cy", "depth_scale") if k in camera}
        rgb = (ROOT / "examples/scene.jpg").read_bytes()
        return bundled, f"bundled store {bundled} (examples/scene.jpg)", rgb, camera
    from service.testing.stores import build_store

    scenario = build_store(tmp / "store")
    return (
        scenario.store,
        f"fixture store built in {scenario.store} (model_store has no pipelines)",
        scenario.rgb_png,
        scenario.camera,
    )


class Load:
    """Sends pose requests; records (send time, latency, ok) relative to ``t0``."""

    def __init__(self, client: httpx.AsyncClient, rgb: bytes, camera: dict[str, Any]) -> None:
        self.client = client
        ctype = "image/jpeg" if rgb[:2] == b"\xff\xd8" else "image/png"
        # encoded once: the client's CPU goes to sending, not to building multipart bodies
        req = httpx.Request(
            "POST",
            "http://soak/v1/pose",
            files={"rgb": ("rgb", rgb, ctype)},
            data={"camera": json.dumps(camera)},
        )
        self.body = req.read()
        self.headers = {"content-type": req.headers["content-type"]}
        self.samples: list[tuple[float, float, bool]] = []
        self.statuses: dict[str, int] = {}
        self.max_send_lag_s = 0.0

    async def one(self, t0: float) -> None:
        sent = time.monotonic()
        try:
            r = await self.client.post("/v1/pose", content=self.body, headers=self.headers)
            ok, key = r.status_code == 200, str(r.status_code)
        except httpx.HTTPError as exc:
            ok, key = False, type(exc).__name__
        self.statuses[key] = self.statuses.get(key, 0) + 1
        self.samples.append((sent - t0, (time.monotonic() - sent) * 1000.0, ok))


async def closed_loop(load: Load, concurrency: int, seconds: float) -> float:
    """Requests per second with ``concurrency`` clients sending back to back."""
    t0 = time.monotonic()
    end = t0 + seconds

    async def client() -> None:
        while time.monotonic() < end:
            await load.one(t0)

    await asyncio.gather(*(client() for _ in range(concurrency)))
    return len(load.samples) / (time.monotonic() - t0)


async def open_loop(
    load: Load, rate: float, seconds: float, pid: int, rss: list[tuple[float, float]]
) -> None:
    """Constant arrival rate: request i is sent at ``t0 + i / rate`` whatever came back."""
    t0 = time.monotonic()
    tasks: set[asyncio.Task[None]] = set()

    async def sample_rss() -> None:
        while True:
            rss.append((time.monotonic() - t0, rss_mb(pid)))
            await asyncio.sleep(1.0)

    sampler = asyncio.create_task(sample_rss())
    i = 0
    while (due := i / rate) < seconds and time.monotonic() - t0 < seconds:
        delay = t0 + due - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        else:  # the client itself is behind its schedule: worth knowing when reading p99
            load.max_send_lag_s = max(load.max_send_lag_s, -delay)
        task = asyncio.create_task(load.one(t0))
        tasks.add(task)
        task.add_done_callback(tasks.discard)
        i += 1
    if tasks:
        await asyncio.wait(tasks)
    sampler.cancel()
    rss.append((time.monotonic() - t0, rss_mb(pid)))


def windows(
    samples: list[tuple[float, float, bool]], rss: list[tuple[float, float]], width_s: float
) -> list[Window]:
    count = int(max([s[0] for s in samples] + [r[0] for r in rss] + [0.0]) // width_s) + 1
    out = [Window(start_s=k * width_s) for k in range(count)]
    for sent, ms, ok in samples:
        w = out[min(int(sent // width_s), count - 1)]
        w.latencies_ms.append(ms)
        w.errors += 0 if ok else 1
    for t, mb in rss:
        out[min(int(t // width_s), count - 1)].rss_mb.append(mb)
    return out


def soak(args: argparse.Namespace) -> int:
    with tempfile.TemporaryDirectory(prefix="sextant-soak-") as tmp:
        store, what, rgb, camera = choose_store(Path(tmp))
        print(f"store: {what}", flush=True)
        port = free_port()
        cmd = sextant_command(store, port)
        env = {"PYTHONPATH": str(ROOT)}
        try:
            with running(cmd, port, timeout_s=120.0, grace_s=30.0, env=env, cwd=ROOT) as server:
                print(
                    f"server pid {server.pid} on port {port}; RSS {rss_mb(server.pid):.1f} MB",
                    flush=True,
                )
                sat, rate, load, rss = asyncio.run(drive(args, server.url, server.pid, rgb, camera))
        except ServerFailed as exc:
            print(f"server failed: {exc}", file=sys.stderr)
            return 2
        return report(args, sat, rate, load, rss, what)


async def drive(
    args: argparse.Namespace, url: str, pid: int, rgb: bytes, camera: dict[str, Any]
) -> tuple[float, float, Load, list[tuple[float, float]]]:
    """The closed-loop probe, then the open-loop run: (saturation, rate, load, RSS samples)."""
    limits = httpx.Limits(max_connections=256, max_keepalive_connections=64)
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=60.0) as client:
        probe = Load(client, rgb, camera)
        sat = await closed_loop(probe, args.probe_concurrency, args.probe)
        probe_errors = sum(1 for s in probe.samples if not s[2])
        rate = args.load * sat
        print(
            f"probe: {sat:.1f} req/s saturated with {args.probe_concurrency} clients "
            f"over {args.probe:g} s ({probe_errors} errors); open loop at "
            f"{rate:.1f} req/s ({args.load:.0%}) for {args.duration:g} s",
            flush=True,
        )
        load = Load(client, rgb, camera)
        rss: list[tuple[float, float]] = []
        await open_loop(load, rate, args.duration, pid, rss)
    return sat, rate, load, rss


def report(
    args: argparse.Namespace,
    sat: float,
    rate: float,
    load: Load,
    rss: list[tuple[float, float]],
    what: str,
) -> int:
    ws = windows(load.samples, rss, args.window)
    print(f"{'window':>10} {'req':>6} {'err':>4} {'p50 ms':>8} {'p99 ms':>8} {'RSS MB':>8}")
    for w in ws:
        mb = w.rss_mb[-1] if w.rss_mb else float("nan")
        print(
            f"{w.start_s:>9.0f}s {len(w.latencies_ms):>6} {w.errors:>4} {w.p(50):>8.1f} "
            f"{w.p(99):>8.1f} {mb:>8.1f}"
        )
    measured = [w for w in ws if w.start_s >= args.warmup and len(w.latencies_ms) >= 20]
    if len(measured) < 2:
        print(
            "too few windows after warm-up: run longer or use a smaller --window", file=sys.stderr
        )
        return 1
    first, last = measured[0], measured[-1]
    drift = (last.p(99) - first.p(99)) / first.p(99)
    rss_start = next((mb for t, mb in rss if t >= first.start_s), rss[0][1])
    rss_end = rss[-1][1]
    growth = (rss_end - rss_start) / rss_start
    errors = sum(1 for s in load.samples if not s[2])
    achieved = len(load.samples) / args.duration
    checks = {
        "zero errors": errors == 0,
        f"RSS growth < {TARGET_RSS_GROWTH:.0%}": growth < TARGET_RSS_GROWTH,
        f"p99 drift < {TARGET_P99_DRIFT:.0%}": drift < TARGET_P99_DRIFT,
    }
    print(
        f"requests {len(load.samples)} at {achieved:.1f} req/s; errors {errors} "
        f"{load.statuses}; the client sent at most {load.max_send_lag_s * 1000:.0f} ms late"
    )
    print(f"p99 first window {first.p(99):.1f} ms -> last {last.p(99):.1f} ms: drift {drift:+.1%}")
    print(f"RSS {rss_start:.1f} MB -> {rss_end:.1f} MB: growth {growth:+.1%}")
    # not a target, a reading aid: a steady climb differs from one noisy window
    mid_s = np.array([w.start_s + args.window / 2 for w in measured])
    slope_ms_per_min = float(np.polyfit(mid_s, [w.p(99) for w in measured], 1)[0]) * 60.0
    print(f"p99 trend over the measured windows: {slope_ms_per_min:+.1f} ms/min (least squares)")
    for name, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'}  {name}")
    print(
        json.dumps(
            {
                "store": what,
                "saturation_rps": round(sat, 2),
                "rate_rps": round(rate, 2),
                "duration_s": args.duration,
                "requests": len(load.samples),
                "errors": errors,
                "statuses": load.statuses,
                "p99_first_ms": round(first.p(99), 2),
                "p99_last_ms": round(last.p(99), 2),
                "p99_drift": round(drift, 4),
                "p50_all_ms": round(float(np.percentile([s[1] for s in load.samples], 50)), 2),
                "rss_start_mb": round(rss_start, 1),
                "rss_end_mb": round(rss_end, 1),
                "rss_growth": round(growth, 4),
                "p99_trend_ms_per_min": round(slope_ms_per_min, 2),
                "max_send_lag_ms": round(load.max_send_lag_s * 1000, 1),
                "passed": all(checks.values()),
            }
        )
    )
    return 0 if all(checks.values()) else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--duration",
        type=parse_duration,
        default=600.0,
        help="open-loop run length: 600, 60s, 3m (default 10m)",
    )
    ap.add_argument(
        "--probe", type=parse_duration, default=15.0, help="closed-loop probe length (default 15s)"
    )
    ap.add_argument("--probe-concurrency", type=int, default=8)
    ap.add_argument("--load", type=float, default=0.7, help="fraction of saturation (0.7)")
    ap.add_argument(
        "--window",
        type=parse_duration,
        default=None,
        help="latency window (default duration/10, at least 5s)",
    )
    ap.add_argument(
        "--warmup",
        type=parse_duration,
        default=None,
        help="windows starting before this are not compared (default one window)",
    )
    args = ap.parse_args(argv)
    if args.window is None:
        args.window = max(5.0, args.duration / 10.0)
    if args.warmup is None:
        args.warmup = args.window
    if not 0 < args.load <= 1:
        ap.error("--load must be in (0, 1]")
    # SIGTERM as Ctrl-C, so the server this started is stopped on the way out
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    return soak(args)


if __name__ == "__main__":
    sys.exit(main())
