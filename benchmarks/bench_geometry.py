"""Micro-benchmarks of the geometry solvers: ``make bench-geometry``.

Prints a header naming the machine, then one line per solver: ``<name> <median_us>`` (median
wall time of one call, microseconds, over many repetitions with fixed inputs and seeds). Not a
test: nothing is asserted. OpenBLAS is limited to one thread (as a server handling concurrent
requests would run it) unless OPENBLAS_NUM_THREADS is already set; the header says which.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import importlib  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service.geometry.backproject import backproject_depth  # noqa: E402
from service.geometry.icp import refine_icp  # noqa: E402
from service.geometry.pnp import solve_pnp_ransac  # noqa: E402
from service.geometry.rigid import fit_rigid_ransac, kabsch  # noqa: E402
from service.geometry.transforms import box_keypoints_mm, matrix_from_quat_xyzw  # noqa: E402
from service.geometry.voting import vote_keypoints  # noqa: E402

K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
BOX = {"min_x": -37.93, "min_y": -38.80, "min_z": -45.88,
       "size_x": 75.87, "size_y": 77.60, "size_z": 91.77}  # fmt: skip


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _medians_us(
    fn: Callable[[], object], *, min_time_s: float = 1.0, max_reps: int = 20000
) -> tuple[float, float, float]:
    """Median wall time, median thread-CPU time and minimum wall time of one call, microseconds,
    after a warm-up, over at least 20 calls and until ``min_time_s`` or ``max_reps``. On a shared
    machine the CPU time and the minimum are the steadier figures (the median wall time includes
    waiting for a core)."""
    for _ in range(3):
        fn()
    wall: list[float] = []
    cpu: list[float] = []
    start = time.perf_counter()
    while len(wall) < max_reps and (time.perf_counter() - start < min_time_s or len(wall) < 20):
        c0, t0 = time.thread_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return statistics.median(wall) * 1e6, statistics.median(cpu) * 1e6, min(wall) * 1e6


def _pose(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    return matrix_from_quat_xyzw(q), np.array([15.0, -10.0, 650.0])


def _project(P: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    X = (P @ R.T + t) @ K.T
    return X[:, :2] / X[:, 2:]


def bench_pnp() -> Callable[[], object]:
    rng = np.random.default_rng(0)
    kp = box_keypoints_mm(BOX)
    R, t = _pose(0)
    uv = _project(kp, R, t) + rng.normal(0, 1.0, (9, 2))
    w = rng.uniform(0.5, 1.0, 9)
    return lambda: solve_pnp_ransac(kp, uv, K, weights=w)


def bench_kabsch() -> Callable[[], object]:
    rng = np.random.default_rng(1)
    src = rng.uniform(-50, 50, (9, 3))
    R, t = _pose(1)
    dst = src @ R.T + t + rng.normal(0, 0.5, (9, 3))
    return lambda: kabsch(src, dst)


def bench_kabsch_ransac() -> Callable[[], object]:
    rng = np.random.default_rng(2)
    src = rng.uniform(-60, 60, (500, 3))
    R, t = _pose(2)
    dst = src @ R.T + t + rng.normal(0, 1.0, (500, 3))
    out = rng.random(500) < 0.3
    dst[out] += rng.uniform(-200, 200, (int(out.sum()), 3))
    return lambda: fit_rigid_ransac(src, dst, inlier_threshold=5.0, seed=0)


def bench_voting() -> Callable[[], object]:
    rng = np.random.default_rng(3)
    size = 128
    yy, xx = np.mgrid[:size, :size]
    mask = (xx - 63.5) ** 2 + (yy - 63.5) ** 2 < 25.25**2  # ~2000 pixels
    kps = rng.uniform(10, 118, (9, 2))
    vec = np.zeros((18, size, size), np.float32)
    for k, (x, y) in enumerate(kps):
        ang = np.arctan2(y - yy, x - xx) + rng.normal(0, 0.02, (size, size))
        vec[2 * k], vec[2 * k + 1] = np.cos(ang), np.sin(ang)
    assert 1900 < mask.sum() < 2100  # noqa: S101 - benchmark set-up, not library code
    return lambda: vote_keypoints(mask, vec, hypotheses=128, seed=0)


def bench_backproject() -> Callable[[], object]:
    rng = np.random.default_rng(4)
    depth = rng.integers(400, 1200, (480, 640)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0
    return lambda: backproject_depth(depth, K, 1.0)


def _l_shape(n: int, seed: int) -> np.ndarray:
    """n points on the surface of an asymmetric L-shaped solid, mm."""
    rng = np.random.default_rng(seed)
    boxes = [(np.array([-40.0, -25.0, -15.0]), np.array([80.0, 50.0, 30.0])),
             (np.array([10.0, 25.0, -15.0]), np.array([30.0, 30.0, 50.0]))]  # fmt: skip
    faces = []
    for lo, size in boxes:
        for axis in range(3):
            u, v = [i for i in range(3) if i != axis]
            for side in (0.0, 1.0):
                faces.append((lo, size, axis, side, u, v))
    area = np.array([f[1][f[4]] * f[1][f[5]] for f in faces])
    pick = rng.choice(len(faces), size=n, p=area / area.sum())
    pts = np.empty((n, 3))
    for i, (lo, size, axis, side, u, v) in enumerate(faces):
        sel = pick == i
        q = np.empty((int(sel.sum()), 3))
        q[:, axis], q[:, u], q[:, v] = side, rng.random(len(q)), rng.random(len(q))
        pts[sel] = lo + q * size
    return pts


def bench_icp() -> Callable[[], object]:
    rng = np.random.default_rng(5)
    model = _l_shape(2000, 5)
    R, t = _pose(5)
    observed = _l_shape(2000, 6) @ R.T + t + rng.normal(0, 0.5, (2000, 3))
    dR = matrix_from_quat_xyzw([0.01, -0.008, 0.006, 1.0])  # ~1.6 deg off
    R0, t0 = dR @ R, t + np.array([2.0, -1.5, 2.0])
    return lambda: refine_icp(model, observed, R0, t0)


def bench_adds() -> Callable[[], object] | None:
    try:
        metrics = importlib.import_module("service.geometry.metrics")
    except ImportError:
        return None
    add_s = getattr(metrics, "add_s", None)
    if add_s is None:
        return None
    pts = _l_shape(2000, 7)
    R, t = _pose(7)
    R2 = matrix_from_quat_xyzw([0.01, 0.0, 0.0, 1.0]) @ R
    return lambda: add_s(R2, t + 1.0, R, t, pts)


BENCHES: list[tuple[str, Callable[[], Callable[[], object] | None]]] = [
    ("pnp_ransac_lm_9", bench_pnp),
    ("kabsch_9", bench_kabsch),
    ("kabsch_ransac_500_30pct", bench_kabsch_ransac),
    ("voting_9kp_128x128_2000px", bench_voting),
    ("backproject_640x480", bench_backproject),
    ("icp_2000", bench_icp),
    ("adds_2000", bench_adds),
]


def main() -> None:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"# machine: {_cpu_model()}, {os.cpu_count()} logical cores, "
          f"load average {load[0]:.2f}")  # fmt: skip
    print(f"# python {platform.python_version()}, numpy {np.__version__}, "
          f"opencv {cv2.__version__}, scipy {scipy.__version__}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")  # fmt: skip
    print("# <name> <median_us> (wall clock); then '#' lines: median thread CPU time, fastest call")
    only = set(sys.argv[1:])
    details = []
    for name, make in BENCHES:
        if only and name not in only:
            continue
        fn = make()
        if fn is None:
            continue  # e.g. metrics.py with add_s not there yet
        wall_us, cpu_us, min_us = _medians_us(fn)
        print(f"{name} {wall_us:.1f}", flush=True)
        details.append(f"# {name} cpu_us={cpu_us:.1f} min_us={min_us:.1f}")
    print("\n".join(details))


if __name__ == "__main__":
    main()
