"""Backbone ablation of the 2D keypoint model: the same network, data, seed and wall-time budget,
started from ImageNet MobileNetV2 weights (as lmo-kp2d; the stride-2..8 layers frozen) or from
random weights (every layer trained, since frozen random features would be no baseline).

    python -m training.ablation train --variant imagenet --minutes 25 &     # one core each,
    python -m training.ablation train --variant scratch --minutes 25 &      # side by side
    wait
    python -m training.ablation score --out training/evals/ablation_kp2d.json

``train`` writes ``CKPT_DIR/ablation-kp2d-<variant>.pt`` (gitignored, never the shipped
weights). ``score`` runs each variant on the ground-truth boxes of a held-out split (crops as
the service cuts them, no jitter) and reports the keypoints' image-pixel error and what the
service's PnP makes of them: ADD(-S) < 0.1 d against the true pose (detection left out, so the
figures isolate the keypoint model).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from service.errors import GeometryError
from service.geometry.metrics import add_or_adds
from service.geometry.pnp import solve_pnp_ransac
from service.geometry.symmetries import has_symmetries
from service.pipeline.preprocess import crop_window
from training.crops import xyxy_from_xywh
from training.datasets import Cache, PoseSet, build_cache
from training.lmo import OBJ_IDS, load_mesh, models_info
from training.nets import MobileKeypoints2D
from training.paths import CKPT_DIR
from training.train_pose import CONFIGS, kp2d_loss
from training.trainer import epoch_loader, load_checkpoint, train

VARIANTS = {"imagenet": True, "scratch": False}  # variant -> start from ImageNet weights
CFG = CONFIGS["kp2d"]


def build(variant: str) -> MobileKeypoints2D:
    """lmo-kp2d's network; from scratch nothing is frozen."""
    pretrained = VARIANTS[variant]
    kwargs = {} if pretrained else {"frozen": -1}
    return MobileKeypoints2D(size=CFG["size"], width=CFG["width"], pretrained=pretrained, **kwargs)


def pose_set(data: str, split: str, augment: bool, seed: int = 0) -> PoseSet:
    cache = Cache(build_cache(f"{data}/{split}", f"{data}/cache_{split}"))
    return PoseSet(
        cache,
        CFG["size"],
        CFG["padding"],
        0,
        augment=augment,
        seed=seed,
        mask_size=CFG["mask_size"],
    )


