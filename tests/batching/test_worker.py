"""The batching worker: batching, per-item failure, deadlines, overload, hangs, cancellation."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass

import pytest

from service.batching.worker import BatchWorker
from service.errors import DeadlineExceeded, InferenceError, Overloaded


def far() -> float:
    return time.monotonic() + 10.0


def doubling(calls: list[list[int]]):
    def run(batch: list[int]) -> list[int | Exception]:
        calls.append(list(batch))
        return [x * 2 if x >= 0 else ValueError(f"bad item {x}") for x in batch]

    return run


@asynccontextmanager
async def started(worker: BatchWorker) -> AsyncIterator[BatchWorker]:
    """The worker, started; stopped when the block ends."""
    await worker.start()
    try:
        yield worker
    finally:
        await worker.stop()


def gated(gate: threading.Event, ran: list[list[int]]) -> Callable[[list[int]], list[int]]:
    """A model that records each batch (from any thread), then blocks until the gate opens (at
    most 5 s) and returns the batch."""
    lock = threading.Lock()

    def run(batch: list[int]) -> list[int]:
        with lock:
            ran.append(list(batch))
        gate.wait(5)
        return batch

    return run


@dataclass
class Busy:
    worker: BatchWorker
    gate: threading.Event  # set: the model returns
    ran: list[list[int]]  # the batches the model was called with
    first: asyncio.Future  # item 0, which the model holds until the gate opens


@asynccontextmanager
async def busy_worker(queue_size: int) -> AsyncIterator[Busy]:
    """A worker of one-item batches whose model records each batch, then blocks until the gate
    opens (at most 5 s), already busy with item 0; the gate opens and the worker stops after."""
    gate = threading.Event()
    ran: list[list[int]] = []
    worker = BatchWorker(
        "m", gated(gate, ran), max_batch_size=1, max_delay_ms=0, queue_size=queue_size
    )
    async with started(worker) as w:
        try:
            first = asyncio.ensure_future(w.submit(0, deadline=far()))
            await asyncio.sleep(0.05)  # the worker took item 0 and is blocked on it
            yield Busy(w, gate, ran, first)
        finally:
            gate.set()


async def test_concurrent_items_share_one_call_up_to_max_batch_size() -> None:
    calls: list[list[int]] = []
    async with started(
        BatchWorker("m", doubling(calls), max_batch_size=4, max_delay_ms=50, queue_size=64)
    ) as w:
        results = await asyncio.gather(*(w.submit(i, deadline=far()) for i in range(10)))
    assert [r for r, _ in results] == [2 * i for i in range(10)]
    assert all(len(c) <= 4 for c in calls)
    assert sum(len(c) for c in calls) == 10
    assert len(calls) == 3  # 4 + 4 + 2
    assert {t.batch_size for _, t in results} == {4, 2}


async def test_a_lone_item_waits_at_most_max_delay() -> None:
    calls: list[list[int]] = []
    async with started(
        BatchWorker("m", doubling(calls), max_batch_size=8, max_delay_ms=5, queue_size=8)
    ) as w:
        (r, timing) = await w.submit(3, deadline=far())
    assert r == 6 and timing.batch_size == 1 and calls == [[3]]


async def test_a_bad_item_fails_alone() -> None:
    calls: list[list[int]] = []
    async with started(
        BatchWorker("m", doubling(calls), max_batch_size=8, max_delay_ms=20, queue_size=8)
    ) as w:
        results = await asyncio.gather(
            w.submit(1, deadline=far()),
            w.submit(-1, deadline=far()),
            w.submit(2, deadline=far()),
            return_exceptions=True,
        )
    assert results[0][0] == 2 and results[2][0] == 4
    assert isinstance(results[1], ValueError)
    assert len(calls) == 1


async def test_a_raising_model_fails_its_batch_and_the_worker_goes_on() -> None:
    state = {"n": 0}

    def flaky(batch: list[int]) -> list[int]:
        state["n"] += 1
        if state["n"] == 1:
            raise RuntimeError("boom")
        return batch

    async with started(
        BatchWorker("m", flaky, max_batch_size=2, max_delay_ms=1, queue_size=8)
    ) as w:
        with pytest.raises(InferenceError, match="boom"):
            await w.submit(1, deadline=far())
        assert (await w.submit(5, deadline=far()))[0] == 5


async def test_wrong_result_count_is_an_inference_error() -> None:
    async with started(
        BatchWorker("m", lambda b: [], max_batch_size=2, max_delay_ms=1, queue_size=8)
    ) as w:
        with pytest.raises(InferenceError, match="returned 0 results"):
            await w.submit(1, deadline=far())


async def test_full_queue_is_overloaded_with_retry_after() -> None:
    async with busy_worker(queue_size=2) as busy:
        w = busy.worker
        queued = [asyncio.ensure_future(w.submit(i, deadline=far())) for i in (1, 2)]
        await asyncio.sleep(0.01)
        with pytest.raises(Overloaded) as info:
            await w.submit(3, deadline=far())
        assert info.value.retry_after_s >= 1
        busy.gate.set()
        assert [r for r, _ in await asyncio.gather(busy.first, *queued)] == [0, 1, 2]


async def test_expired_items_are_dropped_before_they_run() -> None:
    async with busy_worker(queue_size=8) as busy:
        with pytest.raises(DeadlineExceeded):
            await busy.worker.submit(1, deadline=time.monotonic() + 0.05)
        busy.gate.set()
        await busy.first
        await asyncio.sleep(0.05)
    assert busy.ran == [[0]]  # item 1 never reached the model


async def test_cancelled_callers_have_their_items_dropped() -> None:
    async with busy_worker(queue_size=8) as busy:
        gone = asyncio.ensure_future(busy.worker.submit(1, deadline=far()))
        await asyncio.sleep(0.01)
        gone.cancel()  # the client disconnected
        busy.gate.set()
        await busy.first
        await asyncio.sleep(0.05)
    assert busy.ran == [[0]]


async def test_a_hung_model_times_out_and_the_worker_recovers() -> None:
    release = threading.Event()

    def maybe_hang(batch: list[int]) -> list[int]:
        if batch[0] == 99:
            release.wait(5)
        return batch

    worker = BatchWorker(
        "m", maybe_hang, max_batch_size=1, max_delay_ms=0, queue_size=8, call_timeout_s=0.2
    )
    async with started(worker) as w:
        try:
            with pytest.raises(DeadlineExceeded, match="did not answer"):
                await w.submit(99, deadline=far())
            assert (await w.submit(7, deadline=far()))[0] == 7
        finally:
            release.set()  # the replaced call's thread ends before the worker stops


async def test_a_batch_waits_for_announced_items_only() -> None:
    calls: list[list[int]] = []
    async with started(
        BatchWorker("m", doubling(calls), max_batch_size=8, max_delay_ms=2000, queue_size=8)
    ) as w:
        # nobody announced: the lone item goes at once instead of waiting 2 s for company
        await w.submit(1, deadline=far())
        assert calls == [[1]]
        # two announced: the first waits for the second, which comes a little later
        with w.incoming() as a, w.incoming() as b:
            first = asyncio.ensure_future(w.submit(2, deadline=far(), incoming=a))
            await asyncio.sleep(0.05)
            second = asyncio.ensure_future(w.submit(3, deadline=far(), incoming=b))
            await asyncio.gather(first, second)
        assert calls[1] == [2, 3]
        # an announcement withdrawn (the request failed before submitting) releases the batch
        with w.incoming(), w.incoming() as c:
            pending = asyncio.ensure_future(w.submit(4, deadline=far(), incoming=c))
            await asyncio.sleep(0.05)
            assert not pending.done()  # still waiting for the other announced item
        await pending
        assert calls[2] == [4]


async def test_a_stopped_worker_can_start_again() -> None:
    calls: list[list[int]] = []
    w = BatchWorker("m", doubling(calls), max_batch_size=2, max_delay_ms=1, queue_size=8)
    await w.start()
    assert (await w.submit(1, deadline=far()))[0] == 2
    await w.stop()
    assert not w.alive
    await w.start()
    try:
        assert w.alive and (await w.submit(2, deadline=far()))[0] == 4
    finally:
        await w.stop()


async def test_concurrency_runs_batches_side_by_side_and_forms_the_next_when_one_ends() -> None:
    gate = threading.Event()
    ran: list[list[int]] = []
    worker = BatchWorker(
        "m", gated(gate, ran), max_batch_size=4, max_delay_ms=0, queue_size=16, concurrency=2
    )
    async with started(worker) as w:
        try:
            a = asyncio.ensure_future(w.submit(1, deadline=far()))
            await asyncio.sleep(0.05)
            b = asyncio.ensure_future(w.submit(2, deadline=far()))
            await asyncio.sleep(0.05)
            # both threads busy: the next items wait in the queue and then go as one batch
            rest = [asyncio.ensure_future(w.submit(x, deadline=far())) for x in (3, 4, 5)]
            await asyncio.sleep(0.05)
            assert ran == [[1], [2]] and w.depth == 3
            gate.set()
            results = await asyncio.gather(a, b, *rest)
        finally:
            gate.set()
    assert [r[0] for r in results] == [1, 2, 3, 4, 5]
    assert ran[2:] == [[3, 4, 5]] and results[2][1].batch_size == 3


@pytest.mark.parametrize("concurrency", [1, 2])
async def test_stopping_fails_the_batches_in_flight_as_overloaded(concurrency: int) -> None:
    gate = threading.Event()
    w = BatchWorker(
        "m",
        gated(gate, []),
        max_batch_size=1,
        max_delay_ms=0,
        queue_size=8,
        concurrency=concurrency,
    )
    await w.start()
    try:
        items = [asyncio.ensure_future(w.submit(x, deadline=far())) for x in range(3)]
        await asyncio.sleep(0.05)
        await w.stop()
        outcomes = await asyncio.gather(*items, return_exceptions=True)
    finally:
        gate.set()
    assert all(isinstance(o, Overloaded) and "shutting down" in str(o) for o in outcomes)


def test_concurrency_must_be_positive() -> None:
    with pytest.raises(ValueError, match="concurrency"):
        BatchWorker(
            "m", doubling([]), max_batch_size=1, max_delay_ms=0, queue_size=1, concurrency=0
        )
