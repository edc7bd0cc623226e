"""``sextant bench``: load one server (the URL you give, default loopback) at each concurrency or
arrival rate, print a table, write ``bench.json`` / ``bench.md`` / ``bench.png``.

    sextant bench --url http://127.0.0.1:8080 --inputs examples/ \\
        --concurrency 1,2,4,8,16,32,64 --duration 20s --warmup 2s --out bench-out/
"""

from __future__ import annotations

import argparse
import asyncio
import re
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO, TypeVar

from service import __version__
from service.bench.inputs import InputsError, PreparedRequest, load_inputs
from service.bench.loadgen import StepConfig, run_step
from service.bench.report import best_step, format_table, machine_info, summarise_step, write_report

_N = TypeVar("_N", int, float)
_UNITS = {"ms": 0.001, "s": 1.0, "m": 60.0, "h": 3600.0, "": 1.0}


def parse_duration(text: str) -> float:
    """'20s', '500ms', '1.5m', '1h', '3' (seconds) -> seconds."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?)\s*(ms|s|m|h)?\s*", text, re.IGNORECASE)
    if m is None:
        raise argparse.ArgumentTypeError(f"not a duration: {text!r} (try 20s, 500ms, 1m)")
    return float(m.group(1)) * _UNITS[(m.group(2) or "").lower()]


def _positive_list(parse: Callable[[str], _N], what: str) -> Callable[[str], list[_N]]:
    """An argparse type: a comma-separated list of ``what`` (read by ``parse``), each > 0."""

    def read(text: str) -> list[_N]:
        try:
            values = [parse(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"not a comma-separated list of {what}: {text!r}"
            ) from None
        if not values or min(values) <= 0:
            raise argparse.ArgumentTypeError(f"{what} must be > 0")
        return values

    return read


_int_list = _positive_list(int, "integers")
_float_list = _positive_list(float, "numbers")


async def run_bench(
    url: str,
    requests: list[PreparedRequest],
    *,
    concurrency: list[int],
    duration_s: float,
    warmup_s: float = 2.0,
    rates: list[float] | None = None,
    arrival: str = "poisson",
    max_requests: int | None = None,
    path: str = "/v1/pose",
    api_key: str | None = None,
    timeout_s: float = 30.0,
    progress: TextIO | None = sys.stderr,
    label: str = "sextant",
) -> dict[str, Any]:
    """Every step in turn; the report as a JSON-ready dict. ``rates`` makes it open-loop, each
    rate with at most ``max(concurrency)`` requests in flight."""
    headers = {"Authorization": f"Bearer {api_key}"} if api_key else None
    if rates:
        configs = [
            StepConfig(max(concurrency), duration_s, warmup_s, rate=r, arrival=arrival,
                       max_requests=max_requests)
            for r in rates
        ]  # fmt: skip
    else:
        configs = [
            StepConfig(c, duration_s, warmup_s, max_requests=max_requests) for c in concurrency
        ]
    started = datetime.now(UTC).isoformat(timespec="seconds")
    steps = []
    for cfg in configs:
        tag = f"[{label} rate={cfg.rate:g}]" if cfg.rate else f"[{label} c={cfg.concurrency}]"
        run = await run_step(
            url, requests, cfg, path=path, headers=headers, timeout_s=timeout_s,
            progress=progress, label=tag,
        )  # fmt: skip
        steps.append(summarise_step(run))
    return {
        "tool": "sextant bench",
        "version": __version__,
        "label": label,
        "url": url,
        "path": path,
        "started_utc": started,
        "machine": machine_info(),
        "mode": "open" if rates else "closed",
        "arrival": arrival if rates else None,
        "duration_s": duration_s,
        "warmup_s": warmup_s,
        "max_requests": max_requests,
        "inputs": [r.name for r in requests],
        "steps": steps,
        "best": best_step(steps),
    }


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this run."""
    parts = ["sextant bench", f"--url {args.url}", f"--inputs {args.inputs}",
             f"--duration {args.duration:g}s", f"--warmup {args.warmup:g}s"]  # fmt: skip
    if args.rate:
        parts.append("--rate " + ",".join(f"{r:g}" for r in args.rate))
        parts.append(f"--arrival {args.arrival}")
    parts.append("--concurrency " + ",".join(map(str, args.concurrency)))
    for flag, value in (("--pipeline", args.pipeline), ("--max-requests", args.max_requests)):
        if value is not None:
            parts.append(f"{flag} {value}")
    if args.depth is not None:
        parts.append("--depth" if args.depth else "--no-depth")
    return " ".join(parts)


def _bench(args: argparse.Namespace) -> int:
    try:
        requests = load_inputs(args.inputs, pipeline=args.pipeline, with_depth=args.depth)
    except (InputsError, OSError, ValueError) as exc:
        print(f"sextant bench: {exc}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    report = asyncio.run(
        run_bench(
            args.url.rstrip("/"),
            requests,
            concurrency=args.concurrency,
            duration_s=args.duration,
            warmup_s=args.warmup,
            rates=args.rate,
            arrival=args.arrival,
            max_requests=args.max_requests,
            path=args.path,
            api_key=args.api_key,
            timeout_s=args.timeout,
            progress=None if args.quiet else sys.stderr,
            label=args.label,
        )
    )
    report["command"] = _command(args)
    report["wall_s"] = round(time.monotonic() - t0, 2)
    print(format_table(report["steps"]), end="")
    paths = write_report(report, args.out)
    print(f"wrote {paths['json']}, {paths['md']}, {paths['png']}", file=sys.stderr)
    return 0 if any(s["ok"] for s in report["steps"]) else 1


def add_bench_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "bench",
        help="load-test a running server and report throughput, latency and batching",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--url", default="http://127.0.0.1:8080", help="base URL of the server")
    p.add_argument("--inputs", type=Path, default=Path("examples"),
                   help="folder of RGB frames (+ <stem>_depth.png) and camera.json")  # fmt: skip
    p.add_argument("--concurrency", type=_int_list, default=[1, 2, 4, 8, 16, 32, 64],
                   help="closed-loop workers per step (default 1,2,...,64)")  # fmt: skip
    p.add_argument("--duration", type=parse_duration, default=20.0,
                   help="measured time per step (default 20s)")  # fmt: skip
    p.add_argument("--warmup", type=parse_duration, default=2.0,
                   help="unmeasured time before each step (default 2s)")  # fmt: skip
    p.add_argument("--rate", type=_float_list, default=None,
                   help="open loop: arrival rates in req/s, comma-separated (in-flight capped "
                        "at max concurrency)")  # fmt: skip
    p.add_argument("--arrival", choices=["poisson", "fixed"], default="poisson")
    p.add_argument("--max-requests", type=int, default=None, help="cap per step (measured)")
    p.add_argument("--pipeline", default=None, help="pipeline name (default: the server's)")
    depth = p.add_mutually_exclusive_group()
    depth.add_argument("--depth", dest="depth", action="store_true", default=None,
                       help="require depth for every frame")  # fmt: skip
    depth.add_argument("--no-depth", dest="depth", action="store_false", help="never send depth")
    p.add_argument("--path", default="/v1/pose", help="endpoint path (default /v1/pose)")
    p.add_argument("--api-key", default=None, help="sent as Authorization: Bearer")
    p.add_argument("--timeout", type=parse_duration, default=30.0, help="per request (default 30s)")
    p.add_argument("--out", type=Path, default=Path("bench-out"), help="report folder")
    p.add_argument("--label", default="sextant", help="series name in the report")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=_bench)
