"""Raw tensor rows beside a model's own jobs: one stacked call, per-row results, no shared fate."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping

import numpy as np
import pytest

from service.batching.tensors import TensorRow, WithTensorRows
from service.batching.worker import BatchWorker
from service.errors import InferenceError


class Doubling:
    """A session that doubles ``x``; records the batch size of each call."""

    def __init__(self, fail: bool = False) -> None:
        self.calls: list[int] = []
        self.fail = fail

    def run(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.calls.append(inputs["x"].shape[0])
        if self.fail:
            raise RuntimeError("the model broke")
        return {"y": inputs["x"] * 2.0, "n": np.arange(inputs["x"].shape[0])}


def pipeline_jobs(calls: list[list[str]]):
    def run(jobs: list[str]) -> list[str | Exception]:
        calls.append(list(jobs))
        return [j.upper() if j != "bad" else InferenceError("bad job") for j in jobs]

    return run


def row(v: float, shape: tuple[int, ...] = (2,)) -> TensorRow:
    return TensorRow({"x": np.full(shape, v, np.float32)})


def test_a_batch_without_rows_goes_to_the_model_untouched() -> None:
    calls: list[list[str]] = []
    session = Doubling()
    run = WithTensorRows(pipeline_jobs(calls), session, "m")
    assert run(["a", "b"]) == ["A", "B"]
    assert calls == [["a", "b"]] and session.calls == []


def test_rows_are_stacked_into_one_call_and_split_per_row() -> None:
    calls: list[list[str]] = []
    session = Doubling()
    run = WithTensorRows(pipeline_jobs(calls), session, "m")
    out = run([row(1.0), "a", row(3.0), "bad"])
    assert calls == [["a", "bad"]]
    assert session.calls == [2]  # both rows in one model call
    np.testing.assert_array_equal(out[0]["y"], [2.0, 2.0])
    np.testing.assert_array_equal(out[2]["y"], [6.0, 6.0])
    assert (out[0]["n"], out[2]["n"]) == (0, 1)
    assert out[1] == "A" and isinstance(out[3], InferenceError)


def test_rows_of_different_shapes_run_in_separate_calls() -> None:
    session = Doubling()
    run = WithTensorRows(pipeline_jobs([]), session, "m")
    out = run([row(1.0, (2,)), row(2.0, (3,)), row(3.0, (2,))])
    assert sorted(session.calls) == [1, 2]
    assert [o["y"].shape for o in out] == [(2,), (3,), (2,)]


def test_a_failing_row_call_fails_only_the_rows() -> None:
    run = WithTensorRows(pipeline_jobs([]), Doubling(fail=True), "m")
    out = run([row(1.0), "a"])
    assert isinstance(out[0], InferenceError) and "the model broke" in str(out[0])
    assert out[1] == "A"


def test_a_failing_model_call_fails_only_its_jobs() -> None:
    def broken(jobs: list[str]) -> list[str]:
        raise RuntimeError("pipeline call broke")

    out = WithTensorRows(broken, Doubling(), "m")(["a", row(1.0)])
    assert isinstance(out[0], InferenceError)
    np.testing.assert_array_equal(out[1]["y"], [2.0, 2.0])


def test_an_output_without_the_batch_axis_is_an_error_of_the_rows() -> None:
    class Scalar:
        def run(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
            return {"y": np.float32(1.0).reshape(())}

    out = WithTensorRows(pipeline_jobs([]), Scalar(), "m")([row(1.0)])
    assert isinstance(out[0], InferenceError) and "has shape []" in str(out[0])


@pytest.mark.parametrize("n_rows", [1, 3])
async def test_rows_and_jobs_share_the_workers_batches(n_rows: int) -> None:
    calls: list[list[str]] = []
    session = Doubling()
    worker = BatchWorker(
        "m",
        WithTensorRows(pipeline_jobs(calls), session, "m"),
        max_batch_size=8,
        max_delay_ms=50,
        queue_size=16,
    )
    await worker.start()
    try:
        deadline = time.monotonic() + 5.0
        incoming = worker.incoming()  # the job is on its way: the batch waits for it
        rows = asyncio.ensure_future(
            worker.submit_many([row(float(i)) for i in range(n_rows)], deadline=deadline)
        )
        await asyncio.sleep(0.005)
        job = await worker.submit("a", deadline=deadline, incoming=incoming)
        done = await rows
    finally:
        await worker.stop()
    assert job[0] == "A" and job[1].batch_size == n_rows + 1
    assert [t.batch_size for _, t in done] == [n_rows + 1] * n_rows
    assert calls == [["a"]] and session.calls == [n_rows]
