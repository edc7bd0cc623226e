"""Training sets built from a BOP split: a memory-mapped cache, then torch Datasets for the
detector (letterboxed images + boxes), the 2D keypoint model and the RGB-D keypoint model.

The split is read with the service's BOP reader (``service.eval.bop_io``); pose-model crops are
the service's (``training.crops``)."""

from __future__ import annotations

import fcntl
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from service.eval.bop_io import BopDataset
from service.pipeline.preprocess import crop_and_resize, crop_window
from training.crops import box_points, normalise, xyxy_from_xywh
from training.lmo import KEYPOINT_SETS, OBJ_IDS, models_info

INST_DTYPE = np.dtype(
    [
        ("frame", "i4"),
        ("k", "i4"),
        ("cls", "i4"),
        ("R", "f8", (9,)),
        ("t_mm", "f8", (3,)),
        ("bbox_visib", "f4", (4,)),
        ("visib", "f4"),
        ("px_visib", "i4"),
    ]
)


def open_split(split_dir: str | Path) -> BopDataset:
    """A BOP split folder (DIR/<split>) as the service's reader sees it; its models are not read."""
    split_dir = Path(split_dir)
    models = split_dir.parent / "models_eval"
    return BopDataset(root=split_dir, split_dir=split_dir, models_dir=models)


def split_frames(ds: BopDataset) -> list[tuple[int, int]]:
    """(scene_id, im_id) of every frame, sorted."""
    return [(s, i) for s in ds.scene_ids for i in ds.image_ids(s)]


