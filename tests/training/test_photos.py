"""The photo pools: disjoint by name, crops of the asked size, procedural fallback when absent."""

from __future__ import annotations

import numpy as np
import pytest

from training import photos


def test_training_and_domain_shift_pools_share_no_photo() -> None:
    for source in photos.TRAIN:
        assert not set(photos.TRAIN[source]) & set(photos.SHIFT.get(source, ()))


def test_random_crop_has_the_asked_size_and_comes_from_the_photo() -> None:
    rng = np.random.default_rng(0)
    photo = rng.integers(0, 255, (300, 500, 3), dtype=np.uint8)
    for wh in ((256, 256), (640, 480), (64, 32)):
        crop = photos.random_crop(rng, photo, wh)
        assert crop.shape == (wh[1], wh[0], 3) and crop.dtype == np.uint8
        assert crop.flags["C_CONTIGUOUS"]
    flat = np.full((100, 100, 3), 77, np.uint8)
    assert np.all(photos.random_crop(rng, flat, (40, 40)) == 77)


def test_an_empty_pool_gives_none(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(photos, "load_pool", lambda pool: ())
    rng = np.random.default_rng(1)
    assert photos.photo_texture(rng, "train") is None
    assert photos.photo_background(rng, "shift", 64, 48) is None


def test_installed_photos_load_downscaled() -> None:
    paths = photos.pool_paths("train")
    if not paths:
        pytest.skip("the photo packages are not installed (apt-get install mate-backgrounds)")
    pool = photos.load_pool("train")
    assert len(pool) == len(paths)
    assert all(max(p.shape[:2]) <= photos.MAX_SIDE and p.ndim == 3 for p in pool)