def run_train(a: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(a.seed)
    parts = [pose_set(a.data, a.split, augment=True, seed=a.seed)]
    model = build(a.variant)
    state = train(
        f"ablation-kp2d-{a.variant}",
        model,
        epoch_loader(parts, a.batch, a.seed),
        kp2d_loss,
        1000,
        a.lr,
        a.minutes,
        False,
        len(parts[0]) // a.batch,
        anneal_minutes=a.minutes - 1,
        weights_dir=CKPT_DIR / "ablation",
        extra={"variant": a.variant, "data": a.data, "split": a.split, "batch": a.batch},
    )
    print(json.dumps({k: state[k] for k in ("epoch", "step", "wall_s")}), file=sys.stderr)


def score_variant(
    model: MobileKeypoints2D, ds: PoseSet, max_crops: int, lmo_dir: Path | None = None
) -> dict[str, float]:
    """Keypoint error (image px, mean over the 9 points, the nearer of the two symmetric target
    sets) and ADD(-S) of the PnP pose, over the first ``max_crops`` crops of ``ds``; the object
    models come from ``lmo_dir`` (``training.lmo``'s default when None)."""
    info = models_info(lmo_dir)
    pts = {o: load_mesh(o, lmo_dir, sub="models_eval").vertices_mm for o in OBJ_IDS}
    symmetric = {o: has_symmetries(info[o]) for o in OBJ_IDS}
    n = min(len(ds), max_crops)
    errs, hits, solved = [], [], 0
    model.eval()
    with torch.no_grad():
        for start in range(0, n, 32):
            items = [ds[i] for i in range(start, min(start + 32, n))]
            kp, conf = model(torch.stack([it["image"] for it in items]))
            for j, it in enumerate(items):
                row = ds.rows[start + j]
                cls, f = int(row["cls"]), int(row["frame"])
                win = crop_window(xyxy_from_xywh(row["bbox_visib"]), ds.pad)
                uv = win.to_image_px(kp[j, cls].numpy().astype(np.float64))
                targets = [
                    win.to_image_px(it[k].numpy().astype(np.float64)) for k in ("kp2d", "kp2d_sym")
                ]
                errs.append(min(float(np.linalg.norm(uv - t, axis=1).mean()) for t in targets))
                oid = OBJ_IDS[cls]
                R_gt, t_gt = row["R"].reshape(3, 3), row["t_mm"]
                try:
                    res = solve_pnp_ransac(
                        ds.kp_mm[cls], uv, ds.c.K[f], weights=np.maximum(conf[j, cls].numpy(), 1e-3)
                    )
                except GeometryError:
                    hits.append(False)
                    continue
                solved += 1
                e = add_or_adds(
                    res.R_cam_from_obj, res.t_cam_from_obj_mm, R_gt, t_gt, pts[oid], symmetric[oid]
                )
                hits.append(e < 0.1 * info[oid]["diameter"])
    e = np.array(errs)
    return {
        "crops": n,
        "kp_error_px_median": float(np.median(e)),
        "kp_error_px_mean": float(e.mean()),
        "kp_within_5px": float((e < 5).mean() * 100),
        "pnp_solved": float(solved / n * 100),
        "add_s_01d": float(np.mean(hits) * 100),
    }


def run_score(a: argparse.Namespace) -> None:
    torch.set_num_threads(a.threads)
    out: dict[str, object] = {
        "data": a.data,
        "split": a.split,
        "command": "python -m training.ablation train --variant {imagenet,scratch} --minutes "
        f"{a.train_minutes:g} (side by side), then python -m training.ablation score "
        f"--max-crops {a.max_crops}",
        "variants": {},
    }
    for split in a.split:
        ds = pose_set(a.data, split, augment=False)
        for variant in VARIANTS:
            path = CKPT_DIR / f"ablation-kp2d-{variant}.pt"
            if not path.exists():
                continue
            model = build(variant)
            ck = load_checkpoint(path, model)
            t0 = time.time()
            figs = score_variant(model, ds, a.max_crops)
            figs.update(
                steps=int(ck["step"]), epochs=int(ck["epoch"]), train_minutes=ck["wall_s"] / 60
            )
            out["variants"].setdefault(variant, {})[split] = figs  # type: ignore[union-attr]
            print(f"{split} {variant}: {figs} ({time.time() - t0:.0f} s)", file=sys.stderr)
    Path(a.out).write_text(json.dumps(out, indent=1))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    tr = sub.add_parser("train")
    tr.add_argument("--variant", choices=sorted(VARIANTS), required=True)
    tr.add_argument("--data", default="training/data/lmo_v3")
    tr.add_argument("--split", default="train_pbr")
    tr.add_argument("--minutes", type=float, default=25.0)
    tr.add_argument("--lr", type=float, default=1e-3)
    tr.add_argument("--batch", type=int, default=32)
    tr.add_argument("--seed", type=int, default=0)
    sc = sub.add_parser("score")
    sc.add_argument("--data", default="training/data/lmo_v3")
    sc.add_argument("--split", action="append", help="held-out split(s) (default test_shift)")
    sc.add_argument("--max-crops", type=int, default=1500)
    sc.add_argument("--threads", type=int, default=1)
    sc.add_argument("--out", default="training/evals/ablation_kp2d.json")
    sc.add_argument("--train-minutes", type=float, default=25.0, help="for the record only")
    a = ap.parse_args(argv)
    if a.cmd == "train":
        run_train(a)
    else:
        a.split = a.split or ["test_shift"]
        run_score(a)


if __name__ == "__main__":
    main()