def read_rgb(path: Path) -> np.ndarray:
    """uint8 [H,W,3] RGB of an image file."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(path)
    return bgr[..., ::-1].copy()


def build_cache(split_dir: str | Path, cache_dir: str | Path) -> Path:
    """Decode a BOP split once into .npy arrays (rgb, depth_mm, inst label maps, K, instances).

    One process builds at a time (an exclusive ``flock`` on ``cache_dir/.lock``); the others
    wait and then find it done. Two trainings started side by side on one split used to write
    the same memory-mapped files at once, each truncating them under the other's mapping: the
    one that touched a page past the new end died of SIGBUS.
    """
    split_dir, cache_dir = Path(split_dir), Path(cache_dir)
    ds = open_split(split_dir)
    frames = split_frames(ds)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with open(cache_dir / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not _cache_complete(cache_dir, len(frames)):
            _write_cache(ds, frames, split_dir, cache_dir)
    return cache_dir


def _cache_complete(cache_dir: Path, frames: int) -> bool:
    done = cache_dir / "done.json"
    return done.exists() and json.loads(done.read_text()).get("frames") == frames


def _write_cache(
    ds: BopDataset, frames: list[tuple[int, int]], split_dir: Path, cache_dir: Path
) -> None:
    done = cache_dir / "done.json"
    done.unlink(missing_ok=True)  # a cache being rewritten is not complete until the end
    n = len(frames)
    rgb = np.lib.format.open_memmap(cache_dir / "rgb.npy", "w+", np.uint8, (n, 480, 640, 3))
    depth = np.lib.format.open_memmap(cache_dir / "depth.npy", "w+", np.uint16, (n, 480, 640))
    inst = np.lib.format.open_memmap(cache_dir / "inst.npy", "w+", np.uint8, (n, 480, 640))
    Ks = np.zeros((n, 3, 3), np.float64)
    rows = []
    t0 = time.time()
    for i, (scene_id, im_id) in enumerate(frames):
        rgb[i] = read_rgb(ds.rgb_path(scene_id, im_id))
        depth_mm = ds.depth_mm(scene_id, im_id)
        if depth_mm is None:
            raise FileNotFoundError(f"{ds.scene_dir(scene_id)}: no depth image {im_id}")
        depth[i] = np.round(depth_mm).astype(np.uint16)
        lab = np.zeros((480, 640), np.uint8)
        for k, ins in enumerate(ds.gt(scene_id, im_id)):
            mask_path = ds.mask_visib_path(scene_id, im_id, k)
            m = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE) > 127
            lab[m] = k + 1
            rows.append(
                (
                    i,
                    k,
                    OBJ_IDS.index(ins.obj_id),
                    ins.R_cam_from_obj.reshape(-1),
                    ins.t_cam_from_obj_mm,
                    np.array(ins.bbox_visib or (0, 0, 0, 0), np.float32),
                    ins.visib_fract,
                    ins.px_count_visib or 0,
                )
            )
        inst[i] = lab
        Ks[i] = ds.K(scene_id, im_id)
        if i % 500 == 0:
            print(f"[cache] {split_dir}: {i}/{n} ({time.time() - t0:.0f} s)", file=sys.stderr)
    np.save(cache_dir / "K.npy", Ks)
    np.save(cache_dir / "instances.npy", np.array(rows, INST_DTYPE))
    rgb.flush()
    depth.flush()
    inst.flush()
    done.write_text(json.dumps({"frames": n}))


class Cache:
    """Memory-mapped view of a cache directory."""

    def __init__(self, cache_dir: str | Path) -> None:
        d = Path(cache_dir)
        self.rgb = np.load(d / "rgb.npy", mmap_mode="r")
        self.depth = np.load(d / "depth.npy", mmap_mode="r")
        self.inst = np.load(d / "inst.npy", mmap_mode="r")
        self.K = np.load(d / "K.npy")
        self.instances = np.load(d / "instances.npy")


def letterbox_matrix(src_wh: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """2x3 affine (image -> network input) of a centred aspect-keeping letterbox."""
    W, H = src_wh
    h, w = dst_hw
    s = min(w / W, h / H)
    return np.array([[s, 0, (w - s * W) / 2], [0, s, (h - s * H) / 2]], np.float64)


def color_jitter(rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
    """Cheap per-sample brightness/contrast/channel jitter of uint8 RGB."""
    x = img.astype(np.float32)
    x = (x - 128) * rng.uniform(0.8, 1.2) + 128 + rng.uniform(-20, 20)
    x *= rng.uniform(0.9, 1.1, size=3)
    return np.clip(x, 0, 255).astype(np.uint8)


class DetectorSet(Dataset):
    """Letterboxed, randomly scaled/shifted images with their visible boxes (input pixels)."""

    def __init__(
        self,
        cache: Cache,
        input_hw: tuple[int, int],
        augment: bool,
        seed: int = 0,
        min_visib: float = 0.1,
        min_px: int = 30,
    ) -> None:
        self.c, self.hw, self.augment, self.seed = cache, input_hw, augment, seed
        ins = cache.instances
        keep = (ins["visib"] >= min_visib) & (ins["px_visib"] >= min_px)
        self.by_frame: dict[int, np.ndarray] = {}
        for row in ins[keep]:
            self.by_frame.setdefault(int(row["frame"]), []).append(row)
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.c.rgb)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        rng = np.random.default_rng([self.seed, self.epoch, i])
        M = letterbox_matrix((640, 480), self.hw)
        if self.augment:
            a = rng.uniform(0.75, 1.3)
            h, w = self.hw
            cx, cy = w / 2, h / 2
            A = np.array(
                [
                    [a, 0, (1 - a) * cx + rng.uniform(-0.15, 0.15) * w],
                    [0, a, (1 - a) * cy + rng.uniform(-0.15, 0.15) * h],
                    [0, 0, 1],
                ]
            )
            M = (A @ np.vstack([M, [0, 0, 1]]))[:2]
        img = cv2.warpAffine(
            np.asarray(self.c.rgb[i]),
            M,
            (self.hw[1], self.hw[0]),
            flags=cv2.INTER_LINEAR,
            borderValue=(114, 114, 114),
        )
        if self.augment:
            img = color_jitter(rng, img)
        boxes = []
        for row in self.by_frame.get(i, []):
            x, y, w, h = row["bbox_visib"]
            p = M @ np.array([[x, y, 1], [x + w, y + h, 1]]).T
            x0, y0 = np.clip(p[:, 0], 0, [self.hw[1], self.hw[0]])
            x1, y1 = np.clip(p[:, 1], 0, [self.hw[1], self.hw[0]])
            if x1 - x0 >= 4 and y1 - y0 >= 4:
                boxes.append([row["cls"], x0, y0, x1, y1])
        t = torch.tensor(boxes, dtype=torch.float32).reshape(-1, 5)
        return torch.from_numpy(normalise(img)), t


def collate_detector(batch: list) -> tuple[torch.Tensor, list[torch.Tensor]]:
    return torch.stack([b[0] for b in batch]), [b[1] for b in batch]


def jitter_box(rng: np.random.Generator, box_xyxy: np.ndarray, amount: float) -> np.ndarray:
    """Scale (each side) and shift a box (x1, y1, x2, y2) at random, as a detector might err."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    w, h = x2 - x1, y2 - y1
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    size = max(w, h)
    w2 = w * rng.uniform(1 - amount, 1 + amount)
    h2 = h * rng.uniform(1 - amount, 1 + amount)
    cx += rng.normal(0, amount * 0.5) * size
    cy += rng.normal(0, amount * 0.5) * size
    return np.array([cx - w2 / 2, cy - h2 / 2, cx + w2 / 2, cy + h2 / 2])


