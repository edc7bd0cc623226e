"""Load-test the pose API with Locust, for those who prefer it to ``sextant bench``.

Locust is not a dependency of the project: ``pip install locust``. Then, against a server you run:

    SEXTANT_BENCH_INPUTS=examples locust -f benchmarks/locustfile.py \\
        --host http://127.0.0.1:8080 --users 16 --spawn-rate 16 --run-time 60s --headless

Environment: ``SEXTANT_BENCH_INPUTS`` (folder in the examples/ layout, default ``examples``),
``SEXTANT_BENCH_PIPELINE`` (pipeline name, default the server's), ``SEXTANT_BENCH_DEPTH``
(``1`` to require depth, ``0`` to never send it; unset sends it where there is one),
``SEXTANT_API_KEY`` (sent as a Bearer token). Request bodies are encoded once at start-up.

Besides ``POST /v1/pose``, each response's server-side stages are reported as extra Locust
entries of type ``server`` (``queue_wait``, ``model`` = detect + pose, ``solve``, ``total``), so
the web UI shows where the time goes. Locust's own per-user CPU cost is higher than that of
``sextant bench``; on a small machine the client may saturate before the server.
"""

from __future__ import annotations

import itertools
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from locust import HttpUser, between, events, task  # noqa: E402

from service.bench.inputs import load_inputs  # noqa: E402

_depth_env = os.environ.get("SEXTANT_BENCH_DEPTH")
REQUESTS = load_inputs(
    Path(os.environ.get("SEXTANT_BENCH_INPUTS", "examples")),
    pipeline=os.environ.get("SEXTANT_BENCH_PIPELINE") or None,
    with_depth=None if _depth_env is None else _depth_env == "1",
)
_API_KEY = os.environ.get("SEXTANT_API_KEY")


class PoseUser(HttpUser):
    """One closed-loop client: posts the next frame as soon as the previous answer arrives."""

    wait_time = between(0, 0)

    def on_start(self) -> None:
        self.frames = itertools.cycle(REQUESTS)
        if _API_KEY:
            self.client.headers["Authorization"] = f"Bearer {_API_KEY}"

    @task
    def estimate(self) -> None:
        req = next(self.frames)
        with self.client.post(
            "/v1/pose",
            data=req.body,
            headers={"Content-Type": req.content_type},
            name="/v1/pose",
            catch_response=True,
        ) as response:
            if response.status_code != 200:
                response.failure(f"{response.status_code}: {response.text[:200]}")
                return
            try:
                timings = response.json().get("timings_ms") or {}
            except ValueError:
                response.failure("the body is not JSON")
                return
            response.success()
        stages = {
            "queue_wait": timings.get("queue_wait"),
            "model": (timings.get("detect") or 0.0) + (timings.get("pose") or 0.0),
            "solve": timings.get("solve"),
            "total": timings.get("total"),
        }
        for name, ms in stages.items():
            if ms is not None:
                events.request.fire(
                    request_type="server",
                    name=name,
                    response_time=float(ms),
                    response_length=0,
                    exception=None,
                    context={},
                )
