"""Decoded-image memory: a budget of bytes in flight, and handing freed memory back to the OS.

A 49 KB PNG can decode to 48 MB, so the bytes a request sends say nothing about the memory it
takes. Each request reserves, before anything is decoded, what its images will take
(``service.io.images.decoded_bytes``, read from their headers) against one budget shared by
all requests; a request that does not fit is refused at once with 503 and ``Retry-After``
rather than queued, and the reservation is released when its response is ready.

glibc keeps freed blocks in its arenas (one per thread that allocated), so after a burst of
large images the process can stay gigabytes larger than it needs. When the budget drains
after at least ``trim_after_bytes`` were released, ``malloc_trim(0)`` returns the free pages
of every arena to the OS, on a thread of its own, at most once per ``min_trim_interval_s``
(a trim holds each arena's lock for a moment; under steady load the pages would be reused).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from service.errors import Overloaded, PayloadTooLarge

log = logging.getLogger("sextant.memory")

_libc: ctypes.CDLL | None = None
_trim_lock = threading.Lock()


def _malloc_trim() -> Callable[[int], int] | None:
    global _libc
    if _libc is None:
        name = ctypes.util.find_library("c")
        if name is None:
            return None
        try:
            _libc = ctypes.CDLL(name)
        except OSError:
            return None
    return getattr(_libc, "malloc_trim", None)  # glibc only (not musl, not macOS)


def trim_heap() -> bool:
    """Give the allocator's free memory back to the OS (glibc); False where unsupported."""
    trim = _malloc_trim()
    if trim is None:
        return False
    with _trim_lock:
        trim(0)
    return True


class DecodeBudget:
    """At most ``max_bytes`` of decoded images in flight; thread-safe.

    Args:
        max_bytes: the budget.
        retry_after_s: what a refused request is told to wait.
        trim_after_bytes: released bytes after which a drained budget trims the heap (0: never).
        min_trim_interval_s: a trim due sooner after the last one waits for this.
        on_drained: called on the trim thread instead of :func:`trim_heap`; for tests.
    """

    def __init__(
        self,
        max_bytes: int,
        *,
        retry_after_s: int = 1,
        trim_after_bytes: int = 64 * 1024 * 1024,
        min_trim_interval_s: float = 2.0,
        on_drained: Callable[[], object] | None = None,
    ) -> None:
        if max_bytes < 1:
            raise ValueError(f"max_bytes must be >= 1, got {max_bytes}")
        self.max_bytes = max_bytes
        self.retry_after_s = retry_after_s
        self.trim_after_bytes = trim_after_bytes
        self.min_trim_interval_s = min_trim_interval_s
        self._trim = on_drained or trim_heap
        self._lock = threading.Lock()
        self._in_flight = 0
        self._released = 0  # since the last trim
        self._trim_pending = False
        self._last_trim = -math.inf

    @property
    def in_flight(self) -> int:
        return self._in_flight

    def acquire(self, nbytes: int) -> None:
        """Reserve ``nbytes``; ``Overloaded`` when they do not fit now, ``PayloadTooLarge``
        when they never can."""
        if nbytes > self.max_bytes:
            raise PayloadTooLarge(
                f"decoding the images would take {nbytes} bytes, over the budget of "
                f"{self.max_bytes} bytes for all requests (limits.max_decoded_bytes)",
                field="rgb",
            )
        with self._lock:
            if self._in_flight + nbytes > self.max_bytes:
                raise Overloaded(
                    f"the images of the requests in flight fill the decode budget "
                    f"({self.max_bytes} bytes); this one needs {nbytes}",
                    retry_after_s=self.retry_after_s,
                )
            self._in_flight += nbytes

    def release(self, nbytes: int) -> None:
        with self._lock:
            self._in_flight -= nbytes
            self._released += nbytes
            drained = (
                self._in_flight == 0
                and self.trim_after_bytes > 0
                and self._released >= self.trim_after_bytes
            )
            if drained:
                self._released = 0
            if drained and not self._trim_pending:
                self._trim_pending = True
                delay = max(0.0, self._last_trim + self.min_trim_interval_s - time.monotonic())
            else:
                drained = False
        if drained:
            timer = threading.Timer(delay, self._run_trim)
            timer.daemon = True
            timer.name = "sextant-trim"
            timer.start()

    def _run_trim(self) -> None:
        with self._lock:
            self._trim_pending = False
            self._last_trim = time.monotonic()
        self._trim()

    @contextmanager
    def reserve(self, nbytes: int) -> Iterator[None]:
        """``acquire`` for the block, ``release`` after it, however it ends."""
        self.acquire(nbytes)
        try:
            yield
        finally:
            self.release(nbytes)
