"""The same pipeline served with LitServe's batching, for the performance report.

LitServe (``pip install litserve``, in the ``[bench]`` extra) runs the HTTP server and one
inference worker process; it decodes each request, forms batches of up to ``--max-batch-size``
within ``--batch-timeout-ms``, and calls ``predict`` once per batch. Our ``predict`` makes one
detector call for the batch's images and one pose-model call for all their crops, reusing the
service's stages through ``DirectPipeline`` (see ``naive_app.py``).

    python benchmarks/litserve_app.py --store model_store --port 8091
"""

# no `from __future__ import annotations`: LitServe reads decode_request's annotation at runtime

import json
import sys
import time
import uuid
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import litserve as ls  # noqa: E402
from fastapi import HTTPException  # noqa: E402

from benchmarks.naive_app import DirectPipeline, baseline_parser, poses_json  # noqa: E402
from service.api.problems import status_for  # noqa: E402
from service.errors import SextantError  # noqa: E402


class PoseLitAPI(ls.LitAPI):
    def __init__(self, store: Path, pipeline: str | None, **kw: Any) -> None:
        super().__init__(api_path="/v1/pose", **kw)
        self.store = store
        self.pipeline_name = pipeline

    def setup(self, device: str) -> None:
        self.direct = DirectPipeline(self.store, self.pipeline_name)

    def decode_request(self, request):  # type: ignore[no-untyped-def]  # a form, as LitServe parsed it
        t0 = time.perf_counter()
        try:
            depth = request.get("depth")
            q = self.direct.decode(
                request["rgb"].file.read(),
                depth.file.read() if depth is not None else None,
                json.loads(request["camera"]),
            )
        except (SextantError, KeyError, ValueError) as exc:
            return exc
        return q, (time.perf_counter() - t0) * 1e3

    def batch(self, inputs: list[Any]) -> list[Any]:
        return list(inputs)

    def predict(self, batch: list[Any]) -> list[Any]:
        good = [i for i, x in enumerate(batch) if not isinstance(x, Exception)]
        t0 = time.perf_counter()
        results = self.direct.estimate_batch([batch[i][0] for i in good]) if good else []
        ms = (time.perf_counter() - t0) * 1e3
        out: list[Any] = list(batch)
        for i, r in zip(good, results, strict=True):
            out[i] = r if isinstance(r, Exception) else (r, batch[i][1], ms, len(good))
        return out

    def unbatch(self, output: list[Any]) -> list[Any]:
        return list(output)

    def encode_response(self, output: Any) -> dict[str, Any]:
        if isinstance(output, Exception):
            status = status_for(output)[0] if isinstance(output, SextantError) else 400
            raise HTTPException(status_code=status, detail=str(output))
        poses, decode_ms, batch_ms, size = output
        return {
            "request_id": uuid.uuid4().hex,
            "poses": poses_json(poses),
            "timings_ms": {"decode": decode_ms, "model_and_solve_batch": batch_ms},
            "batch": {"detector": size, "pose": []},
        }


def main() -> None:
    ap = baseline_parser(__doc__.splitlines()[0], port=8091)
    ap.add_argument("--max-batch-size", type=int, default=8)
    ap.add_argument("--batch-timeout-ms", type=float, default=2.0)
    args = ap.parse_args()
    api = PoseLitAPI(
        args.store.resolve(),
        args.pipeline,
        max_batch_size=args.max_batch_size,
        batch_timeout=args.batch_timeout_ms / 1000.0,
    )
    server = ls.LitServer(api, accelerator="cpu", workers_per_device=1, timeout=60)
    server.run(
        host=args.host,
        port=args.port,
        num_api_servers=1,
        generate_client_file=False,
        log_level="warning",
    )


if __name__ == "__main__":
    main()
