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

from service.eval.bop_io import open_dataset
from training.generate import generate
from training.lmo import OBJ_NAMES, add_lmo_dir_arg, load_camera


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="examples")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--frames", type=int, default=4)
    add_lmo_dir_arg(ap)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        generate(tmp, "examples", a.frames, a.seed, lmo_dir=a.lmo_dir)
        ds = open_dataset(tmp, "examples")
        frames = [(s, i) for s in ds.scene_ids for i in ds.image_ids(s)]
        gt: dict = {
            "seed": a.seed,
            "units": "R row-major 3x3 (object -> camera), t in mm",
            "frames": {},
        }
        for i, (scene_id, im_id) in enumerate(frames):
            stem = "scene" if i == 0 else f"frame_{i:02d}"
            depth_path = ds.depth_path(scene_id, im_id)
            if depth_path is None:
                raise FileNotFoundError(f"{ds.scene_dir(scene_id)}: no depth image {im_id}")
            shutil.copy(ds.rgb_path(scene_id, im_id), out / f"{stem}.jpg")
            shutil.copy(depth_path, out / f"{stem}_depth.png")
            gt["frames"][f"{stem}.jpg"] = {
                "depth": f"{stem}_depth.png",
                "objects": [
                    {
                        "obj_id": ins.obj_id,
                        "name": OBJ_NAMES[ins.obj_id],
                        "R": np.round(ins.R_cam_from_obj, 6).reshape(-1).tolist(),
                        "t_mm": np.round(ins.t_cam_from_obj_mm, 2).tolist(),
                        "bbox_visib": [int(v) for v in ins.bbox_visib or (-1, -1, 0, 0)],
                        "visib_fract": round(ins.visib_fract, 3),
                    }
                    for ins in ds.gt(scene_id, im_id)
                ],
            }
    cam = load_camera(a.lmo_dir)
    (out / "camera.json").write_text(
        json.dumps(
            {k: cam[k] for k in ("fx", "fy", "cx", "cy", "depth_scale", "width", "height")},
            indent=1,
        )
        + "\n"
    )
    (out / "gt.json").write_text(json.dumps(gt, indent=1) + "\n")
    print(sorted(p.name for p in out.iterdir()))


if __name__ == "__main__":
    main()
