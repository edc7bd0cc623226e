"""The geometry kernels' warm-up covers what requests pass them: after it, serving the bundled
pipelines compiles nothing (numba compiles one machine-code version per argument type, dtype,
layout and read-only flag included, and a version the warm-up missed would be compiled, for a
second or more, inside the first request that needs it). In a fresh interpreter, since the rest
of the suite compiles versions of its own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHECK = """
import json, sys
from pathlib import Path
from service.geometry import (backproject, icp, kernels, pnp_kernels, pnp_minimal,
                              pose_record, rigid, visibility, voting)
from service.inprocess import InProcessPipeline

KERNELS = [pnp_minimal.posit, pnp_kernels.refine_lm, pnp_kernels.refine_lm_weighted,
           pnp_kernels.sq_errors, pnp_kernels.p3p_chunk_best, pnp_kernels.spread,
           icp._depth_icp_loop, icp._depth_partners, backproject._fill, voting._count_votes,
           voting._voters, pose_record._numbers, pose_record._quat, pose_record._project,
           rigid._best_hypothesis, visibility._visible]
root, examples = Path(sys.argv[1]), Path(sys.argv[1]) / "examples"
kernels.warm_up()
warmed = {k.py_func.__name__: [str(s) for s in k.signatures] for k in KERNELS}
camera = json.loads((examples / "camera.json").read_text())
rgb, depth = (examples / "scene.jpg").read_bytes(), (examples / "scene_depth.png").read_bytes()
found = {}
for name, refine in (("lmo-rgb", None), ("lmo-pvnet", None), ("lmo-rgbd", "icp"),
                     ("lmo-kp3d", None)):
    runner = InProcessPipeline(root / "model_store", name, onnx={"intra_op_threads": 1},
                               batching={"warmup": False})
    try:
        found[name] = len(runner.estimate_bytes(rgb, depth, camera, refine=refine)[0].poses)
    finally:
        runner.close()
after = {k.py_func.__name__: [str(s) for s in k.signatures] for k in KERNELS}
print(json.dumps({"warmed": warmed, "after": after, "poses": found}))
"""


def test_requests_find_every_kernel_compiled() -> None:
    done = subprocess.run(
        [sys.executable, "-c", CHECK, str(ROOT)],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert all(n > 0 for n in out["poses"].values()), out["poses"]
    new = {k: sorted(set(v) - set(out["warmed"][k])) for k, v in out["after"].items()}
    assert not any(new.values()), f"compiled during requests, not at warm-up: {new}"