def nocs_targets(
    depth_mm: np.ndarray,
    on_object: np.ndarray,
    K: np.ndarray,
    R: np.ndarray,
    t_mm: np.ndarray,
    uu: np.ndarray,
    vv: np.ndarray,
    box: tuple[np.ndarray, float],
) -> tuple[np.ndarray, np.ndarray]:
    """NOCS targets [3, m, m] and their validity [m, m] at the cell pixels (uu, vv): each cell's
    depth point in the object frame, ``(x - c_box) / d + 0.5`` with ``box = (c_box, d)``;
    valid where the pixel is on the instance (``on_object`` [H, W] bool) with depth."""
    h, w = depth_mm.shape
    ui, vi = np.rint(uu).astype(np.int64), np.rint(vv).astype(np.int64)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    uc, vc = np.clip(ui, 0, w - 1), np.clip(vi, 0, h - 1)
    z = np.where(inside, depth_mm[vc, uc], 0).astype(np.float64)
    valid = inside & on_object[vc, uc] & (z > 0)
    cam = np.stack([(uu - K[0, 2]) * z / K[0, 0], (vv - K[1, 2]) * z / K[1, 1], z], axis=-1)
    obj = (cam - t_mm) @ R  # R^T (x - t), row-wise
    centre, diag = box
    nocs = ((obj - centre) / diag + 0.5).transpose(2, 0, 1)
    return np.where(valid, nocs, 0.0).astype(np.float32), valid.astype(np.float32)


