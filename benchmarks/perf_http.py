"""Sections (3) and (4) of the performance report: load over HTTP on 127.0.0.1.

(3) the service (``sextant serve``), (4) the naive FastAPI app (batch 1, no queues) and the same
pipeline under LitServe's batching; each server is started here on a free port, loaded with
``sextant bench``'s closed loop, and stopped.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path
from typing import Any

from service.bench.cli import run_bench
from service.bench.inputs import load_inputs
from service.testing.server import free_port, running, sextant_command

ROOT = Path(__file__).resolve().parents[1]
SERVER_ENV = {"SEXTANT_LOG_LEVEL": "warning", "PYTHONPATH": str(ROOT)}
READY_TIMEOUT_S = 180.0  # LitServe's worker process takes a while to load the models
SERVERS = ("sextant", "naive", "litserve")


def server_commands(store: Path, pipeline: str, port: int) -> dict[str, tuple[list[str], str]]:
    """Per server: its command line (run from the repository root) and its readiness path."""
    baseline = ["--store", str(store), "--pipeline", pipeline, "--port", str(port)]
    return {
        "sextant": (sextant_command(store, port), "/readyz"),
        "naive": ([sys.executable, "benchmarks/naive_app.py", *baseline], "/readyz"),
        "litserve": ([sys.executable, "benchmarks/litserve_app.py", *baseline], "/health"),
    }


def http_sections(store: Path, inputs: Path, r: dict[str, Any], a: argparse.Namespace) -> None:
    """Fill ``r["http"]`` (steps per server, None where it failed), ``r["servers"]`` (command
    lines), ``r["errors"]`` and ``r["bench_command"]``."""
    reqs = load_inputs(inputs, pipeline=r["pipeline"], with_depth=r["needs_depth"])
    r["http"], r["servers"], r["errors"] = {}, {}, {}
    for name in SERVERS:
        port = free_port()
        cmd, ready = server_commands(store, r["pipeline"], port)[name]
        r["servers"][name] = " ".join(["python" if c == sys.executable else c for c in cmd])
        print(f"[perf] ({3 if name == 'sextant' else 4}) {name} over HTTP", file=sys.stderr)
        try:
            with running(
                cmd,
                port,
                ready_path=ready,
                timeout_s=READY_TIMEOUT_S,
                env=SERVER_ENV,
                cwd=ROOT,
                name=name,
            ) as server:
                report = asyncio.run(
                    run_bench(
                        server.url,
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
