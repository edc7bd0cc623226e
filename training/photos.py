"""Real photographs for table surfaces and backgrounds, from Debian's wallpaper packages.

The renders get real-photo statistics (natural textures, sensor noise, bokeh) from photographs
that Debian ships as desktop backgrounds; nothing is downloaded. Install them with

    apt-get install mate-backgrounds plasma-workspace-wallpapers gnome-backgrounds

All three are GPL-2+ (``/usr/share/doc/<package>/copyright``); the photos are used as training
textures only and are not redistributed with the models.

The photos are split once, by name, into a training pool and a *domain-shift* pool: the
``test_shift`` split is rendered with the second pool only, so its surfaces and backgrounds
never occur in training.
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path

import cv2
import numpy as np

PACKAGES = ("mate-backgrounds", "plasma-workspace-wallpapers", "gnome-backgrounds")
MATE = Path("/usr/share/backgrounds/mate/nature")
PLASMA = Path("/usr/share/wallpapers")
GNOME = Path("/usr/share/backgrounds/gnome")
# photographs (not drawings or gradients) in those packages, by pool
TRAIN = {
    "mate": (
        "Aqua",
        "Blinds",
        "Dune",
        "FreshFlower",
        "Garden",
        "GreenMeadow",
        "LadyBird",
        "RainDrops",
    ),
    "plasma": ("BytheWater", "ColorfulCups", "EveningGlow", "FallenLeaf", "Path", "Kite"),
    "gnome": ("wood-l",),
}
SHIFT = {
    "mate": ("Storm", "TwoWings", "Wood", "YellowFlower"),
    "plasma": ("ColdRipple", "Grey", "OneStandsOut", "DarkestHour", "summer_1am"),
    "gnome": ("wood-d",),
}
MAX_SIDE = 1024  # photos are kept downscaled in memory
# a folder written by export_pool (<source>/<name>.jpg) read instead of the installed packages:
# the photos travel to a machine without them (training/gpu_prep.sh)
PHOTOS_DIR_ENV = "SEXTANT_PHOTOS_DIR"


def _path(source: str, name: str) -> Path:
    root = os.environ.get(PHOTOS_DIR_ENV)
    if root:  # a copy made by export_pool, on a machine without the packages
        return Path(root) / source / f"{name}.jpg"
    if source == "mate":
        return MATE / f"{name}.jpg"
    if source == "gnome":
        return GNOME / f"{name}.webp"
    images = PLASMA / name / "contents" / "images"
    sizes = sorted(images.glob("1920x1080.*")) or sorted(images.glob("*"))
    return sizes[0] if sizes else images / "missing"


def pool_paths(pool: str) -> list[Path]:
    """The photo files of ``pool`` ("train" or "shift") that are installed."""
    table = {"train": TRAIN, "shift": SHIFT}[pool]
    paths = [_path(src, n) for src, names in table.items() for n in names]
    return [p for p in paths if p.exists()]


@cache
def load_pool(pool: str) -> tuple[np.ndarray, ...]:
    """The pool's photos as uint8 RGB arrays (longest side <= MAX_SIDE); empty when none of
    the packages is installed."""
    photos = (_read_downscaled(p) for p in pool_paths(pool))
    return tuple(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) for bgr in photos if bgr is not None)


def _read_downscaled(path: Path) -> np.ndarray | None:
    """The photo at ``path`` as uint8 BGR with its longest side <= MAX_SIDE; None when it is
    missing or unreadable."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.exists() else None
    if bgr is None:
        return None
    s = MAX_SIDE / max(bgr.shape[:2])
    if s < 1:
        bgr = cv2.resize(bgr, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return bgr


def export_pool(pool: str, out_dir: str | Path, quality: int = 95) -> list[Path]:
    """Write the installed photos of ``pool`` as ``out_dir/<source>/<name>.jpg``, downscaled
    as :func:`load_pool` keeps them, for ``$SEXTANT_PHOTOS_DIR``; returns the files written."""
    table = {"train": TRAIN, "shift": SHIFT}[pool]
    written = []
    for source, names in table.items():
        for name in names:
            bgr = _read_downscaled(_path(source, name))
            if bgr is None:
                continue
            out = Path(out_dir) / source / f"{name}.jpg"
            out.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(out), bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
            written.append(out)
    return written


def main(argv: list[str] | None = None) -> None:
    import argparse

    ap = argparse.ArgumentParser(description="Copy a photo pool for $SEXTANT_PHOTOS_DIR")
    ap.add_argument("--pool", choices=("train", "shift"), default="train")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    files = export_pool(a.pool, a.out)
    print(f"{len(files)} photos of the {a.pool} pool in {a.out}")


def random_crop(
    rng: np.random.Generator, photo: np.ndarray, out_wh: tuple[int, int], min_frac: float = 0.25
) -> np.ndarray:
    """A random axis-aligned crop (aspect of ``out_wh``, 25-100% of the photo's side), maybe
    mirrored, resized to ``out_wh``; uint8 RGB."""
    h, w = photo.shape[:2]
    aspect = out_wh[0] / out_wh[1]
    side = rng.uniform(min_frac, 1.0)
    cw = min(w, int(side * min(w, h * aspect)))
    ch = min(h, max(8, int(cw / aspect)))
    x0 = int(rng.integers(0, w - cw + 1))
    y0 = int(rng.integers(0, h - ch + 1))
    crop = photo[y0 : y0 + ch, x0 : x0 + cw]
    if rng.uniform() < 0.5:
        crop = crop[:, ::-1]
    return np.ascontiguousarray(cv2.resize(crop, out_wh, interpolation=cv2.INTER_AREA))


def photo_texture(rng: np.random.Generator, pool: str, size: int = 256) -> np.ndarray | None:
    """A square texture cut from a photo of ``pool``, or None when the pool is empty."""
    photos = load_pool(pool)
    if not photos:
        return None
    return random_crop(rng, photos[int(rng.integers(len(photos)))], (size, size))


def photo_background(
    rng: np.random.Generator, pool: str, width: int, height: int
) -> np.ndarray | None:
    """A ``width`` x ``height`` background cut from a photo of ``pool``, or None."""
    photos = load_pool(pool)
    if not photos:
        return None
    return random_crop(rng, photos[int(rng.integers(len(photos)))], (width, height), 0.4)


if __name__ == "__main__":
    main()
