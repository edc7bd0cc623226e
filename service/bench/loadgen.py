"""The load generator: closed-loop (N workers, each sends its next request when the previous one
returns) or open-loop (arrivals at a fixed rate, Poisson or evenly spaced), bounded in time and in
count, against one base URL that the user gave. Latency is measured here, on the client.

Each step runs ``warmup_s`` whose requests are discarded, then ``duration_s`` that is measured;
``/metrics`` is scraped at both ends of the measured window for the batch-size histogram deltas.
"""

from __future__ import annotations

import asyncio
import random
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

import httpx

from service.bench.inputs import PreparedRequest

MAX_IN_FLIGHT_OPEN_LOOP = 512


@dataclass(frozen=True)
class Sample:
    """One measured request. ``status`` is the HTTP status, or the transport error's class name."""

    started_s: float  # since the step began, seconds
    latency_ms: float
    status: int | str
    timings_ms: dict[str, float] | None = None
    batch_detector: int | None = None
    batch_pose: tuple[int, ...] = ()
    poses: int | None = None


@dataclass(frozen=True)
class StepConfig:
    """One step: ``concurrency`` workers (closed loop), or ``rate`` arrivals/s (open loop, with
    at most ``concurrency`` requests in flight; arrivals beyond are counted as ``dropped``)."""

    concurrency: int
    duration_s: float
    warmup_s: float = 0.0
    rate: float | None = None
    arrival: str = "poisson"
    max_requests: int | None = None
    seed: int = 0


@dataclass
class StepRun:
    config: StepConfig
    samples: list[Sample] = field(default_factory=list)
    window_s: float = 0.0
    dropped: int = 0
    metrics_before: dict[str, dict[str, Any]] | None = None
    metrics_after: dict[str, dict[str, Any]] | None = None


def parse_histogram(text: str, name: str, label: str = "model") -> dict[str, dict[str, Any]]:
    """From Prometheus exposition text, one histogram's per-``label`` count, sum and cumulative
    buckets: ``{"det": {"count": 12.0, "sum": 30.0, "buckets": {"1.0": 3.0, ..., "+Inf": 12.0}}}``.
    """
    out: dict[str, dict[str, Any]] = {}
    for line in text.splitlines():
        if not line.startswith(name) or line.startswith("#"):
            continue
        head, _, value = line.rpartition(" ")
        metric, _, labels_text = head.partition("{")
        labels = dict(
            (k, v.strip('"'))
            for k, _, v in (p.partition("=") for p in labels_text.rstrip("}").split(",") if p)
        )
        key = labels.get(label)
        if key is None:
            continue
        entry = out.setdefault(key, {"count": 0.0, "sum": 0.0, "buckets": {}})
        suffix = metric[len(name) :]
        if suffix == "_count":
            entry["count"] = float(value)
        elif suffix == "_sum":
            entry["sum"] = float(value)
        elif suffix == "_bucket" and "le" in labels:
            entry["buckets"][labels["le"]] = float(value)
    return out


async def scrape_batch_sizes(client: httpx.AsyncClient) -> dict[str, dict[str, Any]] | None:
    """The ``sextant_inference_batch_size`` histogram, or None where /metrics is not served."""
    try:
        r = await client.get("/metrics", timeout=5.0)
    except httpx.HTTPError:
        return None
    if r.status_code != 200:
        return None
    return parse_histogram(r.text, "sextant_inference_batch_size") or None


async def _send(
    client: httpx.AsyncClient, path: str, req: PreparedRequest, t_step: float
) -> Sample:
    t0 = time.perf_counter()
    started = time.monotonic() - t_step
    try:
        r = await client.post(path, content=req.body, headers={"Content-Type": req.content_type})
    except httpx.HTTPError as exc:
        return Sample(started, (time.perf_counter() - t0) * 1000.0, type(exc).__name__)
    latency_ms = (time.perf_counter() - t0) * 1000.0
    if r.status_code != 200:
        return Sample(started, latency_ms, r.status_code)
    try:
        body = r.json()
    except ValueError:
        return Sample(started, latency_ms, "BadJSON")
    batch = body.get("batch") if isinstance(body, dict) else None
    timings = body.get("timings_ms") if isinstance(body, dict) else None
    poses = body.get("poses") if isinstance(body, dict) else None
    return Sample(
        started,
        latency_ms,
        200,
        timings_ms=timings if isinstance(timings, dict) else None,
        batch_detector=batch.get("detector") if isinstance(batch, dict) else None,
        batch_pose=tuple(batch.get("pose", ())) if isinstance(batch, dict) else (),
        poses=len(poses) if isinstance(poses, list) else None,
    )


