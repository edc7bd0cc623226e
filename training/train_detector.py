"""Train the LM-O detector (anchor-free, stride 8/16, CenterNet-style targets).

python -m training.train_detector --data training/data/lmo_syn [--epochs E] [--resume]
    [--arch mobilenetv2|scratch] [--input-hw H W]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812

from training.backbone import WEIGHTS_SOURCE
from training.datasets import Cache, DetectorSet, build_cache, collate_detector
from training.nets import Detector, build_detector
from training.trainer import add_common_args, epoch_loader, train

# LM-O objects are 30-120 px in a 640x480 frame: the detector sees the frame at 512 px width
INPUT_HW = (384, 512)
# object size range (max side, input pixels) per head
HEAD_RANGES = ((0.0, 80.0), (40.0, 1e9))


def build_targets(
    boxes: list[torch.Tensor],
    shape_hw: tuple[int, int],
    stride: int,
    size_range: tuple[float, float],
    num_classes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heatmap [B,C,h,w], box targets [B,4,h,w] (dx, dy, log w, log h in cells), box weights
    [B,h,w] for one head."""
    B = len(boxes)
    h, w = shape_hw[0] // stride, shape_hw[1] // stride
    heat = np.zeros((B, num_classes, h, w), np.float32)
    reg = np.zeros((B, 4, h, w), np.float32)
    wt = np.zeros((B, h, w), np.float32)
    best = np.zeros((B, h, w), np.float32)
    gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
    for b, bx in enumerate(boxes):
        for cls, x0, y0, x1, y1 in bx.cpu().numpy():
            bw, bh = x1 - x0, y1 - y0
            if not (size_range[0] <= max(bw, bh) < size_range[1]):
                continue
            cx, cy = (x0 + x1) / 2 / stride, (y0 + y1) / 2 / stride
            sx, sy = max(bw / stride / 6, 0.5), max(bh / stride / 6, 0.5)
            g = np.exp(
                -((gx + 0.5 - cx) ** 2 / (2 * sx * sx) + (gy + 0.5 - cy) ** 2 / (2 * sy * sy))
            )
            ix, iy = min(max(int(cx), 0), w - 1), min(max(int(cy), 0), h - 1)
            g[iy, ix] = 1.0
            c = int(cls)
            heat[b, c] = np.maximum(heat[b, c], g)
            sel = (g >= 0.5) & (g > best[b])
            best[b][sel] = g[sel]
            reg[b, 0][sel] = cx - (gx[sel] + 0.5)
            reg[b, 1][sel] = cy - (gy[sel] + 0.5)
            reg[b, 2][sel] = np.log(bw / stride)
            reg[b, 3][sel] = np.log(bh / stride)
            wt[b][sel] = g[sel]
    return heat, reg, wt


def focal_loss(logits: torch.Tensor, heat: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, summed (normalise outside)."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = heat >= 1.0
    pos_loss = -(torch.log(p) * (1 - p) ** 2)[pos].sum()
    neg_loss = -(torch.log(1 - p) * p**2 * (1 - heat) ** 4)[~pos].sum()
    return pos_loss + neg_loss


def detector_loss(model: Detector, batch: tuple) -> tuple[torch.Tensor, dict[str, float]]:
    images, boxes = batch
    raws = model.forward_raw(images)
    total_cls = torch.zeros((), device=images.device)
    total_box = torch.zeros((), device=images.device)
    n_pos = 0.0
    C = model.c
    for raw, s, rng in zip(raws, model.strides, HEAD_RANGES, strict=True):
        heat, reg, wt = build_targets(boxes, tuple(images.shape[-2:]), s, rng, C)
        heat_t, reg_t, wt_t = (torch.from_numpy(a).to(raw.device) for a in (heat, reg, wt))
        n_pos += float((heat >= 1.0).sum())
        total_cls = total_cls + focal_loss(raw[:, :C], heat_t)
        l1 = F.smooth_l1_loss(raw[:, C:], reg_t, reduction="none", beta=0.1).sum(1)
        total_box = total_box + (l1 * wt_t).sum() / max(float(wt.sum()), 1.0)
    cls_loss = total_cls / max(n_pos, 1.0)
    loss = cls_loss + total_box
    return loss, {"cls": cls_loss.item(), "box": total_box.item()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Train the LM-O detector")
    add_common_args(ap, epochs=12, batch=16)
    ap.add_argument(
        "--arch",
        choices=("mobilenetv2", "scratch"),
        default="mobilenetv2",
        help="mobilenetv2: ImageNet-pretrained backbone (training.backbone); "
        "scratch: the first bundled detector",
    )
    ap.add_argument("--width", type=int, default=None, help="neck/head width")
    ap.add_argument("--input-hw", type=int, nargs=2, default=INPUT_HW, metavar=("H", "W"))
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    splits = a.split or ["train"]
    input_hw = (int(a.input_hw[0]), int(a.input_hw[1]))
    parts = [
        DetectorSet(
            Cache(build_cache(f"{a.data}/{s}", f"{a.data}/cache_{s}")),
            input_hw,
            augment=True,
            seed=a.seed,
        )
        for s in splits
    ]
    model = build_detector(a.arch, a.width)
    frames = sum(len(p) for p in parts)
    train(
        "lmo-detector",
        model,
        epoch_loader(parts, a.batch, a.seed, collate_detector, workers=a.workers),
        detector_loss,
        a.epochs,
        a.lr,
        a.max_minutes,
        a.resume,
        frames // a.batch,
        anneal_minutes=a.anneal_minutes,
        device=a.device,
        amp=a.amp,
        extra={
            "arch": a.arch,
            "width": model.width,
            "input_hw": input_hw,
            "frames": frames,
            "data": a.data,
            "splits": splits,
            "seed": a.seed,
            "batch": a.batch,
            "pretrained": WEIGHTS_SOURCE if a.arch == "mobilenetv2" else None,
        },
    )


if __name__ == "__main__":
    main()
