"""Write the model store's object set, pipelines and model manifests (docs/model-contracts.md).

    python -m training.build_store [--store model_store] [--lmo-dir DIR]

The object set comes from the LM-O data (models_info.json, models_eval meshes); each model
manifest is written from its exported ONNX graph (input/output names and fixed dims) and its
training config, so the two cannot drift apart. Models not exported yet are skipped.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from service.geometry.transforms import box_keypoints_mm
from training.crops import NORMALISATION
from training.lmo import (
    KEYPOINT_SETS,
    OBJ_IDS,
    OBJ_NAMES,
    add_lmo_dir_arg,
    load_mesh,
    models_info,
    symmetries,
)
from training.paths import record_path

SCALE = NORMALISATION.scale
MEAN = list(NORMALISATION.mean)
STD = list(NORMALISATION.std)
SOLVER = {
    "pnp_reprojection_px": 8.0,
    "ransac_iterations": 100,
    "kabsch_inlier_mm": 20.0,
    "voting_hypotheses": 128,
    "voting_cosine": 0.99,
    "densepose_mode": "best",
    "icp_max_distance_mm": 20.0,
    "min_mask_pixels": 20,
}
N_SURFACE_POINTS = 2000
# pipelines named after their pose model, written when it has been exported (lmo-kp3d's once
# lmo-rgbd has moved to lmo-nocs)
TRAINED_LATER = {
    "lmo-pvnet": "LM-O objects from RGB, PVNet-style: detector + mask and unit vectors to the "
    "model's keypoints, RANSAC voting + uncertainty-aware PnP",
    "lmo-kp3d": "LM-O objects from RGB-D: detector + 3D box keypoints voted from depth points "
    "+ Kabsch (lmo-rgbd's model before lmo-nocs)",
    "lmo-dense": "LM-O objects from RGB-D, DenseFusion-style: detector + a pose per depth point "
    "from colour and geometry features, the most confident kept, refined by ICP on the depth",
}
# pipelines that refine with ICP unless the request says refine=none (on the domain-shift split,
# 150 frames: lmo-dense 61.2 -> 76.7% ADD(-S) with ICP; python -m training.evaluate)
REFINE_ICP = {"lmo-dense"}
POSE_KINDS = {
    "lmo-kp2d": "keypoints2d",
    "lmo-kp3d": "keypoints3d",
    "lmo-pvnet": "vectorfield",
    "lmo-nocs": "nocs",
    "lmo-dense": "densepose",
}


def write_object_set(store: Path, lmo_dir: str | Path | None = None) -> Path:
    """objects/lmo/objects.json + points/obj_XXXXXX.npy (float32 [P,3] mm, models_eval sample).

    ``lmo_dir``: the LM-O data folder (see ``training.lmo``)."""
    root = store / "objects" / "lmo"
    (root / "points").mkdir(parents=True, exist_ok=True)
    info = models_info(lmo_dir)
    objects = []
    for o in OBJ_IDS:
        inf = info[o]
        pts = load_mesh(o, lmo_dir, sub="models_eval").vertices_mm
        rng = np.random.default_rng(o)
        if len(pts) > N_SURFACE_POINTS:
            pts = pts[np.sort(rng.choice(len(pts), N_SURFACE_POINTS, replace=False))]
        rel = f"points/obj_{o:06d}.npy"
        np.save(root / rel, pts.astype(np.float32))
        disc, cont = symmetries(inf)
        objects.append(
            {
                "id": o,
                "name": OBJ_NAMES[o],
                "diameter_mm": inf["diameter"],
                "box_mm": {
                    k: inf[k] for k in ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")
                },
                "keypoints_mm": [[round(float(v), 4) for v in p] for p in box_keypoints_mm(inf)],
                "symmetries_discrete": disc,
                "symmetries_continuous": cont,
                "points": rel,
                "max_instances": 1,  # LM-O: one instance of each object per image
            }
        )
    path = root / "objects.json"
    path.write_text(json.dumps({"name": "lmo", "objects": objects}, indent=1) + "\n")
    return path


def _pipeline(
    name: str,
    description: str,
    pose_model: str,
    *,
    default: bool = False,
    refine: str | None = None,
    solver: dict[str, Any] = SOLVER,
) -> dict[str, Any]:
    """One LM-O pipeline manifest behind the bundled detector; ``refine`` None leaves the key
    out (the manifest's default, none)."""
    p: dict[str, Any] = {
        "name": name,
        "version": "1",
        "default": default,
        "description": description,
        "detector": "lmo-detector",
        "pose_model": pose_model,
        "object_set": "lmo",
    }
    if refine is not None:
        p["refine"] = refine
    return p | {"solver": solver}


def write_pipelines(store: Path) -> None:
    """lmo-rgb (the default) and lmo-rgbd (RGB-D: lmo-nocs refined by ICP once exported, the
    better of the RGB-D models on the test splits, else lmo-kp3d), then a pipeline named after
    each other exported pose model."""
    root = store / "pipelines"
    root.mkdir(parents=True, exist_ok=True)
    nocs = (store / "models" / "lmo-nocs").is_dir()
    pipes = [
        _pipeline(
            "lmo-rgb",
            "LM-O objects from RGB: detector + 2D box keypoints + PnP",
            "lmo-kp2d",
            default=True,
        ),
        _pipeline(
            "lmo-rgbd",
            "LM-O objects from RGB-D: detector + normalised object coordinates per cell (NOCS), "
            "Umeyama with scale onto the depth points (pose and size)"
            if nocs
            else "LM-O objects from RGB-D: detector + 3D box keypoints voted from depth points "
            "+ Kabsch",
            "lmo-nocs" if nocs else "lmo-kp3d",
            # ICP on the depth by default: 72.5 -> 79.7% ADD(-S) with lmo-nocs on 40 frames of
            # the domain-shift split (python -m training.evaluate --pipeline lmo-rgbd
            # --pipeline lmo-rgbd+none)
            refine="icp" if nocs else "none",
        ),
    ]
    if nocs:
        pipes.append(
            _pipeline(
                "lmo-rgb-nocs",
                "LM-O objects from RGB, dense correspondences: detector + normalised object "
                "coordinates per cell (lmo-nocs) mapped onto the object's box + PnP-RANSAC; "
                "depth is not used",
                "lmo-nocs",
                solver=SOLVER | {"nocs_solver": "pnp"},
            )
        )
    for name, description in TRAINED_LATER.items():  # once their models are exported
        if (store / "models" / name).is_dir() and (name != "lmo-kp3d" or nocs):
            refine = "icp" if name in REFINE_ICP else "none"
            pipes.append(_pipeline(name, description, name, refine=refine))
    for p in pipes:
        (root / f"{p['name']}.json").write_text(json.dumps(p, indent=1) + "\n")


def _graph_io(onnx_path: Path) -> tuple[list[dict], list[dict]]:
    import onnx

    g = onnx.load(str(onnx_path)).graph
    names = {i.name for i in g.initializer}

    def io(vals: list) -> list[dict]:
        out = []
        for v in vals:
            if v.name in names:
                continue
            dims = [
                d.dim_value if d.HasField("dim_value") else -1 for d in v.type.tensor_type.shape.dim
            ]
            dims[0] = -1
            out.append({"name": v.name, "shape": dims, "dtype": "float32"})
        return out

    return io(g.input), io(g.output)


def _preprocess(h: int, w: int, **extra: Any) -> dict[str, Any]:
    """A manifest's ``preprocess``: RGB scaled to 0..1, ImageNet mean/std, and ``extra``."""
    return {
        "input_size": [h, w],
        "channel_order": "rgb",
        "scale": SCALE,
        "mean": MEAN,
        "std": STD,
        **extra,
    }


def write_manifest(store: Path, name: str, lmo_dir: str | Path | None = None) -> Path | None:
    """models/<name>/manifest.json from the exported graph and its export record; a model
    trained to other keypoints than the box's (the record's ``keypoints``) gets them as its
    ``keypoints_mm``."""
    rec_path = record_path(f"{name}.export.json")
    onnx_path = store / "models" / name / "1" / "model.onnx"
    if rec_path is None or not onnx_path.exists():
        return None
    rec = json.loads(rec_path.read_text())
    inputs, outputs = _graph_io(onnx_path)
    # queues count items: images for the detector, crops (up to max_detections per image) for
    # the pose models, so a pose queue must hold many images' worth
    queue = 256 if name == "lmo-detector" else 2048
    batching = {"max_batch_size": 32, "max_delay_ms": 2.0, "queue_size": queue}
    man: dict = {
        "name": name,
        "version": 1,
        "inputs": inputs,
        "outputs": outputs,
        "classes": list(OBJ_IDS),
        "batching": batching,
    }
    if name == "lmo-detector":
        h, w = rec["input_hw"]
        man.update(role="detector", kind="yolov8")
        man["preprocess"] = _preprocess(h, w)
        # 0.2: on validation frames (test_dense 150-249) 0.3 -> 0.2 raised the recall 87.2 ->
        # 88.5% and lmo-rgbd's ADD(-S) 76.9 -> 77.4, at 0.56 -> 1.12 false boxes per image (the
        # object set's instance cap bounds them); 0.15 added false boxes only
        man["postprocess"] = {"score_threshold": 0.2, "iou_threshold": 0.5, "max_detections": 100}
    else:
        s = rec["size"]
        man.update(role="pose", kind=POSE_KINDS[name])
        man["preprocess"] = _preprocess(
            s, s, crop_padding=rec["padding"], num_points=rec["num_points"]
        )
        keypoints = rec.get("keypoints", "box")
        if keypoints != "box":
            kps = KEYPOINT_SETS[keypoints](lmo_dir)
            man["keypoints_mm"] = {
                str(o): [[round(float(v), 4) for v in p] for p in kp]
                for o, kp in zip(OBJ_IDS, kps, strict=True)
            }
    order = [
        "name",
        "role",
        "kind",
        "version",
        "inputs",
        "outputs",
        "preprocess",
        "classes",
        "batching",
        "postprocess",
        "keypoints_mm",
    ]
    man = {k: man[k] for k in order if k in man}
    path = store / "models" / name / "manifest.json"
    path.write_text(json.dumps(man, indent=1) + "\n")
    return path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Write the model store's object set and manifests")
    ap.add_argument("--store", default="model_store")
    add_lmo_dir_arg(ap)
    a = ap.parse_args(argv)
    store = Path(a.store)
    print(write_object_set(store, a.lmo_dir))
    write_pipelines(store)
    for name in ("lmo-detector", *POSE_KINDS):
        print(name, write_manifest(store, name, a.lmo_dir))


if __name__ == "__main__":
    main()