class PoseSet(Dataset):
    """Crops (and depth points) of single instances with their keypoint targets.

    Returns dict: image [3,S,S], cls, kp2d [K,2] crop-normalised (and kp2d_sym: the keypoints
    under the object's symmetry, equal to kp2d for non-symmetric objects), with mask_size the
    visible mask of the crop [mask_size, mask_size] (float 0/1); with num_points also kp3d [K,3]
    metres minus the point centroid (and kp3d_sym), points [N,3], point_on_obj [N] (float 0/1);
    with ``nocs`` (and mask_size) also nocs [3,m,m] (and nocs_sym) and nocs_valid [m,m], the
    normalised object coordinates of each mask cell's depth point (:func:`nocs_targets`); with
    ``points_uv`` (and num_points) also points_uv [N,2], each point's pixel in the crop (the
    service's ``points_uv`` input), and kp_obj [K,3] the keypoints in the object frame, metres.
    ``keypoints``: the set of ``training.lmo.KEYPOINT_SETS`` (``box``: the 8 box corners and
    the centre, from the models_info of ``lmo_dir``; ``fps``: PVNet's surface keypoints).
    """

    def __init__(
        self,
        cache: Cache,
        size: int,
        padding: float,
        num_points: int,
        augment: bool,
        seed: int = 0,
        min_visib: float = 0.2,
        jitter: float = 0.15,
        mask_size: int = 0,
        lmo_dir: str | Path | None = None,
        nocs: bool = False,
        points_uv: bool = False,
        keypoints: str = "box",
    ) -> None:
        self.c, self.size, self.pad, self.n = cache, size, padding, num_points
        self.mask_size, self.nocs, self.points_uv = mask_size, nocs, points_uv
        self.augment, self.seed, self.jitter = augment, seed, jitter
        ins = cache.instances
        self.rows = ins[(ins["visib"] >= min_visib) & (ins["px_visib"] >= 100)]
        self.kp_mm = KEYPOINT_SETS[keypoints](lmo_dir).astype(np.float64)
        # each object's first discrete symmetry (identity when there is none): the losses take
        # the nearer of a target and its twin under it, so symmetric objects have one target
        info = models_info(lmo_dir)
        self.sym = [
            np.array(info[o]["symmetries_discrete"][0], np.float64).reshape(4, 4)
            if info[o].get("symmetries_discrete")
            else np.eye(4)
            for o in OBJ_IDS
        ]
        self.kp_sym_mm = np.stack(
            [kp @ S[:3, :3].T + S[:3, 3] for kp, S in zip(self.kp_mm, self.sym, strict=True)]
        )
        # NOCS boxes: (centre, diagonal) of each object's box, mm
        self.nocs_box = []
        for o in OBJ_IDS:
            lo = np.array([info[o][k] for k in ("min_x", "min_y", "min_z")], np.float64)
            size = np.array([info[o][k] for k in ("size_x", "size_y", "size_z")], np.float64)
            self.nocs_box.append((lo + size / 2, float(np.linalg.norm(size))))
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        row = self.rows[i]
        rng = np.random.default_rng([self.seed, self.epoch, i])
        f = int(row["frame"])
        box = xyxy_from_xywh(row["bbox_visib"])
        if self.augment:
            box = jitter_box(rng, box, self.jitter)
        win = crop_window(box, self.pad)
        rgb = np.asarray(self.c.rgb[f])
        crop = crop_and_resize(rgb, win, self.size)
        if self.augment:
            crop = color_jitter(rng, crop)
        K = self.c.K[f]
        R = row["R"].reshape(3, 3)
        out = {"image": torch.from_numpy(normalise(crop)), "cls": torch.tensor(int(row["cls"]))}
        kp_cam = {}
        for suffix, kps in (("", self.kp_mm), ("_sym", self.kp_sym_mm)):
            kp_cam_mm = kps[row["cls"]] @ R.T + row["t_mm"]
            uv = kp_cam_mm @ K.T
            uv = uv[:, :2] / uv[:, 2:3]
            kp2d = win.to_crop_norm(uv)
            out["kp2d" + suffix] = torch.from_numpy(kp2d.astype(np.float32))
            kp_cam[suffix] = kp_cam_mm
        if self.mask_size:
            on_obj = np.asarray(self.c.inst[f]) == row["k"] + 1
            lab = on_obj.astype(np.uint8) * 255
            m = crop_and_resize(lab[..., None].repeat(3, 2), win, self.mask_size)[..., 0]
            out["mask"] = torch.from_numpy((m > 127).astype(np.float32))
            if self.nocs:
                j = np.arange(self.mask_size)
                uu, vv = win.map_to_image_px(*np.meshgrid(j, j), self.mask_size, self.size)
                depth = np.asarray(self.c.depth[f])
                S = self.sym[row["cls"]]
                box = self.nocs_box[row["cls"]]
                for suffix, (Rs, ts) in (
                    ("", (R, row["t_mm"])),
                    ("_sym", (R @ S[:3, :3], R @ S[:3, 3] + row["t_mm"])),
                ):
                    nocs, valid = nocs_targets(depth, on_obj, K, Rs, ts, uu, vv, box)
                    out["nocs" + suffix] = torch.from_numpy(nocs)
                out["nocs_valid"] = torch.from_numpy(valid)
        if self.n > 0:
            depth = np.asarray(self.c.depth[f])
            pts, c, v, u = box_points(depth, K, box, self.n, rng if self.augment else None)
            on = np.zeros(self.n, np.float32)
            if len(v):
                on = (np.asarray(self.c.inst[f])[v, u] == row["k"] + 1).astype(np.float32)
            out["points"] = torch.from_numpy(pts)
            out["point_on_obj"] = torch.from_numpy(on)
            if self.points_uv:
                uv = np.zeros((self.n, 2), np.float32)
                if len(v):
                    uv = win.to_input_px(np.stack([u, v], 1), self.size)
                out["points_uv"] = torch.from_numpy(uv.astype(np.float32))
                out["kp_obj"] = torch.from_numpy(
                    (self.kp_mm[row["cls"]] / 1000.0).astype(np.float32)
                )
            for suffix, kp_cam_mm in kp_cam.items():
                out["kp3d" + suffix] = torch.from_numpy((kp_cam_mm / 1000.0 - c).astype(np.float32))
        return out
