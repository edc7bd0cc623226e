"""One batching worker per model.

Stages, as LitServe names them: items are *queued* by request handlers; the worker *forms a batch*
(up to ``max_batch_size`` items or ``max_delay_ms`` after the first one, measured with
``time.monotonic``), drops items whose deadline passed or whose caller went away, *predicts* in a
dedicated thread (off the event loop) and *unbatches*: each item gets its own result or its own
error, so one bad item never fails its batch-mates. No HTTP types here.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

from service.errors import DeadlineExceeded, InferenceError, Overloaded, SextantError

log = logging.getLogger("sextant.batching")

P = TypeVar("P")
R = TypeVar("R")

# run_batch gets the payloads of one batch and returns one result (or exception) per payload.
RunBatch = Callable[[list[P]], Sequence["R | Exception"]]


class BatchObserver(Protocol):
    def on_batch(self, model: str, size: int, seconds: float) -> None: ...
    def on_queue_depth(self, model: str, depth: int) -> None: ...


class _NullObserver:
    def on_batch(self, model: str, size: int, seconds: float) -> None:
        pass

    def on_queue_depth(self, model: str, depth: int) -> None:
        pass


@dataclass(frozen=True)
class ItemTiming:
    """How one item was served: the size of its model call and where its time went."""

    batch_size: int
    queue_wait_ms: float
    compute_ms: float
    batch_id: int = 0


@dataclass
class _Item(Generic[P]):
    payload: P
    future: asyncio.Future[tuple[Any, ItemTiming]]
    deadline: float
    enqueued: float


class Incoming:
    """An announced item; close it when the item is queued or will never come."""

    def __init__(self, worker: BatchWorker[Any, Any]) -> None:
        self._worker = worker
        self._open = True
        worker._announce(+1)

    def close(self) -> None:
        if self._open:
            self._open = False
            self._worker._announce(-1)

    def __enter__(self) -> Incoming:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class BatchWorker(Generic[P, R]):
    """Forms batches for one model and runs them in its own inference threads: ``concurrency``
    batches at most at once (onnxruntime sessions take concurrent ``run`` calls), the next one
    formed only when a thread is free, so that items queue up into batches meanwhile."""

    def __init__(
        self,
        name: str,
        run_batch: RunBatch[P, R],
        *,
        max_batch_size: int,
        max_delay_ms: float,
        queue_size: int,
        call_timeout_s: float = 30.0,
        observer: BatchObserver | None = None,
        concurrency: int = 1,
    ) -> None:
        if max_batch_size < 1 or queue_size < 1 or concurrency < 1:
            raise ValueError("max_batch_size, queue_size and concurrency must be >= 1")
        self.concurrency = concurrency
        self.name = name
        self.max_batch_size = max_batch_size
        self.max_delay_s = max_delay_ms / 1000.0
        self.queue_size = queue_size
        self.call_timeout_s = call_timeout_s
        self._run_batch = run_batch
        self._observer: BatchObserver = observer or _NullObserver()
        self._queue: asyncio.Queue[_Item[P]] | None = None
        self._task: asyncio.Task[None] | None = None
        self._serving: set[asyncio.Task[None]] = set()  # batches in flight
        self._executor = self._new_executor()
        self._incoming = 0
        self._stopped = False
        self._arrival = asyncio.Event()
        self.batches_run = 0

    def _new_executor(self) -> concurrent.futures.ThreadPoolExecutor:
        return concurrent.futures.ThreadPoolExecutor(
            max_workers=self.concurrency, thread_name_prefix=f"infer-{self.name}"
        )

    @property
    def depth(self) -> int:
        return self._queue.qsize() if self._queue is not None else 0

    @property
    def alive(self) -> bool:
        """True while the batching loop runs."""
        return self._task is not None and not self._task.done()

    async def start(self) -> None:
        if self._task is None:
            if self._stopped:  # a restart after stop(): the old thread pool is shut down
                self._executor = self._new_executor()
                self._stopped = False
            self._queue = asyncio.Queue(maxsize=self.queue_size)
            self._task = asyncio.create_task(self._loop(), name=f"batch-{self.name}")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for task in list(self._serving):
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self._queue is not None:
            while not self._queue.empty():
                item = self._queue.get_nowait()
                if not item.future.done():
                    item.future.set_exception(Overloaded("the service is shutting down"))
        self._executor.shutdown(wait=False, cancel_futures=True)
        self._stopped = True

    def run_now(self, payloads: list[P]) -> Sequence[R | Exception]:
        """Run one batch synchronously, bypassing the queue (warm-up)."""
        return self._run_batch(payloads)

    async def submit(
        self, payload: P, *, deadline: float, incoming: Incoming | None = None
    ) -> tuple[R, ItemTiming]:
        """Queue one item and wait for its result; raises its own error."""
        results = await self.submit_many([payload], deadline=deadline, incoming=incoming)
        return results[0]

    async def submit_many(
        self, payloads: Sequence[P], *, deadline: float, incoming: Incoming | None = None
    ) -> list[tuple[R, ItemTiming]]:
        """Queue items of one request together (all or none) and wait for all their results.

        ``incoming``, if given, is the announcement these items fulfil; it is closed here.
        """
        if incoming is not None and not payloads:
            incoming.close()
        if self._queue is None:
            raise InferenceError(f"worker {self.name!r} is not running")
        if not payloads:
            return []
        if self._queue.qsize() + len(payloads) > self.queue_size:
            raise Overloaded(
                f"the queue of model {self.name!r} is full ({self.queue_size} items)",
                retry_after_s=1,
            )
        loop = asyncio.get_running_loop()
        now = time.monotonic()
        items = [
            _Item(payload=p, future=loop.create_future(), deadline=deadline, enqueued=now)
            for p in payloads
        ]
        for item in items:
            self._queue.put_nowait(item)
        if incoming is not None:
            incoming.close()
        self._arrival.set()
        self._observer.on_queue_depth(self.name, self._queue.qsize())
        try:
            async with asyncio.timeout(max(deadline - time.monotonic(), 0.0)):
                done = await asyncio.gather(*(i.future for i in items))
        except TimeoutError:
            raise DeadlineExceeded(
                f"the request's deadline passed while waiting for model {self.name!r}"
            ) from None
        finally:
            # a caller that went away (cancelled) or timed out leaves futures the loop will skip
            for item in items:
                if not item.future.done():
                    item.future.cancel()
        return list(done)

    async def _next_batch(self) -> list[_Item[P]]:
        if self._queue is None:
            raise InferenceError(f"worker {self.name!r} is not running")
        first = await self._queue.get()
        batch = [first]
        close_at = time.monotonic() + self.max_delay_s
        while len(batch) < self.max_batch_size:
            try:
                batch.append(self._queue.get_nowait())
                continue
            except asyncio.QueueEmpty:
                pass
            remaining = close_at - time.monotonic()
            # waiting only pays when an announced request may still join this batch
            if remaining <= 0 or self._incoming == 0:
                break
            self._arrival.clear()
            try:
                async with asyncio.timeout(remaining):
                    await self._arrival.wait()
            except TimeoutError:
                break
        return batch

    def incoming(self) -> Incoming:
        """Announce an item that is on its way (decoding, detecting): batches wait for it.

        Without announcements a lone item would always wait ``max_delay_ms`` for company that
        cannot come; with them a batch closes as soon as nobody else is expected.
        """
        return Incoming(self)

    def _announce(self, delta: int) -> None:
        self._incoming += delta
        self._arrival.set()

    def _live(self, batch: list[_Item[P]]) -> list[_Item[P]]:
        now = time.monotonic()
        live = []
        for item in batch:
            if item.future.done():  # cancelled: the client went away or timed out
                continue
            if item.deadline <= now:
                item.future.set_exception(
                    DeadlineExceeded(f"the deadline passed before model {self.name!r} ran")
                )
                continue
            live.append(item)
        return live

    async def _loop(self) -> None:
        free = asyncio.Semaphore(self.concurrency)
        while True:
            await free.acquire()  # a thread for the next batch: form it only then
            try:
                batch = self._live(await self._next_batch())
            except BaseException:
                free.release()
                raise
            self._observer.on_queue_depth(self.name, self.depth)
            if not batch:
                free.release()
                continue
            task = asyncio.create_task(self._serve_guarded(batch, free))
            self._serving.add(task)
            task.add_done_callback(self._serving.discard)

    async def _serve_guarded(self, batch: list[_Item[P]], free: asyncio.Semaphore) -> None:
        try:
            await self._serve(batch)
        except asyncio.CancelledError:  # stop(): the batch's callers hear it now
            for item in batch:
                if not item.future.done():
                    item.future.set_exception(Overloaded("the service is shutting down"))
            raise
        except Exception as exc:  # a bug here must not kill the worker silently
            log.exception("worker %s failed a batch", self.name)
            for item in batch:
                if not item.future.done():
                    item.future.set_exception(InferenceError(f"worker {self.name!r} failed: {exc}"))
        finally:
            free.release()

    async def _serve(self, batch: list[_Item[P]]) -> None:
        loop = asyncio.get_running_loop()
        started = time.monotonic()
        try:
            call = loop.run_in_executor(self._executor, self._run_batch, [i.payload for i in batch])
            results = await asyncio.wait_for(asyncio.shield(call), timeout=self.call_timeout_s)
            error: Exception | None = None
        except TimeoutError:
            # the thread cannot be killed: abandon it and carry on with a fresh one
            log.error(
                "model %s hung for %.1f s; replacing its thread", self.name, self.call_timeout_s
            )
            self._executor.shutdown(wait=False)
            self._executor = self._new_executor()
            results, error = (
                [],
                DeadlineExceeded(
                    f"model {self.name!r} did not answer within {self.call_timeout_s:g} s"
                ),
            )
        except SextantError as exc:
            results, error = [], exc
        except Exception as exc:
            log.exception("model %s raised", self.name)
            results, error = [], InferenceError(f"model {self.name!r} failed: {exc}")
        seconds = time.monotonic() - started
        self.batches_run += 1
        self._observer.on_batch(self.name, len(batch), seconds)
        if error is None and len(results) != len(batch):
            error = InferenceError(
                f"model {self.name!r} returned {len(results)} results for {len(batch)} items"
            )
        for i, item in enumerate(batch):
            if item.future.done():
                continue
            timing = ItemTiming(
                batch_size=len(batch),
                queue_wait_ms=(started - item.enqueued) * 1000.0,
                compute_ms=seconds * 1000.0,
                batch_id=self.batches_run,
            )
            outcome = error if error is not None else results[i]
            if isinstance(outcome, Exception):
                item.future.set_exception(outcome)
            else:
                item.future.set_result((outcome, timing))
