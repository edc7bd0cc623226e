"""Train a bundled pose model: ``kp2d`` (RGB crop -> 2D box keypoints) or ``kp3d`` (RGB crop +
depth points -> 3D box keypoints by point voting).

    python -m training.train_pose --kind kp2d --data training/data/lmo_syn [--resume]
"""

from __future__ import annotations

import argparse

import torch
from torch.nn import functional as F  # noqa: N812

from training.backbone import WEIGHTS_SOURCE
from training.datasets import Cache, PoseSet, build_cache
from training.nets import Keypoints2D, Keypoints3D, MobileKeypoints2D
from training.trainer import add_common_args, epoch_loader, train

CONFIGS = {
    # 2D keypoints on 128 px crops from an ImageNet-pretrained MobileNetV2 (training.backbone)
    "kp2d": {
        "name": "lmo-kp2d",
        "size": 128,
        "padding": 1.2,
        "num_points": 0,
        "width": 64,
        "mask_size": 32,
        "arch": "mobilenetv2",
        "pretrained": WEIGHTS_SOURCE,
    },
    # the first bundled kp2d model: from scratch on 64 px crops
    "kp2d_scratch": {
        "name": "lmo-kp2d",
        "size": 64,
        "padding": 1.2,
        "num_points": 0,
        "width": 16,
        "mask_size": 16,
        "arch": "scratch",
    },
    "kp3d": {"name": "lmo-kp3d", "size": 48, "padding": 1.2, "num_points": 256, "width": 16},
}


def _rows(x: torch.Tensor, cls: torch.Tensor) -> torch.Tensor:
    return x[torch.arange(len(cls)), cls]


def _nearer_target(kp: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per sample, whichever of the targets a, b [B,K,D] is nearer to the prediction (a pair of
    keypoint sets related by the object's symmetry)."""
    da = (kp.detach() - a).norm(dim=-1).mean(-1)
    db = (kp.detach() - b).norm(dim=-1).mean(-1)
    return torch.where((db < da).view(-1, 1, 1), b, a)


def _vote_losses(
    votes: torch.Tensor,
    wts: torch.Tensor,
    seg: torch.Tensor,
    on: torch.Tensor,
    targets: tuple[torch.Tensor, torch.Tensor],
    scale: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Shared by both models: votes [B,K,M,D] with weights [B,M] over M cells or points, ``on``
    [B,M] the ones on the object, ``targets`` the keypoints [B,K,D] and their symmetric twin.
    Returns (keypoint error [B,K], keypoint loss, vote loss, segmentation loss); ``scale`` brings
    the coordinates to unit-ish size."""
    kp = (votes * wts.unsqueeze(1).unsqueeze(-1)).sum(2)
    target = _nearer_target(kp, *targets)
    err = (kp - target).norm(dim=-1)
    l_kp = F.smooth_l1_loss(kp * scale, target * scale, reduction="none").sum(-1).mean()
    vote_err = (
        F.smooth_l1_loss(
            votes * scale, target.unsqueeze(2).expand_as(votes) * scale, reduction="none"
        )
        .sum(-1)
        .mean(1)
    )  # [B,M]
    l_vote = (vote_err * on).sum() / on.sum().clamp(min=1.0)
    l_seg = F.binary_cross_entropy_with_logits(seg, on)
    return err, l_kp, l_vote, l_seg


def kp2d_loss(model: Keypoints2D, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    votes, wts, seg = model.forward_votes(batch["image"])
    cls = batch["cls"]
    votes, wts = _rows(votes, cls), _rows(wts, cls)  # [B,K,M,2], [B,M]
    on = batch["mask"].flatten(1)  # [B,M]
    err, l_kp, l_vote, l_seg = _vote_losses(
        votes, wts, seg, on, (batch["kp2d"], batch["kp2d_sym"]), 10.0
    )
    loss = l_kp + 0.5 * l_vote + l_seg
    return loss, {
        "kp": l_kp.item(),
        "vote": l_vote.item(),
        "seg": l_seg.item(),
        "err": err.mean().item(),
    }


def kp3d_loss(model: Keypoints3D, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    cls = batch["cls"]
    votes, wts, seg, conf = model.forward_votes(batch["image"], batch["points"], cls)
    votes, wts, conf = votes[:, 0], wts[:, 0], conf[:, 0]  # [B,K,N,3] [B,N]
    on = batch["point_on_obj"]  # [B,N]
    err, l_kp, l_vote, l_seg = _vote_losses(
        votes, wts, seg, on, (batch["kp3d"], batch["kp3d_sym"]), 100.0
    )
    l_conf = F.binary_cross_entropy(conf, torch.exp(-err.detach() / 0.01))
    loss = l_kp + 0.5 * l_vote + l_seg + 0.1 * l_conf
    return loss, {
        "kp": l_kp.item(),
        "vote": l_vote.item(),
        "seg": l_seg.item(),
        "err_mm": err.mean().item() * 1000,
    }


def build_model(kind: str, width: int | None = None, pretrained: bool = True) -> torch.nn.Module:
    """The network of ``CONFIGS[kind]``; ``pretrained=False`` skips loading ImageNet weights
    (when a checkpoint is loaded next)."""
    cfg = CONFIGS[kind]
    w = width or cfg["width"]
    if cfg.get("arch") == "mobilenetv2":
        return MobileKeypoints2D(size=cfg["size"], width=w, pretrained=pretrained)
    if kind.startswith("kp2d"):
        return Keypoints2D(size=cfg["size"], width=w)
    return Keypoints3D(size=cfg["size"], width=w)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Train a bundled pose model")
    ap.add_argument("--kind", choices=sorted(CONFIGS), required=True)
    add_common_args(ap, epochs=15, batch=64)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    cfg = CONFIGS[a.kind]
    splits = a.split or ["train"]
    parts = [
        PoseSet(
            Cache(build_cache(f"{a.data}/{s}", f"{a.data}/cache_{s}")),
            cfg["size"],
            cfg["padding"],
            cfg["num_points"],
            augment=True,
            seed=a.seed,
            mask_size=cfg.get("mask_size", 0),
        )
        for s in splits
    ]
    crops = sum(len(p) for p in parts)
    model = build_model(a.kind)
    loss_fn = kp3d_loss if a.kind == "kp3d" else kp2d_loss
    train(
        cfg["name"],
        model,
        epoch_loader(parts, a.batch, a.seed),
        loss_fn,
        a.epochs,
        a.lr,
        a.max_minutes,
        a.resume,
        crops // a.batch,
        anneal_minutes=a.anneal_minutes,
        extra={
            **cfg,
            "frames": sum(len(p.c.rgb) for p in parts),
            "crops": crops,
            "data": a.data,
            "splits": splits,
            "seed": a.seed,
            "batch": a.batch,
        },
    )


if __name__ == "__main__":
    main()
