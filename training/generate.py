"""Synthetic RGB-D frames of the eight LM-O objects in BOP format.

    python -m training.generate --out DIR --split train --frames N --seed S [--workers W]

Each frame f is generated from its own random stream ``default_rng([seed, f])`` so the output
is deterministic by seed whatever the number of workers. Frames are grouped into scenes of
``--frames-per-scene`` images (each frame is a new random layout; the scene folder is only a
BOP container).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from training import scene as sc
from training.bop_io import bbox_of, write_json
from training.lmo import OBJ_IDS, camera_K, load_camera, load_mesh, models_info
from training.render import Draw, Light, Renderer
from training.sensor import kinect_depth, rgb_artefacts
from training.textures import random_background, random_texture

WIDTH, HEIGHT = 640, 480
N_DISTRACTOR_MESHES = 12
# clutter profiles: (table spread radius range m, disc packing factor, floating occluder prob.)
CLUTTER = {"sparse": ((0.15, 0.35), 0.8, 0.15), "dense": ((0.1, 0.3), 0.6, 0.3)}


class FrameGenerator:
    """Owns one GL context with the LM-O meshes, a table and distractor primitives."""

    def __init__(self, clutter: str = "dense") -> None:
        if clutter not in CLUTTER:
            raise ValueError(f"clutter must be one of {sorted(CLUTTER)}, got {clutter!r}")
        self.spread_range, self.packing, self.p_float = CLUTTER[clutter]
        cam = load_camera()
        self.K = camera_K(cam)
        self.r = Renderer(WIDTH, HEIGHT, self.K)
        self.pts_obj_m: dict[int, np.ndarray] = {}
        info = models_info()
        self.radius_m = {o: info[o]["diameter"] / 2000.0 for o in OBJ_IDS}
        for o in OBJ_IDS:
            m = load_mesh(o)
            self.r.add_mesh(f"obj{o}", m.pts_obj_mm, m.faces, m.normals, m.colors)
            self.pts_obj_m[o] = m.pts_obj_mm[:: max(1, len(m.pts_obj_mm) // 2000)] / 1000.0
        # table: a 4 m square, uv repeating every 0.4-ish m
        half = 2.0
        pts = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
        uvs = (pts[:, :2] + half) * 2.5
        self.r.add_mesh("table", pts * 1000, np.array([[0, 1, 2], [0, 2, 3]]),
                        np.tile([0, 0, 1.0], (4, 1)), np.ones((4, 3)), uvs)
        # distractor primitives of unit-ish size (scaled per draw via Draw.scale = 1)
        drng = np.random.default_rng(12345)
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
        self.r.add_texture("table", random_texture(rng))
        draws: list[Draw] = [Draw("table", cam.R_cam_from_world, cam.t_cam_from_world_m, 0,
                                  color_gain=tuple(rng.uniform(0.7, 1.2, size=3)),
                                  texture_key="table")]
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
            gain = rng.uniform(0.8, 1.2, size=3) * rng.uniform(0.75, 1.25)
            draws.append(Draw(f"obj{o}", R_c, t_c, len(gts) + 1, color_gain=tuple(gain),
                              color_offset=tuple(rng.uniform(-0.04, 0.04, size=3))))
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
            draws.append(Draw(key, cam.R_cam_from_world @ R_w,
                              cam.R_cam_from_world @ t_w + cam.t_cam_from_world_m, 100 + j,
                              color_gain=col, scale=1.0))
        light_dir_world = np.array([*rng.normal(0, 0.6, size=2), -1.0])
        light = Light(direction_cam=cam.R_cam_from_world @ light_dir_world,
                      color=tuple(rng.uniform(0.85, 1.0, size=3) * rng.uniform(0.7, 1.4)),
                      ambient=rng.uniform(0.15, 0.6), specular=rng.uniform(0.0, 0.6),
                      shininess=rng.uniform(4, 64))
        rgb, depth_m, inst = self.r.render(draws, light)
        bg = random_background(rng, WIDTH, HEIGHT)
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
            objs.append({"obj_id": o, "R": R_c, "t_mm": t_c * 1000.0, "mask_full": full,
                         "mask_visib": visib})
        return {"rgb": rgb, "depth_mm": depth_mm, "objects": objs}


def _scene_worker(args: tuple[str, str, int, int, int, int, str]) -> int:
    out, split, seed, scene_id, first, count, clutter = args
    os.environ.setdefault("LP_NUM_THREADS", "1")
    gen = _WORKER.get(clutter)
    if gen is None:
        gen = _WORKER[clutter] = FrameGenerator(clutter)
    sdir = Path(out) / split / f"{scene_id:06d}"
    for sub in ("rgb", "depth", "mask_visib"):
        (sdir / sub).mkdir(parents=True, exist_ok=True)
    cams, gts, infos = {}, {}, {}
    K = gen.K
    for im_id in range(count):
        f = first + im_id
        rng = np.random.default_rng([seed, f])
        fr = gen.make(rng)
        quality = int(rng.integers(60, 96))
        cv2.imwrite(str(sdir / "rgb" / f"{im_id:06d}.jpg"), fr["rgb"][..., ::-1],
                    [cv2.IMWRITE_JPEG_QUALITY, quality])
        cv2.imwrite(str(sdir / "depth" / f"{im_id:06d}.png"), fr["depth_mm"])
        valid = fr["depth_mm"] > 0
        cams[str(im_id)] = {"cam_K": K.reshape(-1).tolist(), "depth_scale": 1.0}
        gts[str(im_id)], infos[str(im_id)] = [], []
        for k, ob in enumerate(fr["objects"]):
            cv2.imwrite(str(sdir / "mask_visib" / f"{im_id:06d}_{k:06d}.png"),
                        ob["mask_visib"].astype(np.uint8) * 255)
            n_all = int(ob["mask_full"].sum())
            n_vis = int(ob["mask_visib"].sum())
            gts[str(im_id)].append({"cam_R_m2c": ob["R"].reshape(-1).tolist(),
                                    "cam_t_m2c": ob["t_mm"].tolist(), "obj_id": ob["obj_id"]})
            infos[str(im_id)].append({
                "bbox_obj": list(bbox_of(ob["mask_full"])),
                "bbox_visib": list(bbox_of(ob["mask_visib"])),
                "px_count_all": n_all, "px_count_visib": n_vis,
                "px_count_valid": int((ob["mask_visib"] & valid).sum()),
                "visib_fract": float(n_vis / n_all) if n_all else 0.0})
    write_json(sdir / "scene_camera.json", cams)
    write_json(sdir / "scene_gt.json", gts)
    write_json(sdir / "scene_gt_info.json", infos)
    return count


_WORKER: dict[str, FrameGenerator] = {}


def generate(out: str | Path, split: str, frames: int, seed: int, workers: int = 1,
             frames_per_scene: int = 100, clutter: str = "dense") -> None:
    """Write ``frames`` frames to ``out/split`` (BOP layout), printing progress to stderr."""
    if clutter not in CLUTTER:
        raise ValueError(f"clutter must be one of {sorted(CLUTTER)}, got {clutter!r}")
    jobs = []
    for s, first in enumerate(range(0, frames, frames_per_scene)):
        jobs.append((str(out), split, seed, s, first, min(frames_per_scene, frames - first),
                     clutter))
    t0 = time.time()
    done = 0
    if workers <= 1:
        results = map(_scene_worker, jobs)
    else:
        pool = mp.get_context("spawn").Pool(workers)
        results = pool.imap_unordered(_scene_worker, jobs)
    for n in results:
        done += n
        rate = done / (time.time() - t0)
        print(f"[generate] {split}: {done}/{frames} frames ({rate:.1f} frames/s)",
              file=sys.stderr, flush=True)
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
    ap.add_argument("--clutter", choices=sorted(CLUTTER), default="dense",
                    help="dense: touching, mutually occluding objects (LM-O-like); sparse: "
                         "objects mostly apart")
    a = ap.parse_args(argv)
    generate(a.out, a.split, a.frames, a.seed, a.workers, a.frames_per_scene, a.clutter)


if __name__ == "__main__":
    main()
