"""benchmarks/profile_frame.py's folding of py-spy's collapsed stacks, without py-spy."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from benchmarks import profile_fold as fold
from benchmarks import profile_frame as pf
from benchmarks import profile_spy as spy

# what `py-spy record --format raw --idle [--native]` writes: one line per stack, root first,
# frames joined by ";", a space and the count. 100 samples of running threads, 130 waiting.
BOOT = ["Thread._bootstrap (threading.py:1002)"]
RUN = [
    *BOOT,
    "_worker (concurrent/futures/thread.py:83)",
    "_WorkItem.run (concurrent/futures/thread.py:58)",
]
SELECT = [
    *BOOT,
    "BaseEventLoop.run_forever (asyncio/base_events.py:607)",
    "BaseEventLoop._run_once (asyncio/base_events.py:1922)",
]
LOOP = [*SELECT, "Handle._run (asyncio/events.py:80)"]
MAIN = ["<module> (x.py:1)"]
STACKS: list[tuple[list[str], int]] = [
    (
        [
            *RUN,
            "WithTensorRows.__call__ (service/batching/tensors.py:73)",
            "OnnxSession.run (service/store/sessions.py:147)",
            "Session.run (onnxruntime/capi/onnxruntime_inference_collection.py:266)",
            "0x7f3a0001 (onnxruntime/capi/onnxruntime_pybind11_state.so)",
        ],
        50,
    ),
    (
        [
            *MAIN,
            "decode_frame (service/pipeline/query.py:195)",
            "decode_rgb (service/io/images.py:81)",
            "_imdecode (service/io/images.py:179)",
            "0x7f3a0002 (cv2/cv2.abi3.so)",
        ],
        20,
    ),
    (
        [
            *RUN,
            "PosePipeline.crops (service/pipeline/runner.py:170)",
            "crop_and_resize (service/pipeline/preprocess.py:95)",
        ],
        10,
    ),
    (
        [
            *RUN,
            "PosePipeline.solve_all (service/pipeline/runner.py:230)",
            "solve_pnp_ransac (service/geometry/pnp.py:300)",
            "_minimal_poses (service/geometry/pnp.py:110)",
        ],
        8,
    ),
    (LOOP, 5),
    (
        [
            *LOOP,
            "estimate_pose (service/api/routes.py:220)",
            "_pose_out (service/api/routes.py:190)",
            "BaseModel.__init__ (pydantic/main.py:212)",
        ],
        4,
    ),
    ([*LOOP, "HttpToolsProtocol.data_received (uvicorn/protocols/http/httptools_impl.py:100)"], 2),
    (
        [
            *LOOP,
            "ServerErrorMiddleware.__call__ (starlette/middleware/errors.py:150)",
            "PosePipeline.estimate (service/pipeline/runner.py:318)",
        ],
        1,
    ),
    # waiting: a pool thread between work items, epoll, Condition.wait, a lock taken natively
    ([*BOOT, "_worker (concurrent/futures/thread.py:81)"], 100),
    (
        [
            *SELECT,
            "EpollSelector.select (selectors.py:468)",
            "select_epoll_poll (selectmodule.c.h:841)",
            "epoll_wait (libc.so.6)",
        ],
        20,
    ),
    (
        [
            *MAIN,
            "Future.result (concurrent/futures/_base.py:451)",
            "Condition.wait (threading.py:327)",
        ],
        6,
    ),  # fmt: skip
    ([*RUN, "0x7f3a0003 (libc.so.6)", "PyThread_acquire_lock_timed (libpython3.11.so.1.0)"], 4),
]
COLLAPSED = (
    "\n".join(";".join(frames) + f" {n}" for frames, n in STACKS) + "\n\nthis line has no count\n"
)


def test_frames_are_parsed() -> None:
    f = fold.parse_frame("decode_rgb (service/io/images.py:81)")
    assert (f.func, f.where, f.python) == ("decode_rgb", "service/io/images.py", True)
    f = fold.parse_frame("0x7f3a0002 (cv2/cv2.abi3.so)")
    assert (f.func, f.where, f.python) == ("?", "cv2/cv2.abi3.so", False)
    f = fold.parse_frame("select_epoll_poll (selectmodule.c.h:841)")
    assert (f.func, f.where, f.python) == ("select_epoll_poll", "selectmodule.c.h", False)
    assert fold.parse_frame("<module> (<string>:5)").python
    assert fold.parse_frame("ABCMeta.__instancecheck__ (<frozen abc>)").python
    stacks = fold.parse_collapsed(COLLAPSED)
    assert len(stacks) == 12 and sum(n for _, n in stacks) == 230
    assert stacks[0][0][0].key == "Thread._bootstrap (threading.py)"


def test_waiting_threads_are_left_out() -> None:
    folded = fold.fold_text(COLLAPSED)
    # the pool thread between work items, epoll, Condition.wait, a lock taken natively
    assert folded.idle == 130
    assert folded.samples == 100
    everything = fold.fold_text(COLLAPSED, drop_idle=False)  # a --gil recording keeps them all
    assert everything.samples == 230 and everything.idle == 0


def test_buckets_self_and_inclusive_shares() -> None:
    folded = fold.fold_text(COLLAPSED)
    shares = {row["bucket"]: (row["self_pct"], row["incl_pct"]) for row in folded.bucket_table()}
    assert [row["bucket"] for row in folded.bucket_table()] == list(fold.BUCKETS)
    assert shares[fold.ONNX] == (50.0, 50.0)
    assert shares[fold.DECODE] == (20.0, 20.0)
    assert shares[fold.CROP] == (10.0, 10.0)
    assert shares[fold.GEOMETRY] == (8.0, 8.0)
    assert shares[fold.JSON] == (4.0, 4.0)
    # asyncio and HTTP frames count only where they are the innermost Python frame: the
    # pipeline code a coroutine runs under starlette is not the HTTP server's
    assert shares[fold.ASYNC] == (5.0, 5.0)
    assert shares[fold.HTTP] == (2.0, 2.0)
    assert shares[fold.OTHER] == (1.0, 1.0)
    assert sum(s for s, _ in shares.values()) == pytest.approx(100.0)


def test_inclusive_shares_can_overlap() -> None:
    text = (
        "a (service/pipeline/runner.py:1);solve_pnp_ransac (service/geometry/pnp.py:2);"
        "project (service/geometry/reprojection.py:3);dumps (json/__init__.py:4) 3\n"
        "a (service/pipeline/runner.py:1);solve_pnp_ransac (service/geometry/pnp.py:2) 1\n"
    )
    folded = fold.fold_text(text)
    shares = {row["bucket"]: (row["self_pct"], row["incl_pct"]) for row in folded.bucket_table()}
    assert shares[fold.JSON] == (75.0, 75.0)
    assert shares[fold.GEOMETRY] == (25.0, 100.0)


def test_functions_self_and_inclusive() -> None:
    folded = fold.fold_text(COLLAPSED)
    top = folded.top_functions(3)
    assert top[0] == {
        "function": "? (onnxruntime/capi/onnxruntime_pybind11_state.so)",
        "self_pct": 50.0,
        "incl_pct": 50.0,
        "bucket": fold.ONNX,
    }
    assert top[1]["function"] == "? (cv2/cv2.abi3.so)" and top[1]["bucket"] == fold.DECODE
    assert top[2]["function"] == "crop_and_resize (service/pipeline/preprocess.py)"
    # counted once per sample, whatever its depth: every running sample but the decode one
    assert folded.share(folded.func_incl, "Thread._bootstrap (threading.py)") == 80.0
    assert folded.share(folded.func_incl, "_imdecode (service/io/images.py)") == 20.0


def test_the_report_renders() -> None:
    folded = fold.fold_text(COLLAPSED)
    window = {
        "window_s": 15.0,
        "done": 30,
        "ok": 30,
        "errors": 0,
        "per_s": 2.0,
        "p50_ms": 40.0,
        "p99_ms": 60.0,
        "stage_medians_ms": {"decode": 2.5, "detect": 20.0},
        "stage_means_ms": {"decode": 3.0, "detect": 21.0},
    }
    gil = spy.gil_recording(COLLAPSED, 2.0, 100)  # 230 GIL samples over 200 ticks
    assert gil["held_pct"] == 115.0 and gil["by_bucket_pct"][fold.ONNX] == 25.0
    common = {
        "folded": folded,
        "ticks": 100,
        "wall_s": 1.0,
        "ticks_per_s": 100.0,
        "thread_samples": 100,
        "running_threads": 1.0,
        "idle_threads": 1.3,
        "profiled": window,
        "unprofiled": window,
        "pipeline": "lmo-rgb",
        "gil": gil,
    }
    r = {
        "command": "python benchmarks/profile_frame.py",
        "machine": {"cpu": "a CPU", "cores": 2, "python": "3.11"},
        "load_avg_start": [1.0, 1.0, 1.0],
        "load_avg_end": [2.0, 1.0, 1.0],
        "py_spy_version": "0.4.3",
        "rate": 200,
        "native": True,
        "seconds": 15,
        "gil_seconds": 5,
        "inprocess": pf._public({**common, "intra_op_threads": 2, "process_cpu_cores": 1.0}),
        "http": pf._public(
            {
                **common,
                "folded": fold.fold_text(COLLAPSED),
                "concurrency": 16,
                "server_cpu_cores": 1.5,
                "loadgen_cpu_cores": 0.3,
                "batch_from_responses": {"mean_detector_batch": 4.0, "mean_pose_batch": 9.0},
            }
        ),
    }
    md = pf.markdown(r)
    assert "| onnxruntime run | 50.0 | 50.0 | 25.0 | 50.0 | 50.0 | 25.0 |" in md
    assert "| decode | 2.50 (2.50) | 3.00 | 2.50 (2.50) | 3.00 |" in md
    assert "(b) HTTP c=16" in md and "**2.00 req/s**" in md
    assert md.count("## Top 15 functions by self time") == 2


def test_without_py_spy_it_says_how_to_get_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    monkeypatch.setattr(spy, "find_py_spy", lambda: None)
    assert pf.main(["--store", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "py-spy not found" in err and ".[bench]" in err


async def test_the_observed_transport_notes_pose_requests_and_passes_them_on() -> None:
    body = {"poses": [], "timings_ms": {"decode": 1.5}, "batch": {"detector": 3, "pose": [2, 1]}}

    def answer(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/metrics":
            return httpx.Response(200, text="# nothing\n")
        return httpx.Response(200, json=body)

    observed = pf.ObservedTransport(4)
    observed.inner = httpx.MockTransport(answer)
    async with httpx.AsyncClient(transport=observed, base_url="http://sextant.test") as client:
        assert (await client.post("/v1/pose", content=b"x")).json() == body
        assert (await client.get("/metrics")).status_code == 200
    (done,) = observed.done  # /metrics is not a pose request
    assert done.ok and done.timings == {"decode": 1.5} and done.end >= done.start
    assert observed.batch_means(0.0, done.end + 1) == {
        "mean_detector_batch": 3,
        "mean_pose_batch": 1.5,
    }


def test_recording_counts_ticks_not_py_spy_samples() -> None:
    rec = spy.recording(COLLAPSED, "Samples: 230 Errors: 0\n", seconds=1.0, rate=50, wall_s=2.0)
    assert rec["ticks"] == 50 and rec["ticks_per_s"] == 25.0 and rec["py_spy_samples"] == 230
    assert rec["running_threads"] == 2.0 and rec["idle_threads"] == 2.6
    assert not rec["py_spy_behind"]
