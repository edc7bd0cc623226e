"""Sections (3) and (4) of the performance report: load over HTTP on 127.0.0.1.

(3) the service (``sextant serve``), (4) the naive FastAPI app (batch 1, no queues) and the same
pipeline under LitServe's batching. All three are started here on free ports and stay up while
``sextant bench``'s closed loop takes one concurrency step on each in turn (the order rotating
from step to step): the servers are compared within a minute of each other, not over the
report's whole run, on a machine whose speed drifts by up to 2x within an hour. While one server
is measured the others are paused (SIGSTOP to their process groups, SIGCONT after): an idle
LitServe is not idle (its worker processes poll their queues, ~4% of a core), and on 2 cores that
cost the service 2-3 ms of p50 at concurrency 1.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from pathlib import Path
from typing import Any

from service.bench.cli import run_bench
from service.bench.inputs import load_inputs
from service.testing.server import ServerProcess, free_port, paused, running, sextant_command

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
    with contextlib.ExitStack() as stack:
        urls: dict[str, str] = {}
        servers: dict[str, ServerProcess] = {}
        for name in SERVERS:
            port = free_port()
            cmd, ready = server_commands(store, r["pipeline"], port)[name]
            r["servers"][name] = " ".join(["python" if c == sys.executable else c for c in cmd])
            print(f"[perf] ({3 if name == 'sextant' else 4}) starting {name}", file=sys.stderr)
            try:
                server = stack.enter_context(
                    running(
                        cmd,
                        port,
                        ready_path=ready,
                        timeout_s=READY_TIMEOUT_S,
                        env=SERVER_ENV,
                        cwd=ROOT,
                        name=name,
                    )
                )
            except (RuntimeError, OSError) as exc:
                r["http"][name] = None
                r["errors"][name] = _reason(exc)
                continue
            urls[name] = server.url
            servers[name] = server
            r["http"][name] = []
        for k, c in enumerate(a.concurrency):
            order = list(urls)[k % max(len(urls), 1) :] + list(urls)[: k % max(len(urls), 1)]
            for name in order:
                if r["http"][name] is None:
                    continue
                others = [s for n, s in servers.items() if n != name]
                try:
                    with paused(others):
                        report = asyncio.run(
                            run_bench(
                                urls[name],
                                reqs,
                                concurrency=[c],
                                duration_s=a.duration,
                                warmup_s=a.warmup,
                                label=name,
                            )
                        )
                    r["http"][name].extend(report["steps"])
                except (RuntimeError, OSError) as exc:
                    r["http"][name] = None
                    r["errors"][name] = _reason(exc)
    r["bench_command"] = (
        f"sextant bench --url http://127.0.0.1:PORT --inputs {inputs} --concurrency C"
        + f" --duration {a.duration:g}s --warmup {a.warmup:g}s"
        + f" --pipeline {r['pipeline']}"
        + ("" if r["needs_depth"] else " --no-depth")
        + " for C in "
        + ",".join(map(str, a.concurrency))
        + ", one step on each server in turn, the others paused"
    )


def _reason(exc: BaseException) -> str:
    return str(exc).splitlines()[-1][:300] if str(exc) else repr(exc)
