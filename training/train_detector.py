"""Train the LM-O detector (anchor-free, stride 8/16, CenterNet-style targets).

    python -m training.train_detector --data training/data/lmo_syn [--epochs E] [--resume]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812
from torch.utils.data import ConcatDataset, DataLoader

from training.datasets import Cache, DetectorSet, build_cache, collate_detector
from training.nets import Detector
from training.trainer import train

INPUT_HW = (192, 256)
# object size range (max side, input pixels) per head
HEAD_RANGES = ((0.0, 80.0), (40.0, 1e9))


def build_targets(boxes: list[torch.Tensor], shape_hw: tuple[int, int], stride: int,
                  size_range: tuple[float, float], num_classes: int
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
        for cls, x0, y0, x1, y1 in bx.numpy():
            bw, bh = x1 - x0, y1 - y0
            if not (size_range[0] <= max(bw, bh) < size_range[1]):
                continue
            cx, cy = (x0 + x1) / 2 / stride, (y0 + y1) / 2 / stride
            sx, sy = max(bw / stride / 6, 0.5), max(bh / stride / 6, 0.5)
            g = np.exp(-((gx + 0.5 - cx) ** 2 / (2 * sx * sx)
                         + (gy + 0.5 - cy) ** 2 / (2 * sy * sy)))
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
    neg_loss = -(torch.log(1 - p) * p ** 2 * (1 - heat) ** 4)[~pos].sum()
    return pos_loss + neg_loss


def detector_loss(model: Detector, batch: tuple) -> tuple[torch.Tensor, dict[str, float]]:
    images, boxes = batch
    raws = model.forward_raw(images)
    total_cls = torch.zeros(())
    total_box = torch.zeros(())
    n_pos = 0.0
    C = model.c
    for raw, s, rng in zip(raws, model.strides, HEAD_RANGES, strict=True):
        heat, reg, wt = build_targets(boxes, tuple(images.shape[-2:]), s, rng, C)
        heat_t, reg_t, wt_t = torch.from_numpy(heat), torch.from_numpy(reg), torch.from_numpy(wt)
        n_pos += float((heat >= 1.0).sum())
        total_cls = total_cls + focal_loss(raw[:, :C], heat_t)
        l1 = F.smooth_l1_loss(raw[:, C:], reg_t, reduction="none", beta=0.1).sum(1)
        total_box = total_box + (l1 * wt_t).sum() / max(float(wt.sum()), 1.0)
    cls_loss = total_cls / max(n_pos, 1.0)
    loss = cls_loss + total_box
    return loss, {"cls": cls_loss.item(), "box": total_box.item()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Train the LM-O detector")
    ap.add_argument("--data", default="training/data/lmo_syn")
    ap.add_argument("--split", action="append",
                    help="BOP split(s) under --data to train on (repeatable; default train)")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-minutes", type=float, default=1e9)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--anneal-minutes", type=float, default=None,
                    help="cosine learning rate over this much wall time instead of the epochs")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    splits = a.split or ["train"]
    parts = [DetectorSet(Cache(build_cache(f"{a.data}/{s}", f"{a.data}/cache_{s}")), INPUT_HW,
                         augment=True, seed=a.seed) for s in splits]
    ds = ConcatDataset(parts)
    model = Detector(width=a.width)
    steps = len(ds) // a.batch

    def loader(epoch: int) -> DataLoader:
        for p in parts:
            p.epoch = epoch
        g = torch.Generator().manual_seed(a.seed * 1000 + epoch)
        return DataLoader(ds, batch_size=a.batch, shuffle=True, drop_last=True,
                          collate_fn=collate_detector, generator=g)

    train("lmo-detector", model, loader, detector_loss, a.epochs, a.lr, a.max_minutes,
          a.resume, steps, anneal_minutes=a.anneal_minutes,
          extra={"width": a.width, "input_hw": INPUT_HW,
                                  "frames": len(ds), "data": a.data, "splits": splits,
                                  "seed": a.seed,
                                  "batch": a.batch})


if __name__ == "__main__":
    main()