class Progress:
    """A live status line: rewritten in place on a terminal, one line every few seconds
    elsewhere (a log file or a pipe)."""

    def __init__(self, stream: TextIO | None, label: str, every_s: float = 3.0) -> None:
        self.stream = stream
        self.label = label
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.every_s = every_s
        self._last = -1e9

    def show(self, run: StepRun, elapsed_s: float, total_s: float, *, final: bool = False) -> None:
        if self.stream is None:
            return
        if not (self.tty or final or elapsed_s - self._last >= self.every_s):
            return
        self._last = elapsed_s
        done = len(run.samples)
        errors = sum(1 for s in run.samples if s.status != 200)
        measured = max(elapsed_s - run.config.warmup_s, 0.0)
        rate = done / measured if measured > 0 else 0.0
        recent = sorted(s.latency_ms for s in run.samples[-200:])
        p50 = recent[len(recent) // 2] if recent else 0.0
        phase = "warmup" if elapsed_s < run.config.warmup_s else "measure"
        text = (
            f"{self.label} {phase} {elapsed_s:5.1f}/{total_s:.1f} s  done {done}  "
            f"errors {errors}  {rate:7.1f} req/s  p50 {p50:7.1f} ms"
        )
        self.stream.write(f"\r{text}\x1b[K" if self.tty else text + "\n")
        self.stream.flush()

    def end(self) -> None:
        if self.stream is not None and self.tty:
            self.stream.write("\n")
            self.stream.flush()


@dataclass
class _Sender:
    """Sends a step's requests in turn and keeps the samples of those started after warm-up."""

    client: httpx.AsyncClient
    path: str
    requests: Sequence[PreparedRequest]
    run: StepRun
    t_step: float  # time.monotonic() when the step began
    cursor: int = 0

    def next_request(self) -> PreparedRequest:
        req = self.requests[self.cursor % len(self.requests)]
        self.cursor += 1
        return req

    async def send(self, req: PreparedRequest) -> None:
        sample = await _send(self.client, self.path, req, self.t_step)
        if sample.started_s >= self.run.config.warmup_s:
            self.run.samples.append(sample)


async def _closed_loop(sender: _Sender) -> None:
    cfg, t_step = sender.run.config, sender.t_step
    measure_at = t_step + cfg.warmup_s
    end = measure_at + cfg.duration_s
    issued = 0

    async def worker() -> None:
        nonlocal issued
        while True:
            now = time.monotonic()
            if now >= end or (cfg.max_requests is not None and issued >= cfg.max_requests):
                return
            if now >= measure_at:
                issued += 1
            await sender.send(sender.next_request())

    await asyncio.gather(*(worker() for _ in range(cfg.concurrency)))


async def _open_loop(sender: _Sender) -> None:
    run, t_step = sender.run, sender.t_step
    cfg = run.config
    if cfg.rate is None or cfg.rate <= 0:
        raise ValueError("open loop needs a rate > 0")
    rng = random.Random(cfg.seed)
    end = t_step + cfg.warmup_s + cfg.duration_s
    in_flight: set[asyncio.Task[None]] = set()
    issued = 0
    next_at = t_step

    while next_at < end and (cfg.max_requests is None or issued < cfg.max_requests):
        delay = next_at - time.monotonic()
        if delay > 0:
            await asyncio.sleep(delay)
        measuring = next_at >= t_step + cfg.warmup_s
        if len(in_flight) >= cfg.concurrency:
            run.dropped += int(measuring)
        else:
            task = asyncio.create_task(sender.send(sender.next_request()))
            in_flight.add(task)
            task.add_done_callback(in_flight.discard)
            issued += int(measuring)
        gap = 1.0 / cfg.rate
        next_at += rng.expovariate(cfg.rate) if cfg.arrival == "poisson" else gap
    if in_flight:
        await asyncio.gather(*in_flight)


async def run_step(
    base_url: str,
    requests: Sequence[PreparedRequest],
    config: StepConfig,
    *,
    path: str = "/v1/pose",
    headers: dict[str, str] | None = None,
    timeout_s: float = 30.0,
    progress: TextIO | None = sys.stderr,
    label: str = "",
    transport: httpx.AsyncBaseTransport | None = None,
) -> StepRun:
    """Run one step against ``base_url`` and return its measured samples."""
    if config.concurrency < 1 or config.duration_s <= 0:
        raise ValueError("concurrency must be >= 1 and duration > 0")
    limits = httpx.Limits(
        max_connections=config.concurrency + 2, max_keepalive_connections=config.concurrency + 2
    )
    run = StepRun(config)
    async with httpx.AsyncClient(
        base_url=base_url, headers=headers, timeout=timeout_s, limits=limits, transport=transport
    ) as client:
        t_step = time.monotonic()
        total_s = config.warmup_s + config.duration_s
        shower = Progress(progress, label or f"[c={config.concurrency}]")

        async def watch() -> None:
            scraped = False
            while True:
                elapsed = time.monotonic() - t_step
                if not scraped and elapsed >= config.warmup_s:
                    scraped = True
                    run.metrics_before = await scrape_batch_sizes(client)
                shower.show(run, elapsed, total_s)
                await asyncio.sleep(0.25)

        watcher = asyncio.create_task(watch())
        if config.warmup_s <= 0:
            run.metrics_before = await scrape_batch_sizes(client)
        try:
            loop = _open_loop if config.rate is not None else _closed_loop
            await loop(_Sender(client, path, requests, run, t_step))
        finally:
            watcher.cancel()
        shower.show(run, time.monotonic() - t_step, total_s, final=True)
        shower.end()
        last_end = max(
            (s.started_s + s.latency_ms / 1000.0 for s in run.samples), default=config.warmup_s
        )
        run.window_s = max(last_end - config.warmup_s, 1e-9)
        run.metrics_after = await scrape_batch_sizes(client)
    return run
