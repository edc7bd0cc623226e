"""A naive baseline for the performance report: FastAPI, one synchronous handler that runs the
pipeline per request at batch size 1 (no queues, no batching workers, no warm-up), the way a first
prototype is often written. It reuses the service's own stages (decode, letterbox, crops, solvers)
and calls the ONNX sessions directly, so only the serving strategy differs from the service.

    python benchmarks/naive_app.py --store model_store --port 8090

``DirectPipeline`` is also what ``litserve_app.py`` batches. Not part of the service.
"""

from __future__ import annotations

import argparse
import sys
import time
import uuid
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from fastapi import FastAPI, File, Form, UploadFile  # noqa: E402
from fastapi.responses import JSONResponse  # noqa: E402

from service.api.problems import problem_for  # noqa: E402
from service.errors import InferenceError, SextantError  # noqa: E402
from service.pipeline.models import DetectorBatch, PoseBatch  # noqa: E402
from service.pipeline.query import PoseOptions, build_query  # noqa: E402
from service.pipeline.runner import PoseEstimate, PoseQuery  # noqa: E402
from service.runtime import Runtime  # noqa: E402
from service.settings import Settings  # noqa: E402


class DirectPipeline:
    """The service's pipeline stages without its batching workers: sessions called directly."""

    def __init__(self, store: Path, pipeline: str | None = None, **settings: Any) -> None:
        self.settings = Settings.model_validate(
            {"store": store, "batching": {"warmup": False}, **settings}
        )
        self.runtime = Runtime(self.settings)  # loads the store; its workers are never started
        self.pipeline = self.runtime.pipeline(pipeline)
        self.detect = DetectorBatch(self.pipeline.detector)
        self.pose = PoseBatch(self.pipeline.pose_model)

    def decode(self, rgb: bytes, depth: bytes | None, camera: dict[str, Any]) -> PoseQuery:
        """Bytes as uploaded -> a query, through the service's own builder and checks."""
        return build_query(
            rgb,
            depth,
            camera,
            PoseOptions(),
            limits=self.settings.limits,
            pipeline=self.pipeline,
            arrived=time.monotonic(),
        ).query

    def estimate_one(self, q: PoseQuery) -> tuple[list[PoseEstimate], dict[str, float]]:
        """One image: detector at batch 1, then the pose model once per crop (batch 1)."""
        p = self.pipeline
        t0 = time.perf_counter()
        job = p.detector_job(q.rgb)
        det = self.detect([job])[0]
        if isinstance(det, Exception):
            raise det
        t1 = time.perf_counter()
        crops = p.crops(q, det)
        outputs = []
        for c in crops:
            out = self.pose([c.job])[0]
            if isinstance(out, Exception):
                raise out
            outputs.append(out)
        t2 = time.perf_counter()
        poses, solve_ms, _ = p.solve_all(crops, outputs, q)
        ms = {"detect": (t1 - t0) * 1e3, "pose": (t2 - t1) * 1e3, "solve": solve_ms}
        return poses, ms

    def estimate_batch(self, queries: list[PoseQuery]) -> list[list[PoseEstimate] | Exception]:
        """Several images: one detector call for all, one pose-model call for all their crops."""
        p = self.pipeline
        dets = self.detect([p.detector_job(q.rgb) for q in queries])
        crops = [
            p.crops(q, d) if not isinstance(d, Exception) else []
            for q, d in zip(queries, dets, strict=True)
        ]
        flat = [c.job for cs in crops for c in cs]
        outs: list[Any] = list(self.pose(flat)) if flat else []
        results: list[list[PoseEstimate] | Exception] = []
        at = 0
        for q, d, cs in zip(queries, dets, crops, strict=True):
            mine, at = outs[at : at + len(cs)], at + len(cs)
            bad = next((o for o in mine if isinstance(o, Exception)), None)
            if isinstance(d, Exception) or bad is not None:
                results.append(d if isinstance(d, Exception) else bad)  # type: ignore[arg-type]
                continue
            results.append(p.solve_all(cs, mine, q)[0])
        return results


def poses_json(poses: list[PoseEstimate]) -> list[dict[str, Any]]:
    return [
        {
            "object_id": p.object_id,
            "object_name": p.object_name,
            "confidence": round(p.confidence, 6),
            "bbox_xyxy": [round(v, 2) for v in p.bbox_xyxy],
            "rotation": np.asarray(p.R_cam_from_obj).tolist(),
            "translation_m": np.asarray(p.t_cam_from_obj_m).tolist(),
        }
        for p in poses
    ]


def create_naive_app(store: Path, pipeline: str | None = None) -> FastAPI:
    direct = DirectPipeline(store, pipeline)
    app = FastAPI(title="naive pose baseline")

    @app.post("/v1/pose")
    def estimate(  # a plain def: FastAPI runs it in its thread pool, one request per thread
        rgb: UploadFile = File(...),  # noqa: B008
        camera: str = Form(...),
        depth: UploadFile | None = File(None),  # noqa: B008
        pipeline: str | None = Form(None),
    ) -> JSONResponse:
        import json

        t0 = time.perf_counter()
        try:
            q = direct.decode(
                rgb.file.read(), depth.file.read() if depth else None, json.loads(camera)
            )
            t1 = time.perf_counter()
            poses, ms = direct.estimate_one(q)
        except SextantError as exc:
            return problem_for(exc)
        except Exception as exc:
            return problem_for(InferenceError(str(exc)))
        total = (time.perf_counter() - t0) * 1e3
        return JSONResponse(
            {
                "request_id": uuid.uuid4().hex,
                "poses": poses_json(poses),
                "timings_ms": {"decode": (t1 - t0) * 1e3, "queue_wait": 0.0, **ms, "total": total},
                "batch": {"detector": 1, "pose": [1] * len(poses)},
            }
        )

    @app.get("/readyz")
    def ready() -> dict[str, str]:
        return {"status": "ready"}

    return app


def baseline_parser(description: str, port: int) -> argparse.ArgumentParser:
    """The options of both baseline servers (this one and ``litserve_app.py``)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--store", type=Path, default=Path("model_store"))
    ap.add_argument("--pipeline", default=None)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=port)
    return ap


def main() -> None:
    import uvicorn

    args = baseline_parser(__doc__.splitlines()[0], port=8090).parse_args()
    app = create_naive_app(args.store, args.pipeline)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", access_log=False)


if __name__ == "__main__":
    main()
