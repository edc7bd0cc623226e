"""Train a bundled pose model: ``kp2d`` (RGB crop -> 2D box keypoints), ``pvnet`` (RGB crop ->
mask + unit vectors to the box keypoints, PVNet), ``nocs`` (RGB crop -> mask + normalised
object coordinates, fitted to the depth by the service), ``dense`` (RGB crop + depth points ->
a pose per point with its confidence, DenseFusion) or ``kp3d`` (RGB crop + depth points -> 3D
box keypoints by point voting).

    python -m training.train_pose --kind kp2d --data training/data/lmo_syn [--resume]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from torch.nn import functional as F  # noqa: N812

from training.backbone import WEIGHTS_SOURCE
from training.datasets import Cache, PoseSet, build_cache
from training.lmo import KEYPOINT_SETS
from training.nets import (
    Keypoints2D,
    Keypoints3D,
    MobileDensePose,
    MobileKeypoints2D,
    MobileNOCS,
    MobileVectorField,
    quat_xyzw_to_matrix,
)
from training.paths import CKPT_DIR, WEIGHTS_DIR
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
    # PVNet-style vector fields on lmo-kp2d's trunk (its trained weights are the starting point)
    "pvnet": {
        "name": "lmo-pvnet",
        "size": 128,
        "padding": 1.2,
        "num_points": 0,
        "width": 64,
        "mask_size": 32,
        "arch": "mobilenetv2_vf",
        "pretrained": WEIGHTS_SOURCE,
        "init_from": "lmo-kp2d",
        # from round 5 on: 8 surface keypoints by farthest-point sampling + the centre (PVNet's
        # choice; rounds 1-4 voted the box corners, which lie off the object)
        "keypoints": "fps",
    },
    # NOCS maps on lmo-kp2d's trunk; the service fits them to the depth (Umeyama with scale)
    "nocs": {
        "name": "lmo-nocs",
        "size": 128,
        "padding": 1.2,
        "num_points": 0,
        "width": 64,
        "mask_size": 32,
        "nocs": True,
        "arch": "mobilenetv2_nocs",
        "pretrained": WEIGHTS_SOURCE,
        "init_from": "lmo-kp2d",
    },
    # DenseFusion-style per-point poses from colour (sampled at each point's pixel) + depth
    # points, on lmo-nocs's trunk (its trained weights are the starting point)
    "dense": {
        "name": "lmo-dense",
        "size": 128,
        "padding": 1.2,
        "num_points": 256,
        "points_uv": True,
        "width": 64,
        "arch": "mobilenetv2_dense",
        "pretrained": WEIGHTS_SOURCE,
        "init_from": "lmo-nocs",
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


# DenseFusion's weight of the confidence regulariser (its ``w``, with distances in metres)
DENSE_CONF_W = 0.015


def _rows(x: torch.Tensor, cls: torch.Tensor) -> torch.Tensor:
    return x[torch.arange(len(cls), device=cls.device), cls]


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


def unit_vectors_to(kp: torch.Tensor, cells: torch.Tensor) -> torch.Tensor:
    """Unit vectors [B,K,2,M,M] from each cell centre ``cells`` [2,M,M] to each keypoint ``kp``
    [B,K,2] (both crop-normalised): the vectorfield targets."""
    d = kp[:, :, :, None, None] - cells
    return d / d.norm(dim=2, keepdim=True).clamp(min=1e-6)


def pvnet_loss(model: MobileVectorField, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    """PVNet's losses on the true class's row: smooth L1 between the predicted (unnormalised)
    vectors and the unit vectors from each on-object cell to each keypoint (the nearer of the
    keypoint set and its symmetric twin, per sample), plus the mask's cross-entropy."""
    vec, logits = model.forward_raw(batch["image"])
    vec, logits = _rows(vec, batch["cls"]), _rows(logits, batch["cls"])  # [B,K,2,M,M], [B,M,M]
    on = batch["mask"]
    cells = torch.stack([model.cell_x, model.cell_y])  # [2,M,M]
    n_on = on.sum((1, 2)).clamp(min=1.0)
    per_set = []
    for key in ("kp2d", "kp2d_sym"):
        target = unit_vectors_to(batch[key], cells)
        err = F.smooth_l1_loss(vec, target, reduction="none", beta=0.1).sum(2).mean(1)
        per_set.append(((err * on).sum((1, 2)) / n_on, target))
    pick = per_set[1][0] < per_set[0][0]
    l_vec = torch.where(pick, per_set[1][0], per_set[0][0]).mean()
    target = torch.where(pick.view(-1, 1, 1, 1, 1), per_set[1][1], per_set[0][1])
    l_seg = F.binary_cross_entropy_with_logits(logits, on)
    with torch.no_grad():
        unit = vec / vec.norm(dim=2, keepdim=True).clamp(min=1e-6)
        cos = (unit * target).sum(2).clamp(-1.0, 1.0).mean(1)  # [B,M,M]
        ang = torch.rad2deg(torch.acos(cos))
        ang_deg = ((ang * on).sum() / on.sum().clamp(min=1.0)).item()
    return l_vec + l_seg, {"vec": l_vec.item(), "seg": l_seg.item(), "ang_deg": ang_deg}


