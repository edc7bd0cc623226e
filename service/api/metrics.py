"""Prometheus metrics, one registry per app (tests build many apps), in the spirit of Triton's
``nv_inference_*`` family: requests, per-stage latency, queue depth, batch sizes, model-call time.
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128)


class ServiceMetrics:
    """Also the batching workers' ``BatchObserver``.

    ``sextant_requests`` counts a request whose client went away before the answer as status
    499 (never sent), apart from the 504s of requests that ran out of time.
    """

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "sextant_requests", "HTTP requests by route and status", ["route", "status"], registry=r
        )
        self.request_latency = Histogram(
            "sextant_request_duration_seconds",
            "HTTP request latency",
            ["route"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.stage_latency = Histogram(
            "sextant_stage_duration_seconds",
            "time per pipeline stage of /v1/pose requests",
            ["stage"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.queue_depth = Gauge(
            "sextant_inference_queue_depth",
            "items waiting in a model's batching queue",
            ["model"],
            registry=r,
        )
        self.batch_size = Histogram(
            "sextant_inference_batch_size",
            "items per model call",
            ["model"],
            buckets=BATCH_BUCKETS,
            registry=r,
        )
        self.exec_count = Counter(
            "sextant_inference_exec_count", "model calls (batches) executed", ["model"], registry=r
        )
        self.inference_count = Counter(
            "sextant_inference_count", "items inferred (images or crops)", ["model"], registry=r
        )
        self.compute_duration = Histogram(
            "sextant_inference_compute_duration_seconds",
            "duration of one model call",
            ["model"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.in_flight = Gauge(
            "sextant_requests_in_flight", "HTTP requests being served now", registry=r
        )
        self.connections_closed = Counter(
            "sextant_connections_closed",
            "connections the server closed on a client: header_timeout, body_timeout, "
            "headers_too_large, evicted (to make room), refused (no room)",
            ["reason"],
            registry=r,
        )
        self.poses = Counter(
            "sextant_poses", "poses returned, by pipeline", ["pipeline"], registry=r
        )

    def on_batch(self, model: str, size: int, seconds: float) -> None:
        self.batch_size.labels(model).observe(size)
        self.exec_count.labels(model).inc()
        self.inference_count.labels(model).inc(size)
        self.compute_duration.labels(model).observe(seconds)

    def on_queue_depth(self, model: str, depth: int) -> None:
        self.queue_depth.labels(model).set(depth)

    def render(self) -> bytes:
        return generate_latest(self.registry)
