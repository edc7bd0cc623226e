"""A/B of service settings on the in-process pipeline: the same frames through one ``Runtime`` per
variant, variants interleaved round by round so that a noisy machine hurts them alike; prints the
median throughput and p50 of each variant at each concurrency.

    python benchmarks/ab_settings.py --store model_store --inputs examples \
        --variant base= --variant spin=onnx.allow_spinning=true \
        --variant t1=onnx.intra_op_threads=1 [--concurrency 1,8] [--rounds 3] [--duration 6]

A variant is ``NAME=key=value[,key=value...]`` with dotted settings keys (empty: the defaults).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from benchmarks.perf_inprocess import inprocess_step
from benchmarks.perf_report import read_frames
from service.runtime import Runtime
from service.settings import Settings


def parse_variant(text: str) -> tuple[str, dict[str, Any]]:
    """``NAME=a.b=v,c.d=w`` -> (NAME, {"a": {"b": v}, "c": {"d": w}}); values are JSON where
    they parse as JSON, else strings."""
    name, _, rest = text.partition("=")
    if not name:
        raise argparse.ArgumentTypeError(f"variant {text!r} has no name")
    tree: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        key, sep, raw = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"variant {name}: {item!r} is not key=value")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = tree
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return name, tree


async def measure(
    store: Path,
    pipeline: str | None,
    frames: list,
    overrides: dict[str, Any],
    a: argparse.Namespace,
) -> list[dict[str, Any]]:
    rt = Runtime(Settings.model_validate({"store": store, **overrides}))
    p = rt.pipeline(pipeline)
    await rt.start()
    try:
        return [await inprocess_step(rt, p, frames, n, a.duration, a.warmup) for n in a.concurrency]
    finally:
        await rt.stop()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, default=Path("model_store"))
    ap.add_argument("--pipeline")
    ap.add_argument("--inputs", type=Path, default=Path("examples"))
    ap.add_argument("--variant", action="append", type=parse_variant, required=True)
    ap.add_argument("--concurrency", type=lambda s: [int(x) for x in s.split(",")], default=[1, 8])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--warmup", type=float, default=1.5)
    a = ap.parse_args(argv)
    frames = read_frames(a.inputs, with_depth=True)
    results: dict[str, list[list[dict[str, Any]]]] = {name: [] for name, _ in a.variant}
    for r in range(a.rounds):
        for name, overrides in a.variant:
            print(f"[ab] round {r + 1}/{a.rounds}: {name}", file=sys.stderr)
            results[name].append(asyncio.run(measure(a.store, a.pipeline, frames, overrides, a)))
    print("| variant | concurrency | frames/s (median) | p50 ms (median) | rounds |")
    print("|---|---:|---:|---:|---:|")
    for name, rounds in results.items():
        for i, n in enumerate(a.concurrency):
            fps = statistics.median(rd[i]["throughput_fps"] for rd in rounds)
            p50 = statistics.median(rd[i]["p50_ms"] for rd in rounds)
            print(f"| {name} | {n} | {fps:.1f} | {p50:.1f} | {len(rounds)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