def nocs_loss(model: MobileNOCS, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    """On the true class's row: smooth L1 between predicted and target coordinates at the
    object cells with depth (the nearer of the target and its symmetric twin, per sample, as
    NOCS does for symmetric objects), plus the mask's cross-entropy."""
    raw, logits = model.forward_raw(batch["image"])
    nocs = torch.sigmoid(_rows(raw, batch["cls"]))  # [B,3,M,M]
    logits = _rows(logits, batch["cls"])
    valid = batch["nocs_valid"]
    n = valid.sum((1, 2)).clamp(min=1.0)
    per = [
        (F.smooth_l1_loss(nocs, batch[k], reduction="none", beta=0.05).sum(1) * valid).sum((1, 2))
        / n
        for k in ("nocs", "nocs_sym")
    ]
    l_nocs = torch.minimum(per[0], per[1]).mean()
    l_seg = F.binary_cross_entropy_with_logits(logits, batch["mask"])
    with torch.no_grad():
        err = torch.minimum(
            *[((nocs - batch[k]).norm(dim=1) * valid).sum((1, 2)) / n for k in ("nocs", "nocs_sym")]
        )
    return 10.0 * l_nocs + l_seg, {
        "nocs": l_nocs.item(),
        "seg": l_seg.item(),
        "err": err.mean().item(),
    }


def dense_loss(model: MobileDensePose, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    """DenseFusion's loss on the true class's row: per on-object point, the mean distance of
    the box keypoints under its predicted pose to the true ones (the nearer of the keypoint set
    and its symmetric twin, per point), weighted by the point's confidence with DenseFusion's
    ``- w log c`` regulariser, plus the points' on-object cross-entropy."""
    quat, trans, conf_logit, seg = model.forward_raw(
        batch["image"], batch["points"], batch["points_uv"]
    )
    cls = batch["cls"]
    quat, trans, conf = _rows(quat, cls), _rows(trans, cls), torch.sigmoid(_rows(conf_logit, cls))
    R = quat_xyzw_to_matrix(quat)  # [B,N,3,3]
    t = batch["points"] + trans  # [B,N,3] m, minus the point centroid
    kp = torch.einsum("bnij,bkj->bnki", R, batch["kp_obj"]) + t.unsqueeze(2)  # [B,N,K,3]
    dist = torch.minimum(
        *[(kp - batch[k].unsqueeze(1)).norm(dim=-1).mean(-1) for k in ("kp3d", "kp3d_sym")]
    )  # [B,N] m
    on = batch["point_on_obj"]
    n_on = on.sum().clamp(min=1.0)
    l_pose = ((dist * conf - DENSE_CONF_W * torch.log(conf.clamp(min=1e-6))) * on).sum() / n_on
    l_seg = F.binary_cross_entropy_with_logits(seg, on)
    with torch.no_grad():
        best = (conf * on).argmax(1)  # the pose the service keeps: the most confident point's
        err_best = dist[torch.arange(len(cls), device=best.device), best]
        has = on.sum(1) > 0
        err_mm = 1000.0 * ((dist * on).sum() / n_on).item()
        best_mm = 1000.0 * (err_best[has].mean().item() if bool(has.any()) else 0.0)
    return 10.0 * l_pose + l_seg, {
        "pose": l_pose.item(),
        "seg": l_seg.item(),
        "err_mm": err_mm,
        "best_mm": best_mm,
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
    if cfg.get("arch") == "mobilenetv2_dense":
        return MobileDensePose(size=cfg["size"], width=w, pretrained=pretrained)
    if cfg.get("arch") == "mobilenetv2_nocs":
        return MobileNOCS(size=cfg["size"], width=w, pretrained=pretrained)
    if cfg.get("arch") == "mobilenetv2_vf":
        return MobileVectorField(size=cfg["size"], width=w, pretrained=pretrained)
    if cfg.get("arch") == "mobilenetv2":
        return MobileKeypoints2D(size=cfg["size"], width=w, pretrained=pretrained)
    if kind.startswith("kp2d"):
        return Keypoints2D(size=cfg["size"], width=w)
    return Keypoints3D(size=cfg["size"], width=w)


def load_trunk(model: torch.nn.Module, path: Path) -> int:
    """Copy the shared trunk (every parameter of ``path``'s model that ``model`` has with the
    same name and shape) into ``model``; returns the epoch the source had reached."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    ref = model.state_dict()
    same = {
        k: v.to(ref[k].dtype)
        for k, v in ck["model"].items()
        if k in ref and ref[k].shape == v.shape
    }
    model.load_state_dict(same, strict=False)
    print(f"initialised {len(same)} of {len(ref)} tensors from {path}", file=sys.stderr)
    return int(ck.get("epoch", 0))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Train a bundled pose model")
    ap.add_argument("--kind", choices=sorted(CONFIGS), required=True)
    add_common_args(ap, epochs=15, batch=64)
    ap.add_argument(
        "--keypoints",
        choices=sorted(KEYPOINT_SETS),
        help="the keypoint set the targets use (default: the kind's; pvnet rounds 1-4: box)",
    )
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    cfg = CONFIGS[a.kind]
    if a.keypoints is not None:
        cfg = {**cfg, "keypoints": a.keypoints}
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
            nocs=cfg.get("nocs", False),
            points_uv=cfg.get("points_uv", False),
            keypoints=cfg.get("keypoints", "box"),
        )
        for s in splits
    ]
    crops = sum(len(p) for p in parts)
    model = build_model(a.kind)
    init = cfg.get("init_from")
    own = [CKPT_DIR / f"{cfg['name']}.pt", WEIGHTS_DIR / f"{cfg['name']}.fp16.pt"]
    if init and not any(p.exists() for p in own):  # a first run: start from the trunk's model
        cfg = {**cfg, "init_epoch": load_trunk(model, WEIGHTS_DIR / f"{init}.fp16.pt")}
    losses = {"kp3d": kp3d_loss, "pvnet": pvnet_loss, "nocs": nocs_loss, "dense": dense_loss}
    loss_fn = losses.get(a.kind, kp2d_loss)
    train(
        cfg["name"],
        model,
        epoch_loader(parts, a.batch, a.seed, workers=a.workers),
        loss_fn,
        a.epochs,
        a.lr,
        a.max_minutes,
        a.resume,
        crops // a.batch,
        anneal_minutes=a.anneal_minutes,
        device=a.device,
        amp=a.amp,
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
