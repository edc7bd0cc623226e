"""Raw tensor rows in a model's batching worker, beside the pipeline's own jobs.

The Open Inference Protocol (``/v2/.../infer``) hands the service whole input tensors. Each row of
such a request is one :class:`TensorRow` item of the model's ``BatchWorker``: it waits in the same
queue as the pose pipeline's images or crops, is counted against the same ``queue_size`` and
``max_batch_size``, is dropped like them when its deadline has passed, and runs in the same
inference thread. :class:`WithTensorRows` wraps a model's batch function: a batch without rows is
passed through untouched; the rows of a batch are stacked into one model call of their own, and
each row gets its own slice of the outputs (or its own error: rows and pipeline jobs never fail
each other).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.batching.worker import RunBatch
from service.errors import InferenceError, SextantError
from service.store.sessions import InferenceSession

log = logging.getLogger("sextant.batching")


@dataclass(frozen=True)
class TensorRow:
    """One row of every model input (the batch axis removed), dtypes as the manifest declares."""

    inputs: Mapping[str, np.ndarray]


TensorRowResult = dict[str, np.ndarray]  # one row of every model output, batch axis removed


def run_rows(
    session: InferenceSession, rows: Sequence[TensorRow], model: str
) -> list[TensorRowResult]:
    """One model call on the stacked rows; raises ``InferenceError`` if an output has no batch
    axis of ``len(rows)``."""
    names = list(rows[0].inputs)
    feeds = {n: np.stack([r.inputs[n] for r in rows]) for n in names}
    out = session.run(feeds)
    for name, arr in out.items():
        if arr.ndim < 1 or arr.shape[0] != len(rows):
            raise InferenceError(
                f"model {model!r}: output {name!r} has shape {list(arr.shape)} for {len(rows)} rows"
            )
    return [{name: arr[i] for name, arr in out.items()} for i in range(len(rows))]


def _as_item_error(exc: Exception, model: str) -> Exception:
    if isinstance(exc, SextantError):
        return exc
    log.exception("model %s raised", model, exc_info=exc)
    return InferenceError(f"model {model!r} failed: {exc}")


class WithTensorRows:
    """``run_batch`` of a model that also takes :class:`TensorRow` items (see the module)."""

    def __init__(self, inner: RunBatch[Any, Any], session: InferenceSession, model: str) -> None:
        self.inner = inner
        self.session = session
        self.model = model

    def __call__(self, jobs: list[Any]) -> Sequence[Any]:
        row_at = [i for i, j in enumerate(jobs) if isinstance(j, TensorRow)]
        if not row_at:
            return self.inner(jobs)
        results: list[Any] = [None] * len(jobs)
        other_at = [i for i, j in enumerate(jobs) if not isinstance(j, TensorRow)]
        if other_at:
            try:
                done: Sequence[Any] = self.inner([jobs[i] for i in other_at])
                if len(done) != len(other_at):
                    raise InferenceError(
                        f"model {self.model!r} returned {len(done)} results "
                        f"for {len(other_at)} items"
                    )
            except Exception as exc:
                done = [_as_item_error(exc, self.model)] * len(other_at)
            for i, r in zip(other_at, done, strict=True):
                results[i] = r
        # one call per input signature: rows of a model with free axes may not stack together
        groups: dict[tuple[Any, ...], list[int]] = {}
        for i in row_at:
            groups.setdefault(_signature(jobs[i]), []).append(i)
        for at in groups.values():
            try:
                rows: Sequence[Any] = run_rows(self.session, [jobs[i] for i in at], self.model)
            except Exception as exc:
                rows = [_as_item_error(exc, self.model)] * len(at)
            for i, r in zip(at, rows, strict=True):
                results[i] = r
        return results


def _signature(row: TensorRow) -> tuple[Any, ...]:
    return tuple((n, a.shape, a.dtype.str) for n, a in sorted(row.inputs.items()))
