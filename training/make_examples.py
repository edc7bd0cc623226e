"""Write examples/: a few held-out synthetic RGB-D frames with camera.json and gt.json.

    python -m training.make_examples --out examples --seed 3

The first frame is also written as ``scene.jpg`` + ``scene_depth.png`` (the README's curl
example). Frames come from ``training.generate`` with their own seed (not in train or test).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from training.bop_io import load_split
from training.generate import generate
from training.lmo import OBJ_NAMES, load_camera


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="examples")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--frames", type=int, default=4)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        generate(tmp, "examples", a.frames, a.seed)
        frames = load_split(Path(tmp) / "examples")
        gt: dict = {"seed": a.seed, "units": "R row-major 3x3 (object -> camera), t in mm",
                    "frames": {}}
        for i, fr in enumerate(frames):
            stem = "scene" if i == 0 else f"frame_{i:02d}"
            shutil.copy(fr.rgb_path, out / f"{stem}.jpg")
            shutil.copy(fr.depth_path, out / f"{stem}_depth.png")
            gt["frames"][f"{stem}.jpg"] = {
                "depth": f"{stem}_depth.png",
                "objects": [{"obj_id": ins.obj_id, "name": OBJ_NAMES[ins.obj_id],
                             "R": np.round(ins.R_cam_from_obj, 6).reshape(-1).tolist(),
                             "t_mm": np.round(ins.t_cam_from_obj_mm, 2).tolist(),
                             "bbox_visib": list(ins.bbox_visib),
                             "visib_fract": round(ins.visib_fract, 3)}
                            for ins in fr.instances]}
    cam = load_camera()
    (out / "camera.json").write_text(json.dumps(
        {k: cam[k] for k in ("fx", "fy", "cx", "cy", "depth_scale", "width", "height")},
        indent=1) + "\n")
    (out / "gt.json").write_text(json.dumps(gt, indent=1) + "\n")
    print(sorted(p.name for p in out.iterdir()))


if __name__ == "__main__":
    main()
