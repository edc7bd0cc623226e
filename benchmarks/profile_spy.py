"""py-spy command lines, recordings and the statistics of ``benchmarks/profile_frame.py``:
process CPU time, the stage-time and request-window summaries."""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.profile_fold import BUCKETS, fold_text


def find_py_spy() -> str | None:
    here = Path(sys.executable).parent / "py-spy"
    return str(here) if here.is_file() else shutil.which("py-spy")


def proc_cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (all its threads), from /proc."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def self_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def load_avg() -> list[float] | None:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def native_works(py_spy: str, pid: int) -> bool:
    """Whether ``py-spy dump --native`` can read the process (it cannot everywhere)."""
    try:
        done = subprocess.run(
            [py_spy, "dump", "--native", "--pid", str(pid)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    except subprocess.TimeoutExpired:
        return False
    return done.returncode == 0


def spy_seconds(seconds: float) -> int:
    """py-spy's --duration takes whole seconds."""
    return max(1, round(seconds))


def py_spy_command(
    py_spy: str, pid: int, seconds: float, out: Path, a: argparse.Namespace, *, gil: bool = False
) -> list[str]:
    """``py-spy record`` of ``pid`` into ``out`` (collapsed stacks). Every thread at every
    tick (``--idle``): py-spy's own idle test reads the OS thread state and drops samples
    unevenly here, so the waits are told apart by their stacks instead (:func:`state_of`).
    ``gil``: only the thread that holds the GIL, so the samples over the ticks are the share of
    time the GIL was held."""
    cmd = [py_spy, "record", "--pid", str(pid), "--rate", str(a.rate), "--idle"]
    cmd += ["--duration", str(spy_seconds(seconds)), "--format", "raw", "-o", str(out)]
    if a.native:
        cmd.append("--native")
    if a.nonblocking:  # py-spy refuses it with --native
        cmd.append("--nonblocking")
    if gil:
        cmd.append("--gil")
    return cmd


def _read_raw(out: Path, stderr: str) -> str:
    text = out.read_text() if out.is_file() else ""
    if not text.strip():
        raise RuntimeError(
            "py-spy wrote no samples (it needs the right to attach: root, or "
            f"kernel.yama.ptrace_scope=0):\n{stderr[-1500:]}"
        )
    return text


def recording(text: str, stderr: str, seconds: float, rate: int, wall_s: float) -> dict[str, Any]:
    """The folded profile of one recording of ``seconds`` at ``rate``. py-spy stops after
    seconds x rate ticks, each a stack per thread (``--idle``), however long that takes
    (``wall_s``; it falls behind on a busy machine): thread samples per tick are threads in
    that state on average. Its own "Samples" counts thread samples."""
    m = re.search(r"Samples: (\d+) Errors: (\d+)", stderr)
    folded = fold_text(text)
    ticks = spy_seconds(seconds) * rate
    return {
        "folded": folded,
        "ticks": ticks,
        "wall_s": round(wall_s, 2),
        "ticks_per_s": round(ticks / wall_s, 1) if wall_s > 0 else None,
        "py_spy_samples": int(m.group(1)) if m else None,
        "py_spy_errors": int(m.group(2)) if m else None,
        "py_spy_behind": "behind in sampling" in stderr,
        "thread_samples": folded.samples,
        "running_threads": round(folded.samples / ticks, 2),
        "idle_threads": round(folded.idle / ticks, 2),
    }


def gil_recording(text: str, seconds: float, rate: int) -> dict[str, Any]:
    """A ``--gil`` recording of ``seconds`` x ``rate`` ticks: the share of the ticks at which
    the GIL was held, in all and per bucket (a tick where nobody held it leaves no sample)."""
    folded = fold_text(text, drop_idle=False)
    ticks = spy_seconds(seconds) * rate
    return {
        "seconds": seconds,
        "held_pct": round(100.0 * folded.samples / ticks, 1),
        "by_bucket_pct": {b: round(100.0 * folded.bucket_self[b] / ticks, 2) for b in BUCKETS},
        "top": [
            {"function": k, "held_pct": round(100.0 * n / ticks, 2), "bucket": folded.bucket_of(k)}
            for k, n in folded.func_self.most_common(5)
        ],
    }


def stage_stats(
    timings: Sequence[dict[str, float]], how: Any = statistics.median
) -> dict[str, float]:
    """Per stage of the service's ``timings_ms``: ``how`` (median, or mean) over the frames."""
    keys: list[str] = []
    for t in timings:
        keys += [k for k in t if k not in keys]
    return {k: round(how([float(t[k]) for t in timings if k in t]), 3) for k in keys}


@dataclass(frozen=True)
class Done:
    """One finished frame or request: when it started and ended (``time.monotonic``, the same
    clock in every process of this machine), its status and the service's stage timings."""

    start: float
    end: float
    ok: bool = True
    timings: dict[str, float] | None = None

    @property
    def ms(self) -> float:
        return (self.end - self.start) * 1000.0


def window_stats(done: Sequence[Done], lo: float, hi: float) -> dict[str, Any]:
    """Those that ended in [lo, hi): how many per second, latency percentiles, stage medians."""
    inside = [d for d in done if lo <= d.end < hi]
    ok = [d for d in inside if d.ok]
    lat = sorted(d.ms for d in ok)

    def pct(p: float) -> float | None:
        if not lat:
            return None
        return round(lat[min(len(lat) - 1, int(round(p / 100.0 * (len(lat) - 1))))], 2)

    return {
        "window_s": round(hi - lo, 2),
        "done": len(inside),
        "ok": len(ok),
        "errors": len(inside) - len(ok),
        "per_s": round(len(ok) / (hi - lo), 2) if hi > lo else 0.0,
        "p50_ms": pct(50),
        "p99_ms": pct(99),
        "stage_medians_ms": stage_stats([d.timings for d in ok if d.timings]),
        # the samples weigh each stage by its mean, not by its median
        "stage_means_ms": stage_stats([d.timings for d in ok if d.timings], statistics.fmean),
    }


def _cores(cpu_before: float | None, cpu_after: float | None, wall: float) -> float | None:
    if cpu_before is None or cpu_after is None or wall <= 0:
        return None
    return round((cpu_after - cpu_before) / wall, 2)
