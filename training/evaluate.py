"""Evaluate the exported ONNX models on a held-out synthetic BOP split.

    python -m training.evaluate --data training/data/lmo_syn --split test [--frames 500]

Runs the detector (letterbox, decode, class-wise NMS), then each pose model on the crop of the
best detection of each annotated object (and, separately, on the ground-truth visible box to
separate pose errors from detection misses), solves the pose (weighted PnP-RANSAC for lmo-kp2d,
robust Kabsch for lmo-kp3d) and scores ADD(-S) < 10% of the diameter. Uses the service's
preprocessing and geometry when importable, its own numpy/OpenCV fallbacks otherwise.
Writes ``training/checkpoints/eval.json`` and prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from training import crops
from training.bop_io import Frame, load_split, read_depth_mm, read_rgb
from training.lmo import OBJ_IDS, OBJ_NAMES, models_info
from training.paths import CKPT_DIR

SYMMETRIC = {10, 11}
MIN_VISIB = 0.3


# ---- preprocessing: the service's when available ---------------------------------------------
def letterbox(rgb: np.ndarray, input_hw: tuple[int, int]) -> tuple[np.ndarray, float, float, float]:
    """(uint8 [h,w,3] input, scale, pad_x, pad_y)."""
    try:
        from service.pipeline.preprocess import letterbox_image

        out, lb = letterbox_image(rgb, input_hw)
        return out, lb.scale, lb.pad_x, lb.pad_y
    except ImportError:
        H, W = rgb.shape[:2]
        s = min(input_hw[0] / H, input_hw[1] / W)
        nw, nh = round(W * s), round(H * s)
        out = np.full((*input_hw, 3), 114, np.uint8)
        px, py = (input_hw[1] - nw) // 2, (input_hw[0] - nh) // 2
        out[py:py + nh, px:px + nw] = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
        return out, s, float(px), float(py)


def nms(boxes_xyxy: np.ndarray, scores: np.ndarray, iou: float) -> list[int]:
    order = np.argsort(-scores)
    keep: list[int] = []
    while len(order):
        i = order[0]
        keep.append(int(i))
        xx1 = np.maximum(boxes_xyxy[i, 0], boxes_xyxy[order[1:], 0])
        yy1 = np.maximum(boxes_xyxy[i, 1], boxes_xyxy[order[1:], 1])
        xx2 = np.minimum(boxes_xyxy[i, 2], boxes_xyxy[order[1:], 2])
        yy2 = np.minimum(boxes_xyxy[i, 3], boxes_xyxy[order[1:], 3])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        area = lambda b: (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])  # noqa: E731
        ious = inter / (area(boxes_xyxy[i]) + area(boxes_xyxy[order[1:]]) - inter + 1e-9)
        order = order[1:][ious < iou]
    return keep


def decode_yolov8(out: np.ndarray, score_thr: float, iou_thr: float
                  ) -> list[tuple[int, float, np.ndarray]]:
    """[4+C, A] raw head -> [(class index, score, box xyxy in input pixels)] after NMS."""
    cls_scores = out[4:]
    cls = cls_scores.argmax(0)
    score = cls_scores.max(0)
    sel = score >= score_thr
    cx, cy, w, h = out[:4, sel]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
    res = []
    for c in np.unique(cls[sel]):
        m = cls[sel] == c
        idx = np.flatnonzero(m)
        for k in nms(boxes[idx], score[sel][idx], iou_thr):
            res.append((int(c), float(score[sel][idx[k]]), boxes[idx[k]]))
    return res


def iou_xyxy(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def pose_inputs(rgb: np.ndarray, depth_mm: np.ndarray, K: np.ndarray, box_xyxy: np.ndarray,
                size: int, padding: float, num_points: int
                ) -> tuple[np.ndarray, tuple[float, float, float], np.ndarray | None,
                           np.ndarray | None]:
    """(image [3,S,S], window (x0,y0,side), points [N,3] m minus centroid, centroid [3] m)."""
    x1, y1, x2, y2 = box_xyxy
    win = crops.crop_window(np.array([x1, y1, x2 - x1, y2 - y1]), padding)
    try:
        from service.pipeline.preprocess import CropWindow, crop_and_resize

        crop = crop_and_resize(rgb, CropWindow(*win), size)
    except ImportError:
        crop = crops.crop_square(rgb, win, size)
    image = crops.normalise(crop)
    if not num_points:
        return image, win, None, None
    try:
        from service.geometry.backproject import backproject_depth, sample_points

        pts = backproject_depth(depth_mm.astype(np.float32), K, 1.0, box_xyxy=box_xyxy)
        if len(pts) == 0:
            return image, win, None, None
        pts = sample_points(pts, num_points, seed=0).astype(np.float32)
        c = pts.mean(0)
        return image, win, pts - c, c
    except ImportError:
        pts, c, v, _ = crops.box_points(depth_mm, K, np.array([x1, y1, x2 - x1, y2 - y1]),
                                        num_points)
        if len(v) == 0:
            return image, win, None, None
        return image, win, pts, c


# ---- solvers and metric: the service's when available ---------------------------------------
def solve_pnp(kp_mm: np.ndarray, uv: np.ndarray, conf: np.ndarray, K: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        from service.geometry.pnp import solve_pnp_ransac

        try:
            r = solve_pnp_ransac(kp_mm, uv, K, weights=np.maximum(conf, 1e-3),
                                 reprojection_px=8.0, iterations=100)
            return r.R_cam_from_obj, r.t_cam_from_obj_mm
        except Exception:  # noqa: BLE001 - a failed solve is a miss
            return None
    except ImportError:
        ok, rvec, tvec, _ = cv2.solvePnPRansac(kp_mm.astype(np.float64), uv.astype(np.float64),
                                               K, None, reprojectionError=8.0,
                                               iterationsCount=100, flags=cv2.SOLVEPNP_EPNP)
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(kp_mm.astype(np.float64), uv.astype(np.float64), K,
                                          None, rvec, tvec)
        return cv2.Rodrigues(rvec)[0], tvec.reshape(3)


def kabsch_w(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = w / w.sum()
    ms, md = (w[:, None] * src).sum(0), (w[:, None] * dst).sum(0)
    H = ((src - ms) * w[:, None]).T @ (dst - md)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, md - R @ ms


def solve_kabsch(kp_mm: np.ndarray, dst_mm: np.ndarray, conf: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        from service.geometry.rigid import fit_rigid_ransac

        try:
            r = fit_rigid_ransac(kp_mm, dst_mm, inlier_threshold=20.0, iterations=100,
                                 weights=np.maximum(conf, 1e-3))
            return r.R, r.t
        except Exception:  # noqa: BLE001 - a failed solve is a miss
            return None
    except ImportError:
        R, t = kabsch_w(kp_mm, dst_mm, np.maximum(conf, 1e-3))
        res = np.linalg.norm(kp_mm @ R.T + t - dst_mm, axis=1)
        keep = res < 20.0
        if keep.sum() >= 4 and not keep.all():
            R, t = kabsch_w(kp_mm[keep], dst_mm[keep], np.maximum(conf[keep], 1e-3))
        return R, t


class AddMetric:
    def __init__(self) -> None:
        from training.lmo import load_mesh

        self.pts = {}
        self.trees = {}
        for o in OBJ_IDS:
            p = load_mesh(o, sub="models_eval").pts_obj_mm.astype(np.float64)
            self.pts[o] = p[np.random.default_rng(o).choice(len(p), min(len(p), 2000), False)]
            self.trees[o] = cKDTree(self.pts[o])

    def __call__(self, o: int, R: np.ndarray, t: np.ndarray, Rg: np.ndarray,
                 tg: np.ndarray) -> float:
        p = self.pts[o]
        est, gt = p @ R.T + t, p @ Rg.T + tg
        if o in SYMMETRIC:
            d, _ = cKDTree(est).query(gt, k=1)
            return float(d.mean())
        return float(np.linalg.norm(est - gt, axis=1).mean())


# ---- the run ------------------------------------------------------------------------------
def load_session(path: Path, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def evaluate(store: Path, frames: list[Frame], threads: int = 2,
             score_thr: float = 0.3) -> dict:
    info = models_info()
    kp_all = {o: np.array(ob["keypoints_mm"]) for o, ob in (
        (ob["id"], ob) for ob in json.loads(
            (store / "objects/lmo/objects.json").read_text())["objects"])}
    mans = {n: json.loads((store / "models" / n / "manifest.json").read_text())
            for n in ("lmo-detector", "lmo-kp2d", "lmo-kp3d")
            if (store / "models" / n / "manifest.json").exists()}
    sess = {n: load_session(store / "models" / n / "1" / "model.onnx", threads) for n in mans}
    metric = AddMetric()
    det_hw = tuple(mans["lmo-detector"]["preprocess"]["input_size"])
    iou_thr = mans["lmo-detector"]["postprocess"]["iou_threshold"]
    rows = []
    det_stats = {"tp": 0, "fp": 0, "gt": 0}
    t0 = time.time()
    for fi, fr in enumerate(frames):
        rgb, depth = read_rgb(fr), read_depth_mm(fr)
        inp, s, px, py = letterbox(rgb, det_hw)
        out = sess["lmo-detector"].run(None, {"images": crops.normalise(inp)[None]})[0][0]
        dets = decode_yolov8(out, score_thr, iou_thr)
        dets = [(c, sc, (b - [px, py, px, py]) / s) for c, sc, b in dets]
        matched_det = set()
        for ins in fr.instances:
            x, y, w, h = ins.bbox_visib
            gt_box = np.array([x, y, x + w, y + h], np.float64)
            c = OBJ_IDS.index(ins.obj_id)
            cands = [(sc, j, b) for j, (cc, sc, b) in enumerate(dets) if cc == c]
            best = max(cands, key=lambda z: z[0]) if cands else None
            hit = best is not None and iou_xyxy(best[2], gt_box) >= 0.5
            if best is not None and hit:
                matched_det.add(best[1])
            row = {"frame": fi, "obj_id": ins.obj_id, "visib": ins.visib_fract,
                   "det_hit": bool(hit), "det_found": best is not None}
            if ins.visib_fract >= MIN_VISIB:
                det_stats["gt"] += 1
                det_stats["tp"] += int(hit)
            boxes = {"gt": gt_box, "det": best[2] if best is not None else None}
            diam = info[ins.obj_id]["diameter"]
            for pose_name in ("lmo-kp2d", "lmo-kp3d"):
                if pose_name not in mans:
                    continue
                pre = mans[pose_name]["preprocess"]
                for src, box in boxes.items():
                    key = f"{pose_name}/{src}"
                    if box is None:
                        row[key] = None
                        continue
                    image, win, pts, cen = pose_inputs(rgb, depth, fr.K, box,
                                                       pre["input_size"][0],
                                                       pre["crop_padding"], pre["num_points"])
                    if pre["num_points"] and pts is None:
                        row[key] = None
                        continue
                    feed = {"image": image[None]}
                    if pre["num_points"]:
                        feed["points"] = pts[None]
                    kp, conf = sess[pose_name].run(None, feed)
                    kp, conf = kp[0, c], conf[0, c]
                    if pose_name == "lmo-kp2d":
                        uv = kp * win[2] + np.array(win[:2])
                        pose = solve_pnp(kp_all[ins.obj_id], uv, conf, fr.K)
                    else:
                        pose = solve_kabsch(kp_all[ins.obj_id], (kp + cen) * 1000.0, conf)
                    if pose is None:
                        row[key] = None
                        continue
                    err = metric(ins.obj_id, pose[0], pose[1], ins.R_cam_from_obj,
                                 ins.t_cam_from_obj_mm)
                    row[key] = err / diam
            rows.append(row)
        det_stats["fp"] += len(dets) - len(matched_det)
        if fi % 50 == 0:
            print(f"[evaluate] {fi}/{len(frames)} frames ({time.time() - t0:.0f} s)",
                  file=sys.stderr, flush=True)
    return summarise(rows, det_stats, len(frames))


def summarise(rows: list[dict], det_stats: dict, n_frames: int) -> dict:
    out: dict = {"frames": n_frames, "min_visib": MIN_VISIB, "detector": {}, "pose": {}}
    tgt = [r for r in rows if r["visib"] >= MIN_VISIB]
    per = {}
    for o in OBJ_IDS:
        rs = [r for r in tgt if r["obj_id"] == o]
        per[OBJ_NAMES[o]] = {"n": len(rs), "recall": float(np.mean([r["det_hit"] for r in rs]))
                             if rs else None}
    out["detector"] = {"recall": det_stats["tp"] / max(det_stats["gt"], 1),
                       "false_positives_per_frame": det_stats["fp"] / max(n_frames, 1),
                       "per_object": per}
    for key in sorted({k for r in rows for k in r if "/" in k}):
        res = {}
        for o in OBJ_IDS:
            rs = [r for r in tgt if r["obj_id"] == o]
            ok = [r[key] is not None and r[key] < 0.1 for r in rs]
            res[OBJ_NAMES[o]] = float(np.mean(ok)) if ok else None
        vals = [v for v in res.values() if v is not None]
        res["mean"] = float(np.mean(vals)) if vals else None
        out["pose"][key] = res
    return out


def markdown(summary: dict) -> str:
    names = [OBJ_NAMES[o] for o in OBJ_IDS]
    lines = [f"Held-out synthetic split, {summary['frames']} frames; targets: instances with "
             f"visib_fract >= {summary['min_visib']}.", "",
             "| | " + " | ".join(names) + " | mean |", "|---" * (len(names) + 2) + "|"]
    d = summary["detector"]
    rec = [d["per_object"][n]["recall"] for n in names]
    lines.append("| detector recall (IoU >= 0.5) | " + " | ".join(
        f"{100 * v:.1f}" if v is not None else "-" for v in rec) + f" | {100 * d['recall']:.1f} |")
    lines.append("| instances | " + " | ".join(str(d["per_object"][n]["n"]) for n in names)
                 + f" | {sum(d['per_object'][n]['n'] for n in names)} |")
    for key, res in summary["pose"].items():
        model, src = key.split("/")
        label = f"{model} ADD(-S)<0.1d, {'detector boxes' if src == 'det' else 'GT boxes'}"
        lines.append(f"| {label} | " + " | ".join(
            f"{100 * res[n]:.1f}" if res[n] is not None else "-" for n in names)
            + f" | {100 * res['mean']:.1f} |")
    lines.append("")
    lines.append(f"Detector false positives per frame: {d['false_positives_per_frame']:.2f}.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Evaluate the bundled ONNX models")
    ap.add_argument("--data", default="training/data/lmo_syn")
    ap.add_argument("--split", default="test")
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--store", default="model_store")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=str(CKPT_DIR / "eval.json"))
    a = ap.parse_args(argv)
    frames = load_split(f"{a.data}/{a.split}")[: a.frames]
    t0 = time.time()
    summary = evaluate(Path(a.store), frames, a.threads)
    summary["wall_s"] = time.time() - t0
    summary["command"] = "python -m training.evaluate " + " ".join(argv or sys.argv[1:])
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(summary, indent=1))
    print(markdown(summary))


if __name__ == "__main__":
    main()
