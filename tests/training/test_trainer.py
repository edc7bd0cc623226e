"""The training loop's device plumbing: batches follow the model's device, worker processes give
the batches the trainer would make itself, and the committed weights are CPU fp16 tensors that
a later round resumes from."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the trainer needs the [train] extra's torch")

from training import trainer  # noqa: E402
from training.datasets import Cache, PoseSet, build_cache  # noqa: E402
from training.nets import Keypoints2D  # noqa: E402
from training.train_pose import kp2d_loss  # noqa: E402

from .test_datasets import _split  # noqa: E402


@pytest.fixture(scope="module")
def pose_set(tmp_path_factory: pytest.TempPathFactory) -> PoseSet:
    root = tmp_path_factory.mktemp("bop")
    cache = Cache(build_cache(_split(root), root / "cache"))
    return PoseSet(cache, 64, 1.5, 0, augment=True, seed=3, mask_size=16)


def test_to_device_moves_every_nested_tensor_and_keeps_the_rest() -> None:
    boxes = np.zeros((2, 5))
    batch = (torch.ones(2), [torch.zeros(1), boxes], {"a": torch.arange(3), "n": 4})
    out = trainer.to_device(batch, torch.device("cpu"))
    assert isinstance(out, tuple) and isinstance(out[1], list)
    assert torch.equal(out[0], batch[0]) and out[1][1] is boxes and out[2]["n"] == 4
    assert torch.equal(out[2]["a"], torch.arange(3))


def test_worker_processes_give_the_same_batches(pose_set: PoseSet) -> None:
    parts = [pose_set, pose_set]  # the one crop twice: batches of 1, shuffled by the seed

    def batches(workers: int) -> list[dict]:
        return list(trainer.epoch_loader(parts, 1, 5, workers=workers)(2))

    inline, pooled = batches(0), batches(2)
    assert len(inline) == len(pooled) == 2
    for a, b in zip(inline, pooled, strict=True):
        assert a.keys() == b.keys()
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_round_saves_cpu_fp16_weights_that_the_next_resumes_from(
    pose_set: PoseSet, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(trainer, "CKPT_DIR", tmp_path / "ckpt")
    torch.manual_seed(0)

    def round_(epochs: int) -> tuple[Keypoints2D, dict]:
        model = Keypoints2D(size=64, width=8)
        state = trainer.train(
            "tiny-kp2d",
            model,
            trainer.epoch_loader([pose_set] * 4, 2, 0),
            kp2d_loss,
            epochs,
            1e-3,
            5.0,
            True,
            2,
            weights_dir=tmp_path / "weights",
            device="cpu",
            amp=True,  # ignored off CUDA
        )
        return model, state

    _, first = round_(1)
    weights = torch.load(tmp_path / "weights" / "tiny-kp2d.fp16.pt", weights_only=False)
    floats = [v for v in weights["model"].values() if v.is_floating_point()]
    assert floats and all(v.dtype == torch.float16 and v.device.type == "cpu" for v in floats)
    assert first["epoch"] == 1 and first["step"] == 2 and first["done"]
    model, second = round_(2)  # resumes from the checkpoint: one more epoch
    assert second["epoch"] == 2 and second["step"] == 4
    assert all(p.device.type == "cpu" for p in model.parameters())


def test_a_round_resumes_from_weights_further_on_than_its_checkpoint(tmp_path: Path) -> None:
    """Weights trained elsewhere (a GPU round) and copied in win over an older checkpoint."""
    ckpt, weights = tmp_path / "m.pt", tmp_path / "m.fp16.pt"
    assert trainer.resume_source(ckpt, weights) == weights  # a fresh clone
    torch.save({"step": 100}, ckpt)
    assert trainer.resume_source(ckpt, weights) == ckpt
    torch.save({"step": 100}, weights)  # the same round: the checkpoint has the optimiser
    assert trainer.resume_source(ckpt, weights) == ckpt
    torch.save({"step": 5000}, weights)
    assert trainer.resume_source(ckpt, weights) == weights
