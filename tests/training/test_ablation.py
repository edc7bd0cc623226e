"""The backbone ablation's scoring: keypoints to image pixels, PnP and ADD(-S) as the service."""

from __future__ import annotations

from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="the ablation needs the [train] extra's torch")

from tests.training.test_datasets import _split  # noqa: E402
from training.ablation import score_variant  # noqa: E402
from training.datasets import Cache, PoseSet, build_cache  # noqa: E402


class _Oracle:
    """A keypoint model that returns each crop's true keypoints (crop-normalised, its class's
    row), moved by ``shift``, at full confidence; the crops must come in the dataset's order."""

    def __init__(self, ds: PoseSet, shift: float = 0.0) -> None:
        self.ds, self.shift, self.next = ds, shift, 0

    def eval(self) -> _Oracle:
        return self

    def __call__(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b = images.shape[0]
        kp, conf = torch.zeros(b, 8, 9, 2), torch.ones(b, 8, 9)
        for j in range(b):
            item = self.ds[self.next]
            kp[j, int(item["cls"])] = item["kp2d"] + self.shift
            self.next += 1
        return kp, conf


@pytest.fixture()
def crops(tmp_path: Path, lmo_dir: Path) -> PoseSet:
    cache = Cache(build_cache(_split(tmp_path), tmp_path / "cache"))
    return PoseSet(cache, 128, 1.2, 0, augment=False, mask_size=32, lmo_dir=lmo_dir)


def test_true_keypoints_score_full_marks(crops: PoseSet, lmo_dir: Path) -> None:
    figs = score_variant(_Oracle(crops), crops, 10, lmo_dir)  # type: ignore[arg-type]
    assert figs["crops"] == 1 and figs["kp_error_px_median"] < 1e-3
    assert figs["kp_within_5px"] == 100.0 and figs["add_s_01d"] == 100.0


def test_moved_keypoints_cost_their_shift_in_pixels(crops: PoseSet, lmo_dir: Path) -> None:
    # 0.1 of the crop in x and y: the crop's side is 1.2 x the 70 x 60 px box's longer side
    figs = score_variant(_Oracle(crops, 0.1), crops, 10, lmo_dir)  # type: ignore[arg-type]
    side = 1.2 * 70
    assert figs["kp_error_px_median"] == pytest.approx(0.1 * side * 2**0.5, rel=0.02)
    assert figs["kp_within_5px"] == 0.0 and figs["add_s_01d"] == 0.0
