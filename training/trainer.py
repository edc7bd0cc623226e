"""A small resumable training loop: AdamW, cosine learning rate, checkpoints every epoch and at
a wall-time limit (so `make models` can be split over several sessions).

Two files per model: ``CKPT_DIR/<name>.pt`` (weights + optimiser, gitignored) and
``WEIGHTS_DIR/<name>.fp16.pt`` (fp16 weights + bookkeeping, small enough to commit). A run with
``--resume`` continues from the first, else (a fresh clone, or weights further on than the
checkpoint) from the second: the optimiser restarts, the weights and the epoch count carry on.

``--device cuda`` trains on a GPU (``--workers`` processes prepare the batches, ``--amp`` runs
the forward pass in bfloat16); checkpoints are written from the same state either way, so a
round trained on a GPU resumes on the CPU and the other way round (training/gpu_round.sh).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from training.paths import CKPT_DIR, WEIGHTS_DIR


def add_common_args(ap: argparse.ArgumentParser, *, epochs: int, batch: int) -> None:
    """The options every training script takes."""
    ap.add_argument("--data", default="training/data/lmo_syn")
    ap.add_argument(
        "--split",
        action="append",
        help="BOP split(s) under --data to train on (repeatable; default train)",
    )
    ap.add_argument("--epochs", type=int, default=epochs)
    ap.add_argument("--batch", type=int, default=batch)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-minutes", type=float, default=1e9)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument(
        "--anneal-minutes",
        type=float,
        default=None,
        help="cosine learning rate over this much wall time instead of the epochs",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:1, ...")
    ap.add_argument(
        "--workers", type=int, default=0, help="DataLoader worker processes (0: in the trainer)"
    )
    ap.add_argument(
        "--amp", action="store_true", help="bfloat16 autocast on a CUDA device (ignored on CPU)"
    )


def epoch_loader(
    parts: list, batch: int, seed: int, collate: Callable | None = None, workers: int = 0
) -> Callable[[int], DataLoader]:
    """``epoch -> DataLoader`` over the concatenated ``parts``, shuffled by (seed, epoch); each
    part sees the epoch (its augmentation is seeded by it and the item's index, so ``workers``
    processes give the same batches as none)."""
    ds: Dataset = torch.utils.data.ConcatDataset(parts)

    def loader(epoch: int) -> DataLoader:
        for p in parts:
            p.epoch = epoch  # set before the workers start: they inherit it
        g = torch.Generator().manual_seed(seed * 1000 + epoch)
        return DataLoader(
            ds,
            batch_size=batch,
            shuffle=True,
            drop_last=True,
            collate_fn=collate,
            generator=g,
            num_workers=workers,
            prefetch_factor=4 if workers else None,
        )

    return loader


def to_device(batch: object, device: torch.device) -> object:
    """``batch`` with every tensor in it (nested in tuples, lists and dicts) on ``device``; other
    values (numpy boxes, numbers) as they are."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


