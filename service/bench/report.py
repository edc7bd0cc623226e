"""Summaries of bench steps: throughput, client latency percentiles, errors, the server-side split
(queue wait / model compute / solve) and the batch sizes seen; written as JSON, a table and a PNG.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.bench.loadgen import StepRun
from service.bench.plot import Series, line_chart, side_by_side, write_png

PERCENTILES = (50, 90, 95, 99)


def _median(values: Sequence[float]) -> float | None:
    return float(statistics.median(values)) if values else None


def _batch_deltas(run: StepRun) -> dict[str, Any] | None:
    """Per model: calls, items and mean batch size in the measured window, from /metrics."""
    before, after = run.metrics_before, run.metrics_after
    if after is None:
        return None
    before = before or {}
    out: dict[str, Any] = {}
    for model, a in sorted(after.items()):
        b = before.get(model, {"count": 0.0, "sum": 0.0, "buckets": {}})
        calls = a["count"] - b["count"]
        items = a["sum"] - b["sum"]
        buckets = {le: a["buckets"][le] - b["buckets"].get(le, 0.0) for le in a["buckets"]}
        out[model] = {
            "calls": int(calls),
            "items": int(items),
            "mean_batch": round(items / calls, 2) if calls > 0 else None,
            "buckets_le": {le: int(v) for le, v in buckets.items()},
        }
    return out


def summarise_step(run: StepRun) -> dict[str, Any]:
    """The report entry of one step."""
    cfg = run.config
    ok = [s for s in run.samples if s.status == 200]
    errors = Counter(str(s.status) for s in run.samples if s.status != 200)
    lat = np.array([s.latency_ms for s in ok], dtype=np.float64)
    latency = (
        {f"p{p}": round(float(np.percentile(lat, p)), 2) for p in PERCENTILES}
        | {"mean": round(float(lat.mean()), 2), "max": round(float(lat.max()), 2)}
        if len(lat)
        else None
    )
    timed = [s.timings_ms for s in ok if s.timings_ms]

    def med(key: str) -> float | None:
        v = _median([float(t[key]) for t in timed if key in t])
        return round(v, 3) if v is not None else None

    server = None
    if timed:
        model = _median([float(t["detect"]) + float(t["pose"]) for t in timed if "detect" in t])
        total = med("total")
        pairs = [(s.latency_ms, s.timings_ms) for s in ok if s.timings_ms]
        overhead = _median([lat - float(t["total"]) for lat, t in pairs if "total" in t])
        server = {
            "queue_wait": med("queue_wait"),
            "model": round(model, 3) if model is not None else None,
            "detect": med("detect"),
            "pose": med("pose"),
            "solve": med("solve"),
            "decode": med("decode"),
            "total": total,
            "client_minus_server": round(overhead, 3) if overhead is not None else None,
        }
    det = Counter(s.batch_detector for s in ok if s.batch_detector is not None)
    pose = Counter(b for s in ok for b in s.batch_pose)
    return {
        "concurrency": cfg.concurrency,
        "rate": cfg.rate,
        "requests": len(run.samples),
        "ok": len(ok),
        "errors": dict(sorted(errors.items())),
        "dropped": run.dropped,
        "window_s": round(run.window_s, 3),
        "throughput_rps": round(len(ok) / run.window_s, 3) if run.window_s > 0 else 0.0,
        "latency_ms": latency,
        "server_median_ms": server,
        "poses_per_response": _median([float(s.poses) for s in ok if s.poses is not None]),
        "batch_from_responses": {
            "detector": {str(k): v for k, v in sorted(det.items())},
            "pose": {str(k): v for k, v in sorted(pose.items())},
            "detector_mean": round(sum(k * v for k, v in det.items()) / sum(det.values()), 2)
            if det
            else None,
        },
        "batch_from_metrics": _batch_deltas(run),
    }


def machine_info() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "python": platform.python_version(),
        "load_avg_1m": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "platform": platform.platform(),
    }


def best_step(steps: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The step of highest throughput."""
    return max(steps, key=lambda s: s["throughput_rps"], default=None)


def format_table(steps: Sequence[dict[str, Any]]) -> str:
    """A Markdown table of the steps."""
    head = (
        "| conc. | rate | ok | errors | req/s | p50 ms | p90 ms | p95 ms | p99 ms | queue ms | "
        "model ms | solve ms | det. batch |\n"
        "|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    rows = []
    for s in steps:
        lat = s["latency_ms"] or {}
        srv = s["server_median_ms"] or {}
        errs = ", ".join(f"{k}: {v}" for k, v in s["errors"].items()) or "0"

        def f(v: Any, nd: int = 1) -> str:
            return "–" if v is None else f"{v:.{nd}f}"

        rows.append(
            f"| {s['concurrency']} | {f(s['rate'])} | {s['ok']} | {errs} | "
            f"{s['throughput_rps']:.1f} | {f(lat.get('p50'))} | {f(lat.get('p90'))} | "
            f"{f(lat.get('p95'))} | {f(lat.get('p99'))} | {f(srv.get('queue_wait'), 2)} | "
            f"{f(srv.get('model'), 2)} | {f(srv.get('solve'), 2)} | "
            f"{f(s['batch_from_responses']['detector_mean'], 2)} |"
        )
    return head + "\n".join(rows) + "\n"


def plot_steps(
    runs: dict[str, Sequence[dict[str, Any]]], path: Path, *, x_key: str = "concurrency"
) -> None:
    """Throughput and p99 against concurrency (or rate), one series per label, as a PNG."""
    thr, p99 = [], []
    for label, steps in runs.items():
        xs = [float(s[x_key] or 0) for s in steps]
        thr.append(Series(label, xs, [float(s["throughput_rps"]) for s in steps]))
        p99.append(
            Series(
                label,
                xs,
                [float((s["latency_ms"] or {}).get("p99", float("nan"))) for s in steps],
            )
        )
    x_label = "concurrency" if x_key == "concurrency" else "arrival rate (req/s)"
    left = line_chart(thr, title="throughput", x_label=x_label, y_label="req/s")
    right = line_chart(p99, title="p99 latency (client)", x_label=x_label, y_label="ms")
    write_png(str(path), side_by_side(left, right))


def write_report(report: dict[str, Any], out_dir: Path, *, stem: str = "bench") -> dict[str, Path]:
    """``<stem>.json``, ``<stem>.md`` (the table) and ``<stem>.png`` in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"json": out_dir / f"{stem}.json", "md": out_dir / f"{stem}.md",
             "png": out_dir / f"{stem}.png"}  # fmt: skip
    paths["json"].write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    paths["md"].write_text(format_table(report["steps"]), encoding="utf-8")
    x_key = "rate" if report.get("mode") == "open" else "concurrency"
    plot_steps({report.get("label", "sextant"): report["steps"]}, paths["png"], x_key=x_key)
    return paths
