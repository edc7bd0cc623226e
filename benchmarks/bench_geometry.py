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

import contextlib  # noqa: E402
import importlib  # noqa: E402
import importlib.util  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable, Mapping  # noqa: E402
from pathlib import Path  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from service.errors import SolverFailed  # noqa: E402
from service.geometry.normals import estimate_normals  # noqa: E402
from service.geometry.transforms import box_keypoints_mm, matrix_from_quat_xyzw  # noqa: E402
from service.testing.keypoints import keypoint_model_output  # noqa: E402

# the modules whose solvers are timed; --against REV loads their versions at a git revision
SOLVER_MODULES = {"pnp": "solve_pnp_ransac", "rigid": ("kabsch", "fit_rigid_ransac"),
                  "voting": "vote_keypoints", "backproject": "backproject_depth",
                  "icp": ("refine_icp", "refine_icp_depth")}  # fmt: skip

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


def bench_pnp(S: SimpleNamespace) -> Callable[[], object]:
    rng = np.random.default_rng(0)
    kp = box_keypoints_mm(BOX)
    R, t = _pose(0)
    uv = _project(kp, R, t) + rng.normal(0, 1.0, (9, 2))
    w = rng.uniform(0.5, 1.0, 9)
    return lambda: S.solve_pnp_ransac(kp, uv, K, weights=w)


