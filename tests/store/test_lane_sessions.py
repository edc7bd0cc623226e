"""Lane sessions: a model's lone calls take all the intra-op threads, calls that overlap another
take the second session; the warm-up warms both."""

from __future__ import annotations

import threading
from collections.abc import Mapping

import numpy as np
import pytest

from service.runtime import Runtime
from service.store.loader import onnx_session_factory
from service.store.sessions import LaneSession, OnnxSession
from service.testing.stores import Scenario
from tests.conftest import make_settings


class Recorder:
    """A stand-in session that records its calls and can hold them until released."""

    def __init__(self, name: str, log: list[str], hold: threading.Event | None = None) -> None:
        self.name, self.log, self.hold = name, log, hold
        self.execution_provider, self.path = "CPUExecutionProvider", None
        self.inputs: list[object] = []
        self.outputs: list[object] = []
        self.entered = threading.Event()

    def run(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.log.append(self.name)
        self.entered.set()
        if self.hold is not None:
            assert self.hold.wait(5)
        return {"y": np.zeros(1)}


def _lanes(hold: threading.Event | None = None) -> tuple[LaneSession, list[str]]:
    log: list[str] = []
    wide = Recorder("wide", log, hold)
    return LaneSession(wide, Recorder("narrow", log)), log  # type: ignore[arg-type]


def test_calls_one_after_another_all_take_the_wide_session() -> None:
    lanes, log = _lanes()
    for _ in range(3):
        lanes.run({"x": np.zeros(1)})
    assert log == ["wide"] * 3 and lanes.calls == {"wide": 3, "narrow": 0}


def test_a_call_that_overlaps_another_takes_the_narrow_session() -> None:
    hold = threading.Event()
    lanes, log = _lanes(hold)
    first = threading.Thread(target=lanes.run, args=({"x": np.zeros(1)},))
    first.start()
    try:
        assert lanes.wide.entered.wait(5)  # type: ignore[attr-defined]
        lanes.run({"x": np.zeros(1)})  # the wide session is busy
    finally:
        hold.set()
        first.join(5)
    assert log == ["wide", "narrow"]
    lanes.run({"x": np.zeros(1)})  # nobody else running again
    assert log[-1] == "wide"


def test_a_pinned_thread_takes_its_lane_and_unknown_lanes_are_refused() -> None:
    lanes, log = _lanes()
    with lanes.pinned("narrow"):
        lanes.run({"x": np.zeros(1)})
    lanes.run({"x": np.zeros(1)})
    assert log == ["narrow", "wide"]
    with pytest.raises(ValueError, match="no lane"), lanes.pinned("fast"):
        pass


def test_the_factory_gives_lanes_only_where_they_have_fewer_threads(scenario: Scenario) -> None:
    path = next(scenario.store.glob("models/*/*/model.onnx"))
    two = onnx_session_factory(2, 1, overlap_intra_op_threads=1)(path)
    assert isinstance(two, LaneSession)
    assert two.narrow._sess.get_session_options().intra_op_num_threads == 1
    assert two.wide._sess.get_session_options().intra_op_num_threads == 2
    assert [t.name for t in two.inputs] == [t.name for t in two.wide.inputs]
    for threads, overlap in ((1, 1), (2, 0), (2, 2)):
        plain = onnx_session_factory(threads, 1, overlap_intra_op_threads=overlap)(path)
        assert isinstance(plain, OnnxSession)


def test_the_warm_up_warms_both_lanes_and_concurrency_defaults_to_two(scenario: Scenario) -> None:
    settings = make_settings(
        scenario.store,
        onnx={"intra_op_threads": 2, "overlap_intra_op_threads": 1},
        batching={"max_batch_size": 2, "warmup": False},
    )
    rt = Runtime(settings)
    rt.warm_up()
    for name, model in rt.store.models.items():
        session = model.session
        assert isinstance(session, LaneSession)
        assert session.calls == {"wide": 2, "narrow": 2}, name  # batch sizes 1 and 2, each lane
        assert rt.workers[name].concurrency == 2
    one = Runtime(make_settings(scenario.store, batching={"concurrency": 1, "warmup": False}))
    assert {w.concurrency for w in one.workers.values()} == {1}


def test_sessions_share_the_process_arena_unless_told_not_to(scenario: Scenario) -> None:
    path = next(scenario.store.glob("models/*/*/model.onnx"))
    entry = "session.use_env_allocators"
    shared = onnx_session_factory(2, 1, overlap_intra_op_threads=1, shared_arena=True)(path)
    assert isinstance(shared, LaneSession)
    for s in (shared.wide, shared.narrow):
        assert s._sess.get_session_options().get_session_config_entry(entry) == "1"
    own = onnx_session_factory(2, 1, overlap_intra_op_threads=1)(path)
    assert isinstance(own, LaneSession)
    assert own.wide._sess.get_session_options().enable_cpu_mem_arena
    assert not own.narrow._sess.get_session_options().enable_cpu_mem_arena  # no second arena
    with pytest.raises(RuntimeError, match="does not have configuration"):
        own.wide._sess.get_session_options().get_session_config_entry(entry)
