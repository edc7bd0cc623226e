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


def test_an_exported_pool_is_read_in_place_of_the_packages(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """export_pool's copy under $SEXTANT_PHOTOS_DIR: what a machine without the packages reads."""
    import cv2

    rng = np.random.default_rng(2)
    original = cv2.GaussianBlur(rng.integers(0, 255, (1000, 2048, 3), dtype=np.uint8), (0, 0), 3)
    (tmp_path / "mate").mkdir()
    cv2.imwrite(str(tmp_path / "mate" / "Aqua.jpg"), original, [cv2.IMWRITE_JPEG_QUALITY, 98])
    monkeypatch.setattr(photos, "MATE", tmp_path / "mate")
    monkeypatch.setattr(photos, "TRAIN", {"mate": ("Aqua", "Missing")})
    monkeypatch.delenv(photos.PHOTOS_DIR_ENV, raising=False)
    written = photos.export_pool("train", tmp_path / "copy")
    assert written == [tmp_path / "copy" / "mate" / "Aqua.jpg"]
    photos.load_pool.cache_clear()
    try:
        expected = photos.load_pool("train")[0]
        monkeypatch.setenv(photos.PHOTOS_DIR_ENV, str(tmp_path / "copy"))
        photos.load_pool.cache_clear()
        assert photos.pool_paths("train") == written
        copied = photos.load_pool("train")[0]
    finally:
        photos.load_pool.cache_clear()
    assert copied.shape == expected.shape == (500, 1024, 3)
    assert np.abs(copied.astype(int) - expected).mean() < 2.0