def pnp_outlier_scenes(count: int = 32) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``count`` fixed scenes of 9 box keypoints as a keypoint model gives them, 2 of them wrong
    (``service.testing.keypoints``). ``(pts_obj_mm, uv_px, weights)`` each."""
    kp = box_keypoints_mm(BOX)
    scenes = []
    for seed in range(count):
        rng = np.random.default_rng(100 + seed)
        R, t = _pose(100 + seed)
        uv, w, _ = keypoint_model_output(_project(kp, R, t), rng)
        scenes.append((kp, uv, w))
    return scenes


def bench_pnp_outliers(S: SimpleNamespace) -> tuple[Callable[[], object], int]:
    scenes = pnp_outlier_scenes()

    def run() -> None:
        for kp, uv, w in scenes:
            S.solve_pnp_ransac(kp, uv, K, weights=w)

    return run, len(scenes)


def bench_pnp_recorded(S: SimpleNamespace) -> tuple[Callable[[], object], int] | None:
    path = Path(__file__).resolve().parent / "data" / "kp2d_examples.json"
    if not path.is_file():
        return None
    cases = [
        (np.array(c["pts_obj_mm"]), np.array(c["uv_px"]), np.array(c["K"]), np.array(c["weights"]),
         float(c["reprojection_px"]), int(c["iterations"]))
        for c in json.loads(path.read_text())["cases"]
    ]  # fmt: skip

    def run() -> None:
        for P, uv, Kc, w, px, iterations in cases:
            # a model output with no consensus costs its time too
            with contextlib.suppress(SolverFailed):
                S.solve_pnp_ransac(P, uv, Kc, weights=w, reprojection_px=px, iterations=iterations)

    return run, len(cases)


def bench_kabsch(S: SimpleNamespace) -> Callable[[], object]:
    rng = np.random.default_rng(1)
    src = rng.uniform(-50, 50, (9, 3))
    R, t = _pose(1)
    dst = src @ R.T + t + rng.normal(0, 0.5, (9, 3))
    return lambda: S.kabsch(src, dst)


def bench_kabsch_ransac(S: SimpleNamespace) -> Callable[[], object]:
    rng = np.random.default_rng(2)
    src = rng.uniform(-60, 60, (500, 3))
    R, t = _pose(2)
    dst = src @ R.T + t + rng.normal(0, 1.0, (500, 3))
    out = rng.random(500) < 0.3
    dst[out] += rng.uniform(-200, 200, (int(out.sum()), 3))
    return lambda: S.fit_rigid_ransac(src, dst, inlier_threshold=5.0, seed=0)


def bench_voting(S: SimpleNamespace) -> Callable[[], object]:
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
    return lambda: S.vote_keypoints(mask, vec, hypotheses=128, seed=0)


def bench_backproject(S: SimpleNamespace) -> Callable[[], object]:
    rng = np.random.default_rng(4)
    depth = rng.integers(400, 1200, (480, 640)).astype(np.uint16)
    depth[rng.random(depth.shape) < 0.2] = 0
    return lambda: S.backproject_depth(depth, K, 1.0)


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


def _icp_scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(5)
    model = _l_shape(2000, 5)
    R, t = _pose(5)
    observed = _l_shape(2000, 6) @ R.T + t + rng.normal(0, 0.5, (2000, 3))
    dR = matrix_from_quat_xyzw([0.01, -0.008, 0.006, 1.0])  # ~1.6 deg off
    return model, observed, dR @ R, t + np.array([2.0, -1.5, 2.0])


def bench_icp(S: SimpleNamespace) -> Callable[[], object]:
    model, observed, R0, t0 = _icp_scene()
    return lambda: S.refine_icp(model, observed, R0, t0)


def bench_icp_normals_given(S: SimpleNamespace) -> Callable[[], object]:
    """As icp_2000, with the model's normals computed once beforehand (as for a fixed object
    model); a solver without the normals_model argument is called as in icp_2000."""
    model, observed, R0, t0 = _icp_scene()
    if "normals_model" not in inspect.signature(S.refine_icp).parameters:
        return lambda: S.refine_icp(model, observed, R0, t0)
    normals = estimate_normals(model)
    return lambda: S.refine_icp(model, observed, R0, t0, normals_model=normals)


def bench_icp_depth(S: SimpleNamespace) -> Callable[[], object] | None:
    """As icp_2000_normals_given, but against a depth image (the detection box's window, as the
    service refines): a z-buffered splat of a dense sample of the same surface, 0.5 mm noise."""
    refine = getattr(S, "refine_icp_depth", None)
    if refine is None:
        return None
    model, _, R0, t0 = _icp_scene()
    R, t = _pose(5)
    K = np.array([[572.4, 0.0, 100.0], [0.0, 573.6, 90.0], [0.0, 0.0, 1.0]])
    cam = _l_shape(100_000, 6) @ R.T + t
    px = np.rint(cam[:, :2] / cam[:, 2:] * (K[0, 0], K[1, 1]) + K[:2, 2]).astype(int)
    depth = np.full((180, 200), np.inf)
    ok = (px >= 0).all(1) & (px[:, 0] < 200) & (px[:, 1] < 180)
    np.minimum.at(depth, (px[ok, 1], px[ok, 0]), cam[ok, 2])
    depth[~np.isfinite(depth)] = 0.0
    depth[depth > 0] += np.random.default_rng(5).normal(0, 0.5, int((depth > 0).sum()))
    normals = estimate_normals(model)
    return lambda: refine(model, normals, depth, K, R0, t0)


def bench_adds(S: SimpleNamespace) -> Callable[[], object] | None:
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


# a bench returns the function timed, or (function, items): then the figures are per item (the
# function solves that many inputs per call); None skips the line
Bench = Callable[[], object]
BENCHES: list[tuple[str, Callable[[SimpleNamespace], Bench | tuple[Bench, int] | None]]] = [
    ("pnp_ransac_lm_9", bench_pnp),
    ("pnp_outliers_9_per_object", bench_pnp_outliers),
    ("pnp_kp2d_examples_per_object", bench_pnp_recorded),
    ("kabsch_9", bench_kabsch),
    ("kabsch_ransac_500_30pct", bench_kabsch_ransac),
    ("voting_9kp_128x128_2000px", bench_voting),
    ("backproject_640x480", bench_backproject),
    ("icp_2000", bench_icp),
    ("icp_2000_normals_given", bench_icp_normals_given),
    ("icp_depth_2000", bench_icp_depth),
    ("adds_2000", bench_adds),
]
ROOT = Path(__file__).resolve().parents[1]


def current_solvers() -> SimpleNamespace:
    """The solvers of this working tree."""
    return _solvers({m: importlib.import_module(f"service.geometry.{m}") for m in SOLVER_MODULES})


def solvers_at(rev: str) -> SimpleNamespace:
    """The solvers as they were at git revision ``rev``: the whole ``service/geometry`` package
    of that revision, loaded under a private package name (its imports of its own modules
    rewritten to that name; those of the rest of ``service``, e.g. the errors, are this
    tree's)."""
    tmp = Path(tempfile.mkdtemp(prefix="bench_ref_"))
    pkg = "_bench_ref_geometry"
    (tmp / pkg).mkdir()
    names = subprocess.run(
        ["git", "ls-tree", "--name-only", f"{rev}:service/geometry"],
        cwd=ROOT, check=True, capture_output=True, text=True,
    ).stdout.split()  # fmt: skip
    for name in names:
        if not name.endswith(".py"):
            continue
        src = subprocess.run(
            ["git", "show", f"{rev}:service/geometry/{name}"],
            cwd=ROOT, check=True, capture_output=True, text=True,
        ).stdout  # fmt: skip
        (tmp / pkg / name).write_text(src.replace("service.geometry", pkg))
    sys.path.insert(0, str(tmp))
    return _solvers({m: importlib.import_module(f"{pkg}.{m}") for m in SOLVER_MODULES})


def _solvers(mods: Mapping[str, object]) -> SimpleNamespace:
    names: dict[str, object] = {}
    for m, fns in SOLVER_MODULES.items():
        for fn in (fns,) if isinstance(fns, str) else fns:
            names[fn] = getattr(mods[m], fn, None)  # None: not at that revision (skipped)
    return SimpleNamespace(**names)


def _interleaved_us(
    fn_ref: Callable[[], object], fn_new: Callable[[], object], *, rounds: int = 30
) -> tuple[float, float, float]:
    """Median call time of each, microseconds, and the median of the per-round ratios new/ref:
    rounds alternate a block of calls of one and of the other (about 30 ms each), so that both
    see the same load."""
    for _ in range(3):
        fn_ref()
        fn_new()
    t0 = time.perf_counter()
    fn_ref()
    per = max(3, min(200, int(0.03 / max(time.perf_counter() - t0, 1e-6))))
    ref: list[float] = []
    new: list[float] = []
    ratios = []
    for _ in range(rounds):
        block = []
        for fn, out in ((fn_ref, ref), (fn_new, new)):
            times = []
            for _ in range(per):
                t0 = time.perf_counter()
                fn()
                times.append(time.perf_counter() - t0)
            out += times
            block.append(statistics.median(times))
        ratios.append(block[1] / block[0])
    return statistics.median(ref) * 1e6, statistics.median(new) * 1e6, statistics.median(ratios)


def main() -> None:
    args = sys.argv[1:]
    against = None
    if args[:1] == ["--against"] and len(args) >= 2:
        against, args = args[1], args[2:]
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    print(f"# machine: {_cpu_model()}, {os.cpu_count()} logical cores, "
          f"load average {load[0]:.2f}")  # fmt: skip
    print(f"# python {platform.python_version()}, numpy {np.__version__}, "
          f"opencv {cv2.__version__}, scipy {scipy.__version__}, "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}")  # fmt: skip
    only = set(args)
    S = current_solvers()
    if against is not None:
        R = solvers_at(against)
        print(f"# <name> <median_us at {against}> <median_us now> <median per-round ratio now/then>"
              " (interleaved rounds, wall clock)")  # fmt: skip
        for name, make in BENCHES:
            if (only and name not in only) or make is bench_adds:
                continue
            made_ref, made_new = make(R), make(S)
            if made_ref is None or made_new is None:
                continue
            fn_ref, items = made_ref if isinstance(made_ref, tuple) else (made_ref, 1)
            fn_new = made_new[0] if isinstance(made_new, tuple) else made_new
            ref_us, new_us, ratio = _interleaved_us(fn_ref, fn_new)
            print(f"{name} {ref_us / items:.1f} {new_us / items:.1f} {ratio:.3f}", flush=True)
        return
    print("# <name> <median_us> (wall clock); then '#' lines: median thread CPU time, fastest call")
    details = []
    for name, make in BENCHES:
        if only and name not in only:
            continue
        made = make(S)
        if made is None:
            continue  # e.g. metrics.py with add_s not there yet
        fn, items = made if isinstance(made, tuple) else (made, 1)
        wall_us, cpu_us, min_us = (v / items for v in _medians_us(fn))
        print(f"{name} {wall_us:.1f}", flush=True)
        details.append(f"# {name} cpu_us={cpu_us:.1f} min_us={min_us:.1f}")
    print("\n".join(details))


if __name__ == "__main__":
    main()
