"""onnx.allow_spinning reaches every onnxruntime session the runtime opens, and the warm-up
calls each model at a geometric set of batch sizes."""

from __future__ import annotations

import pytest

from service.runtime import Runtime, warmup_sizes
from service.settings import load_settings
from service.store.sessions import OnnxSession
from service.testing.stores import Scenario
from tests.conftest import make_settings

SPIN = "session.intra_op.allow_spinning"


def _spin_entries(rt: Runtime) -> set[str]:
    out = set()
    for model in rt.store.models.values():
        session = model.session
        assert isinstance(session, OnnxSession)
        out.add(session._sess.get_session_options().get_session_config_entry(SPIN))
    return out


@pytest.mark.parametrize(("spin", "entry"), [(True, "1"), (False, "0")])
def test_allow_spinning_reaches_every_session(scenario: Scenario, spin: bool, entry: str) -> None:
    settings = make_settings(
        scenario.store,
        onnx={"intra_op_threads": 1, "allow_spinning": spin},
        batching={"warmup": False},
    )
    assert _spin_entries(Runtime(settings)) == {entry}


def test_spinning_is_off_unless_asked_for(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert load_settings().onnx.allow_spinning is False
    rt = Runtime(
        make_settings(scenario.store, onnx={"intra_op_threads": 1}, batching={"warmup": False})
    )
    assert _spin_entries(rt) == {"0"}
    monkeypatch.setenv("SEXTANT_ONNX__ALLOW_SPINNING", "true")
    assert load_settings().onnx.allow_spinning is True


@pytest.mark.parametrize(
    ("max_batch", "sizes"),
    [(1, [1]), (2, [1, 2]), (3, [1, 2, 3]), (8, [1, 2, 4, 8]), (32, [1, 2, 4, 8, 16, 32]),
     (33, [1, 2, 4, 8, 16, 32, 33])],
)  # fmt: skip
def test_warmup_sizes_are_powers_of_two_then_the_maximum(max_batch: int, sizes: list[int]) -> None:
    assert warmup_sizes(max_batch) == sizes


async def test_the_warm_up_calls_each_model_at_those_sizes(scenario: Scenario) -> None:
    settings = make_settings(
        scenario.store,
        onnx={"intra_op_threads": 1},
        batching={"max_batch_size": 8, "warmup": False},
    )
    rt = Runtime(settings)
    calls: dict[str, list[int]] = {}
    for name, worker in rt.workers.items():
        run_now = worker.run_now

        def counted(items, name=name, run_now=run_now):  # type: ignore[no-untyped-def]
            calls.setdefault(name, []).append(len(items))
            return run_now(items)

        worker.run_now = counted  # type: ignore[method-assign]
    await rt.start()
    try:
        rt.warm_up()
    finally:
        await rt.stop()
    assert calls and all(sizes == [1, 2, 4, 8] for sizes in calls.values()), calls
