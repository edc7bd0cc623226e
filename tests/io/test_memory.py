"""The decode budget (admission by the image headers) and handing freed memory back."""

from __future__ import annotations

import io
import threading
import time

import cv2
import numpy as np
import pytest

from service.errors import Overloaded, PayloadTooLarge
from service.io.images import DEPTH_BYTES_PER_PIXEL, RGB_BYTES_PER_PIXEL, decoded_bytes
from service.io.memory import DecodeBudget, trim_heap


def _png(a: np.ndarray) -> bytes:
    return cv2.imencode(".png", a)[1].tobytes()


def test_the_cost_comes_from_the_headers_before_any_decoding() -> None:
    rgb = _png(np.zeros((300, 400, 3), np.uint8))
    assert decoded_bytes(rgb, None, max_pixels=10**6) == 300 * 400 * RGB_BYTES_PER_PIXEL
    depth16 = _png(np.zeros((300, 400), np.uint16))
    assert decoded_bytes(rgb, depth16, max_pixels=10**6) == 300 * 400 * (
        RGB_BYTES_PER_PIXEL + DEPTH_BYTES_PER_PIXEL + 2
    )
    buf = io.BytesIO()
    np.save(buf, np.zeros((300, 400), np.float64))
    assert decoded_bytes(rgb, buf.getvalue(), max_pixels=10**6) == 300 * 400 * (
        RGB_BYTES_PER_PIXEL + DEPTH_BYTES_PER_PIXEL + 8
    )
    # what the decoder refuses by its header costs nothing: it is never inflated
    assert decoded_bytes(b"junk", b"junk", max_pixels=10**6) == 0
    assert decoded_bytes(rgb, None, max_pixels=1000) == 0


def test_a_small_png_can_reserve_a_large_image() -> None:
    bomb = _png(np.zeros((4000, 4000, 3), np.uint8))
    assert len(bomb) < 200_000
    assert decoded_bytes(bomb, None, max_pixels=4000 * 4000) == 96_000_000


def test_the_budget_admits_what_fits_and_refuses_the_rest_at_once() -> None:
    drained: list[int] = []
    trimmed = threading.Event()
    budget = DecodeBudget(
        1000,
        trim_after_bytes=1500,
        min_trim_interval_s=0.0,
        on_drained=lambda: (drained.append(1), trimmed.set()),
    )
    budget.acquire(600)
    with pytest.raises(Overloaded) as info:
        budget.acquire(500)
    assert info.value.retry_after_s >= 1
    with budget.reserve(400):
        assert budget.in_flight == 1000
    with pytest.raises(PayloadTooLarge):  # could never fit: not worth a retry
        budget.acquire(1001)
    budget.release(600)
    assert budget.in_flight == 0 and drained == []  # 1000 released, under trim_after_bytes
    with pytest.raises(RuntimeError), budget.reserve(900):
        raise RuntimeError("the request failed")
    assert budget.in_flight == 0  # released however the block ends
    assert trimmed.wait(5) and drained == [1]  # 1900 released: the drained budget trims


def test_trims_are_spaced_out_but_never_lost() -> None:
    times: list[float] = []
    trimmed = threading.Semaphore(0)

    def trim() -> None:
        times.append(time.monotonic())
        trimmed.release()

    budget = DecodeBudget(100, trim_after_bytes=10, min_trim_interval_s=0.3, on_drained=trim)
    with budget.reserve(50):
        pass
    assert trimmed.acquire(timeout=5)  # the first drain trims at once
    for _ in range(20):  # drains again right after: one more trim, 0.3 s after the first
        with budget.reserve(50):
            pass
    assert trimmed.acquire(timeout=5)
    time.sleep(0.4)
    assert len(times) == 2 and times[1] - times[0] >= 0.29


def test_the_budget_is_thread_safe() -> None:
    budget = DecodeBudget(10**9, trim_after_bytes=0)

    def work() -> None:
        for _ in range(2000):
            with budget.reserve(7):
                pass

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert budget.in_flight == 0


def test_trim_heap_runs_where_glibc_is() -> None:
    assert trim_heap() in (True, False)  # never raises; True on glibc