def save_weights(path: Path, model: nn.Module, state: dict, extra: dict) -> None:
    """fp16 weights (integer buffers as they are) with the bookkeeping, for committing."""
    half = {
        k: (v.half() if v.is_floating_point() else v).cpu() for k, v in model.state_dict().items()
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(
        {
            "model": half,
            **{k: state[k] for k in ("epoch", "step", "wall_s", "history")},
            "extra": extra,
        },
        tmp,
    )
    tmp.replace(path)


def load_checkpoint(path: Path, model: nn.Module, opt: torch.optim.Optimizer | None = None) -> dict:
    """Load weights (and optimiser state) in place; returns the checkpoint's bookkeeping."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    ref = model.state_dict()
    model.load_state_dict(
        {k: v.to(ref[k].dtype) if k in ref else v for k, v in ck["model"].items()}
    )
    if opt is not None and "opt" in ck:
        opt.load_state_dict(ck["opt"])
    return ck


def _steps(path: Path) -> int:
    return int(torch.load(path, map_location="cpu", weights_only=False).get("step", 0))


def resume_source(checkpoint: Path, weights: Path) -> Path:
    """What a round resumes from: the checkpoint (weights + optimiser), unless the fp16 weights
    are further on (a round trained elsewhere, e.g. on a GPU machine, whose weights were
    copied in: training/gpu_round.sh) or it is missing."""
    if not checkpoint.exists():
        return weights
    if weights.exists() and _steps(weights) > _steps(checkpoint):
        return weights
    return checkpoint


def train(
    name: str,
    model: nn.Module,
    loader_for_epoch: Callable[[int], Iterable],
    loss_fn: Callable[[nn.Module, object], tuple[torch.Tensor, dict[str, float]]],
    epochs: int,
    lr: float,
    max_minutes: float,
    resume: bool,
    steps_per_epoch: int,
    extra: dict | None = None,
    anneal_minutes: float | None = None,
    weights_dir: Path = WEIGHTS_DIR,
    device: str = "cpu",
    amp: bool = False,
) -> dict:
    """Train until ``epochs`` are done or ``max_minutes`` pass; save ``CKPT_DIR/name.pt``.

    The fp16 weights go to ``weights_dir/name.fp16.pt`` (``WEIGHTS_DIR``, committed, unless
    told otherwise). The learning rate follows a cosine from ``lr`` over all ``epochs``, or, with
    ``anneal_minutes``, over that much wall time of this run (a resumed run that must finish
    inside a time budget still ends at a low rate).
    The model trains on ``device``; ``amp`` runs the forward pass and loss under bfloat16
    autocast there (CUDA only).
    Returns the bookkeeping dict (epoch, step, wall_s, history, done).
    """
    dev = torch.device(device)
    model.to(dev)  # before the optimiser and the resume: its state follows the parameters
    autocast = amp and dev.type == "cuda"
    CKPT_DIR.mkdir(parents=True, exist_ok=True)
    path = CKPT_DIR / f"{name}.pt"
    weights = weights_dir / f"{name}.fp16.pt"
    opt = torch.optim.AdamW(
        [p for p in model.parameters() if p.requires_grad], lr=lr, weight_decay=1e-4
    )
    state = {"epoch": 0, "step": 0, "wall_s": 0.0, "history": [], "done": False}
    source = resume_source(path, weights)
    if resume and source.exists():
        ck = load_checkpoint(source, model, opt if source == path else None)
        state.update({k: ck[k] for k in ("epoch", "step", "wall_s", "history")})
        print(f"[{name}] resumed from {source.name} at epoch {state['epoch']}", file=sys.stderr)
    total_steps = max(epochs * steps_per_epoch, 1)
    t_start = time.time()
    wall0 = state["wall_s"]

    def save() -> None:
        state["wall_s"] = wall0 + time.time() - t_start
        torch.save(
            {"model": model.state_dict(), "opt": opt.state_dict(), **state, "extra": extra or {}},
            path,
        )
        save_weights(weights, model, state, extra or {})

    stop = False
    run_step = 0
    while state["epoch"] < epochs and not stop:
        model.train()
        sums: dict[str, float] = {}
        n = 0
        t_ep = time.time()
        for batch in loader_for_epoch(state["epoch"]):
            if anneal_minutes:
                frac = min((time.time() - t_start) / 60 / anneal_minutes, 1.0)
            else:
                frac = min(state["step"] / total_steps, 1.0)
            warm = min(1.0, (run_step + 1) / 200)
            run_step += 1
            for g in opt.param_groups:
                g["lr"] = lr * warm * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=autocast):
                loss, parts = loss_fn(model, to_device(batch, dev))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            state["step"] += 1
            n += 1
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            if n % 50 == 0:
                msg = " ".join(f"{k}={v / n:.4f}" for k, v in sums.items())
                print(
                    f"[{name}] ep {state['epoch']} it {n}/{steps_per_epoch} {msg} "
                    f"({(time.time() - t_ep) / n:.2f} s/it)",
                    file=sys.stderr,
                    flush=True,
                )
            if (time.time() - t_start) / 60 > max_minutes:
                stop = True
                break
        if not stop:
            state["epoch"] += 1
            state["history"].append({k: v / max(n, 1) for k, v in sums.items()})
        save()
        print(
            f"[{name}] epoch {state['epoch']} saved ({state['wall_s']:.0f} s total)",
            file=sys.stderr,
            flush=True,
        )
    state["done"] = state["epoch"] >= epochs
    save()
    return state
