"""Synthetic RGB-D frames of the eight LM-O objects in BOP format.

    python -m training.generate --out DIR --split train --frames N --seed S [--workers W]
                                [--shading phong|pbr] [--lmo-dir DIR]

Each frame f is generated from its own random stream ``default_rng([seed, f])`` so the output
is deterministic by seed whatever the number of workers. Frames are grouped into scenes of
``--frames-per-scene`` images (each frame is a new random layout; the scene folder is only a
BOP container). ``DIR/models_eval`` gets a copy of the LM-O evaluation models, so ``DIR`` is a
complete BOP dataset (``sextant eval --dataset DIR --split S`` scores it).

``--shading pbr`` renders the same layouts (poses, masks, sensor draws) physically based: its
materials, lights and environment come from a second stream spawned off the frame's, so the
frame's own stream, and every phong split, stays as it was.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

from training import scene as sc
from training.bop_write import Annotation, SceneWriter, copy_models
from training.lmo import OBJ_IDS, add_lmo_dir_arg, camera_K, load_camera, load_mesh, models_info
from training.photos import load_pool, photo_background, photo_texture, random_crop
from training.render import Draw, Light, PbrLight, Renderer
from training.sensor import kinect_depth, rgb_artefacts
from training.textures import gradient_sky, random_background, random_texture, wrap_blur

WIDTH, HEIGHT = 640, 480
N_DISTRACTOR_MESHES = 12
# clutter profiles: (table spread radius range m, disc packing factor, floating occluder prob.)
CLUTTER = {"sparse": ((0.15, 0.35), 0.8, 0.15), "dense": ((0.1, 0.3), 0.6, 0.3)}
# --photos: which photo pool (training.photos) gives table surfaces and backgrounds; "train"
# mixes photos (this share of frames) with procedural textures, "shift" uses only the held-out
# photos and another set of distractor shapes (the domain-shift split)
PHOTOS = ("none", "train", "shift")
PHOTO_SHARE = 0.6
DISTRACTOR_SEEDS = {"none": 12345, "train": 12345, "shift": 777}
# --shading: phong (the shipped models' data) or pbr (Cook-Torrance, image-based light, shadows)
SHADINGS = ("phong", "pbr")
ENV_WH = (64, 32)  # the pbr environment map (equirectangular)
# light tints: warm (about 3000 K) .. white .. cool (about 8000 K)
WARM, COOL = np.array([1.0, 0.8, 0.6]), np.array([0.75, 0.85, 1.0])


class FrameGenerator:
    """Owns one GL context with the LM-O meshes, a table and distractor primitives."""

    def __init__(
        self,
        clutter: str = "dense",
        lmo_dir: str | Path | None = None,
        photos: str = "none",
        shading: str = "phong",
    ) -> None:
        if clutter not in CLUTTER:
            raise ValueError(f"clutter must be one of {sorted(CLUTTER)}, got {clutter!r}")
        if photos not in PHOTOS:
            raise ValueError(f"photos must be one of {PHOTOS}, got {photos!r}")
        if shading not in SHADINGS:
            raise ValueError(f"shading must be one of {SHADINGS}, got {shading!r}")
        self.spread_range, self.packing, self.p_float = CLUTTER[clutter]
        self.photos = photos
        self.shading = shading
        cam = load_camera(lmo_dir)
        self.K = camera_K(cam)
        self.r = Renderer(WIDTH, HEIGHT, self.K)
        self.pts_obj_m: dict[int, np.ndarray] = {}
        info = models_info(lmo_dir)
        self.radius_m = {o: info[o]["diameter"] / 2000.0 for o in OBJ_IDS}
        for o in OBJ_IDS:
            m = load_mesh(o, lmo_dir)
            self.r.add_ply_mesh(f"obj{o}", m)
            pts_mm = m.vertices_mm.astype(np.float32)
            self.pts_obj_m[o] = pts_mm[:: max(1, len(pts_mm) // 2000)] / 1000.0
        # table: a 4 m square, uv repeating every 0.4-ish m
        half = 2.0
        pts = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
        uvs = (pts[:, :2] + half) * 2.5
        self.r.add_mesh(
            "table",
            pts * 1000,
            np.array([[0, 1, 2], [0, 2, 3]]),
            np.tile([0, 0, 1.0], (4, 1)),
            np.ones((4, 3)),
            uvs,
        )
        # distractor primitives 3-16 cm across, uploaded in mm like the objects (drawn at the
        # default scale, mm -> m)
        drng = np.random.default_rng(DISTRACTOR_SEEDS[photos])
        self.distractors: list[tuple[str, np.ndarray]] = []
        for i in range(N_DISTRACTOR_MESHES):
            kind = ("box", "sphere", "cylinder")[i % 3]
            size = drng.uniform(0.03, 0.16, size=3)
            if kind == "sphere" and drng.uniform() < 0.5:
                size[:] = size[0]
            p, f, n = sc.primitive_mesh(kind, size)
            key = f"dis{i}"
            self.r.add_mesh(key, p * 1000, f, n, np.ones_like(p))
            self.distractors.append((key, p))

    def make(self, rng: np.random.Generator) -> dict:
        """Render one random frame; returns rgb, depth_mm, per-instance masks and poses."""
        look_at = np.array([*rng.uniform(-0.05, 0.05, size=2), 0.05])
        cam = sc.sample_camera(rng, look_at)
        n_obj = int(rng.integers(3, 9))
        obj_ids = [int(o) for o in rng.permutation(OBJ_IDS)[:n_obj]]
        n_dis = int(rng.integers(0, 7))
        dis_idx = [int(i) for i in rng.integers(0, len(self.distractors), size=n_dis)]
        spread = rng.uniform(*self.spread_range)
        radii = [self.radius_m[o] for o in obj_ids] + [0.06] * n_dis
        xys = sc.place_discs(rng, radii, spread, self.packing)
        self.r.add_texture("table", self._surface(rng))
        draws: list[Draw] = [
            Draw(
                "table",
                cam.R_cam_from_world,
                cam.t_cam_from_world_m,
                0,
                color_gain=tuple(rng.uniform(0.7, 1.2, size=3)),
                texture_key="table",
            )
        ]
        gts = []
        K = self.K
        for k, o in enumerate(obj_ids):
            if xys[k] is None:
                continue
            R_w = sc.sample_orientation(rng)
            t_w = sc.rest_on_table(R_w, self.pts_obj_m[o], xys[k])
            R_c = cam.R_cam_from_world @ R_w
            t_c = cam.R_cam_from_world @ t_w + cam.t_cam_from_world_m
            uvw = K @ t_c
            u, v = uvw[:2] / uvw[2]
            if t_c[2] < 0.25 or not (0 <= u < WIDTH and 0 <= v < HEIGHT):
                continue
            # brightness varies freely; hue only a little (a white can stays white)
            gain = rng.uniform(0.94, 1.06, size=3) * rng.uniform(0.75, 1.25)
            draws.append(
                Draw(
                    f"obj{o}",
                    R_c,
                    t_c,
                    len(gts) + 1,
                    color_gain=tuple(gain),
                    color_offset=tuple(rng.uniform(-0.04, 0.04, size=3)),
                )
            )
            gts.append((o, R_c, t_c))
        for j, di in enumerate(dis_idx):
            xy = xys[len(obj_ids) + j]
            if xy is None:
                continue
            key, p = self.distractors[di]
            R_w = sc.random_rotation(rng) if rng.uniform() < 0.5 else sc.rot_z(rng.uniform(0, 6.3))
            t_w = sc.rest_on_table(R_w, p, xy)
            if rng.uniform() < self.p_float:  # floating occluder nearer the camera
                t_w = t_w + np.array([0, 0, rng.uniform(0.05, 0.25)])
            col = tuple(rng.uniform(0.05, 1.0, size=3))
            draws.append(
                Draw(
                    key,
                    cam.R_cam_from_world @ R_w,
                    cam.R_cam_from_world @ t_w + cam.t_cam_from_world_m,
                    100 + j,
                    color_gain=col,
                )
            )
        light_dir_world = np.array([*rng.normal(0, 0.6, size=2), -1.0])
        light = Light(
            direction_cam=cam.R_cam_from_world @ light_dir_world,
            color=tuple(rng.uniform(0.85, 1.0, size=3) * rng.uniform(0.7, 1.4)),
            ambient=rng.uniform(0.15, 0.6),
            specular=rng.uniform(0.0, 0.6),
            shininess=rng.uniform(4, 64),
        )
        if self.shading == "pbr":
            # its own stream: spawning leaves rng's draws (and the rest of the frame) as they are
            light = self._pbr(rng.spawn(1)[0], draws, cam, light_dir_world)
        rgb, depth_m, inst = self.r.render(draws, light)
        bg = self._background(rng)
        empty = inst == 0
        empty &= depth_m == 0
        rgb = np.where(empty[..., None], bg, rgb)
        depth_mm = kinect_depth(rng, depth_m, rgb)
        rgb = rgb_artefacts(rng, rgb)
        objs = []
        for k, (o, R_c, t_c) in enumerate(gts):
            _, _, alone = self.r.render([draws[k + 1]], light, need_color=False)
            full = alone == k + 1
            visib = inst == k + 1
            objs.append(Annotation(o, R_c, t_c * 1000.0, mask_full=full, mask_visib=visib))
        return {"rgb": rgb, "depth_mm": depth_mm, "objects": objs}

    def _pbr(
        self,
        prng: np.random.Generator,
        draws: list[Draw],
        cam: sc.Camera,
        key_dir_world: np.ndarray,
    ) -> PbrLight:
        """Materials of the draws (set in place) and the lights of a pbr frame: the key light
        from phong's light direction, a fill light from about the other side, an environment."""
        for d in draws:
            d.roughness, d.metallic = _material(prng, d.inst_id)
            d.casts_shadow = d.inst_id != 0  # the table only receives
        fill_xy = -key_dir_world[:2] + prng.normal(0, 0.5, size=2)
        fill_dir_world = np.array([*fill_xy, -prng.uniform(0.2, 1.0)])
        yaw = sc.rot_z(prng.uniform(0, 2 * np.pi))
        return PbrLight(
            key_dir_cam=cam.R_cam_from_world @ key_dir_world,
            key_color=tuple(_tint(prng)),
            key_intensity=prng.uniform(0.8, 2.2),
            fill_dir_cam=cam.R_cam_from_world @ fill_dir_world,
            fill_color=tuple(_tint(prng)),
            fill_intensity=prng.uniform(0.05, 0.5),
            env_rgb=self._environment(prng),
            env_intensity=prng.uniform(0.4, 1.3),
            env_from_cam=yaw @ cam.R_cam_from_world.T,
        )

    def _environment(self, prng: np.random.Generator) -> np.ndarray:
        """An equirectangular environment (uint8, ENV_WH): a blurred crop of a photo of the
        split's pool, mirrored into a seamless panorama (row 0 up); a gradient sky without."""
        photos = load_pool(self.photos) if self.photos != "none" else ()
        if not photos:
            return gradient_sky(prng, *ENV_WH)
        w, h = ENV_WH
        half = random_crop(prng, photos[int(prng.integers(len(photos)))], (w // 2, h), 0.5)
        return wrap_blur(np.hstack([half, half[:, ::-1]]), prng.uniform(0.7, 2.0))

    def _use_photo(self, rng: np.random.Generator) -> bool:
        # no draw at all without photos, so those splits stay as they were
        if self.photos == "none":
            return False
        return self.photos == "shift" or rng.uniform() < PHOTO_SHARE

    def _surface(self, rng: np.random.Generator) -> np.ndarray:
        tex = photo_texture(rng, self.photos) if self._use_photo(rng) else None
        return tex if tex is not None else random_texture(rng)

    def _background(self, rng: np.random.Generator) -> np.ndarray:
        bg = photo_background(rng, self.photos, WIDTH, HEIGHT) if self._use_photo(rng) else None
        return bg if bg is not None else random_background(rng, WIDTH, HEIGHT)


def _tint(rng: np.random.Generator) -> np.ndarray:
    """A random light colour between warm and cool (brightest channel 1)."""
    t = rng.uniform(-1, 1)
    c = 1 + abs(t) * ((WARM if t < 0 else COOL) - 1)
    return c / c.max()


def _material(rng: np.random.Generator, inst_id: int) -> tuple[float, float]:
    """(roughness, metallic) of a draw: the table (id 0), an LM-O object (mostly dielectric) or
    a distractor (ids from 100: anything from a mirror to chalk, a third of them metal)."""
    if inst_id == 0:
        return rng.uniform(0.25, 0.95), 0.0
    if inst_id < 100:
        return rng.uniform(0.3, 0.9), rng.uniform(0.0, 0.2)
    metal = rng.uniform() < 0.33
    return rng.uniform(0.05, 1.0), rng.uniform(0.6, 1.0) if metal else rng.uniform(0.0, 0.2)


def _scene_worker(args: tuple[str, str, int, int, int, int, str, str | None, str, str]) -> int:
    out, split, seed, scene_id, first, count, clutter, lmo_dir, photos, shading = args
    os.environ.setdefault("LP_NUM_THREADS", "1")
    key = (clutter, lmo_dir, photos, shading)
    gen = _WORKER.get(key)
    if gen is None:
        gen = _WORKER[key] = FrameGenerator(clutter, lmo_dir, photos, shading)
    writer = SceneWriter(Path(out) / split / f"{scene_id:06d}")
    for im_id in range(count):
        rng = np.random.default_rng([seed, first + im_id])
        fr = gen.make(rng)
        quality = int(rng.integers(60, 96))
        writer.add(im_id, fr["rgb"], fr["depth_mm"], gen.K, fr["objects"], quality)
    writer.close()
    return count


_WORKER: dict[tuple[str, str | None, str, str], FrameGenerator] = {}


def generate(
    out: str | Path,
    split: str,
    frames: int,
    seed: int,
    workers: int = 1,
    frames_per_scene: int = 100,
    clutter: str = "dense",
    lmo_dir: str | Path | None = None,
    photos: str = "none",
    shading: str = "phong",
) -> None:
    """Write ``frames`` frames to ``out/split`` (BOP layout) and the evaluation models to
    ``out/models_eval``, printing progress to stderr. ``lmo_dir``: see ``training.lmo``;
    ``photos``: see ``PHOTOS``; ``shading``: see ``SHADINGS``. Scenes an earlier run finished
    are kept (resumable)."""
    if clutter not in CLUTTER:
        raise ValueError(f"clutter must be one of {sorted(CLUTTER)}, got {clutter!r}")
    if shading not in SHADINGS:
        raise ValueError(f"shading must be one of {SHADINGS}, got {shading!r}")
    copy_models(out, lmo_dir)
    root = None if lmo_dir is None else str(lmo_dir)
    jobs = []
    skipped = 0
    for s, first in enumerate(range(0, frames, frames_per_scene)):
        if (Path(out) / split / f"{s:06d}" / "scene_gt_info.json").exists():
            skipped += min(frames_per_scene, frames - first)  # written by an earlier run
            continue
        jobs.append(
            (
                str(out),
                split,
                seed,
                s,
                first,
                min(frames_per_scene, frames - first),
                clutter,
                root,
                photos,
                shading,
            )
        )
    t0 = time.time()
    done = skipped
    if workers <= 1:
        results = map(_scene_worker, jobs)
    else:
        pool = mp.get_context("spawn").Pool(workers)
        results = pool.imap_unordered(_scene_worker, jobs)
    for n in results:
        done += n
        rate = (done - skipped) / (time.time() - t0)
        print(
            f"[generate] {split}: {done}/{frames} frames ({rate:.1f} frames/s)",
            file=sys.stderr,
            flush=True,
        )
    if workers > 1:
        pool.close()
        pool.join()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--split", default="train")
    ap.add_argument("--frames", type=int, required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--frames-per-scene", type=int, default=100)
    ap.add_argument(
        "--clutter",
        choices=sorted(CLUTTER),
        default="dense",
        help="dense: touching, mutually occluding objects (LM-O-like); sparse: "
        "objects mostly apart",
    )
    ap.add_argument(
        "--photos",
        choices=PHOTOS,
        default="none",
        help="table surfaces and backgrounds from real photographs (training.photos): train = "
        f"{PHOTO_SHARE * 100:.0f}%% of the frames from the training pool, shift = the "
        "held-out pool only (and other distractor shapes): the domain-shift split",
    )
    ap.add_argument(
        "--shading",
        choices=SHADINGS,
        default="phong",
        help="phong: the Blinn-Phong renders the shipped models were trained on; pbr: "
        "Cook-Torrance (GGX) materials, key and fill lights with key-light shadows, ambient "
        "from an environment photo of the --photos pool (a gradient sky with none); the same "
        "layouts as phong for the same seed",
    )
    add_lmo_dir_arg(ap, " (camera.json, models/, models_eval/)")
    a = ap.parse_args(argv)
    generate(
        a.out,
        a.split,
        a.frames,
        a.seed,
        a.workers,
        a.frames_per_scene,
        a.clutter,
        a.lmo_dir,
        a.photos,
        a.shading,
    )


if __name__ == "__main__":
    main()
