"""onnx.execution_provider: the providers list per setting, refusal at start-up of a provider the
installed onnxruntime lacks (or that a session dropped), the CPU path as before, IO binding."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import httpx
import numpy as np
import onnxruntime as ort
import pytest
from pydantic import ValidationError

from service.errors import SettingsError
from service.runtime import Runtime
from service.settings import Settings, load_settings
from service.store.loader import onnx_session_factory
from service.store.sessions import OnnxSession, provider_list
from service.testing.stores import Scenario
from tests.conftest import make_settings

CPU_ONLY = ["CPUExecutionProvider"]
WITH_CUDA = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]


def _model(scenario: Scenario) -> Path:
    return scenario.store / "models/pose-keypoints2d/1/model.onnx"


def _feeds(session: OnnxSession, batch: int = 3) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        t.name: rng.standard_normal(
            [batch] + [d if isinstance(d, int) and d > 0 else 8 for d in t.shape[1:]]
        ).astype(t.dtype)
        for t in session.inputs
    }


@pytest.mark.parametrize(
    ("setting", "expected"),
    [
        ("cpu", ["CPUExecutionProvider"]),
        ("cuda", [("CUDAExecutionProvider", {"device_id": 2}), "CPUExecutionProvider"]),
        (
            "tensorrt",
            [
                ("TensorrtExecutionProvider", {"device_id": 2, "trt_fp16_enable": False}),
                ("CUDAExecutionProvider", {"device_id": 2}),
                "CPUExecutionProvider",
            ],
        ),
    ],
)
def test_the_providers_list_follows_the_setting(setting: str, expected: list[Any]) -> None:
    assert provider_list(setting, device_id=2) == expected


def test_the_setting_defaults_to_cpu_and_reads_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert Settings().onnx.execution_provider == "cpu" and Settings().onnx.device_id == 0
    monkeypatch.setenv("SEXTANT_ONNX__EXECUTION_PROVIDER", "tensorrt")
    monkeypatch.setenv("SEXTANT_ONNX__DEVICE_ID", "1")
    onnx = load_settings().onnx
    assert (onnx.execution_provider, onnx.device_id) == ("tensorrt", 1)
    with pytest.raises(ValidationError, match="execution_provider"):
        Settings.model_validate({"onnx": {"execution_provider": "rocm"}})
    with pytest.raises(SettingsError, match="rocm"):
        provider_list("rocm")


def test_cuda_without_the_gpu_build_stops_the_start_up(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(ort, "get_available_providers", lambda: list(CPU_ONLY))
    settings = make_settings(
        scenario.store, onnx={"intra_op_threads": 1, "execution_provider": "cuda"}
    )
    with pytest.raises(SettingsError) as info:
        Runtime(settings)
    detail = info.value.detail
    for needed in (
        "onnx.execution_provider",
        "'cuda'",
        "CUDAExecutionProvider",
        "only: CPUExecutionProvider",
        "onnxruntime-gpu",
    ):
        assert needed in detail, detail
    with pytest.raises(SettingsError, match="TensorrtExecutionProvider"):
        onnx_session_factory(1, 1, execution_provider="tensorrt")


# a CPU build warns "Specified provider ... is not in available provider names" and goes on
@pytest.mark.filterwarnings("ignore:Specified provider")
def test_a_provider_the_session_dropped_stops_the_start_up(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(ort, "get_available_providers", lambda: list(WITH_CUDA))
    # what onnxruntime reports when the CUDA libraries fail to load: the session runs on the CPU
    monkeypatch.setattr(ort.InferenceSession, "get_providers", lambda self: list(CPU_ONLY))
    make = onnx_session_factory(1, 1, execution_provider="cuda")  # the build offers it
    with pytest.raises(SettingsError) as info:
        make(_model(scenario))
    detail = info.value.detail
    assert "onnx.execution_provider is 'cuda'" in detail
    assert "CUDAExecutionProvider" in detail and str(_model(scenario)) in detail
    assert "only: CPUExecutionProvider" in detail and "onnxruntime-gpu" in detail


def test_the_cpu_path_is_a_plain_session_run(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = OnnxSession(_model(scenario), intra_op_threads=1, inter_op_threads=1)
    assert s.execution_provider == "CPUExecutionProvider"

    def no_binding() -> None:
        raise AssertionError("the CPU path must not use an IO binding")

    monkeypatch.setattr(s._sess, "io_binding", no_binding)
    feeds = _feeds(s)
    got = s.run(feeds)
    plain = ort.InferenceSession(str(_model(scenario)), providers=CPU_ONLY)
    names = [o.name for o in plain.get_outputs()]
    for name, want in zip(names, plain.run(names, feeds), strict=True):
        assert got[name].dtype == want.dtype and got[name].tobytes() == want.tobytes()


def test_the_io_binding_path_gives_the_same_outputs(scenario: Scenario) -> None:
    plain = OnnxSession(_model(scenario), intra_op_threads=1, inter_op_threads=1)
    bound = OnnxSession(_model(scenario), intra_op_threads=1, inter_op_threads=1, io_binding=True)
    feeds = _feeds(plain, batch=5)
    want, got = plain.run(feeds), bound.run(feeds)
    assert set(got) == set(want)
    for name in want:
        np.testing.assert_array_equal(got[name], want[name])


class _RecordingBinding:
    """Stands in for ``IOBinding`` on a CPU build; answers with the real session's outputs."""

    def __init__(self, sess: Any, calls: list[tuple[Any, ...]]) -> None:
        self._sess, self._calls, self._inputs = sess, calls, {}
        self._outputs: list[str] = []

    def bind_cpu_input(self, name: str, value: np.ndarray) -> None:
        assert value.flags.c_contiguous
        self._calls.append(("input", name, value.shape))
        self._inputs[name] = value

    def bind_output(self, name: str, device_type: str, device_id: int) -> None:
        self._calls.append(("output", name, device_type, device_id))
        self._outputs.append(name)

    def copy_outputs_to_cpu(self) -> list[np.ndarray]:
        self._calls.append(("copy",))
        return list(self._sess.run(self._outputs, self._inputs))


@pytest.mark.filterwarnings("ignore:Specified provider")
def test_cuda_sessions_bind_the_batch_on_the_device(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(ort, "get_available_providers", lambda: list(WITH_CUDA))
    monkeypatch.setattr(
        ort.InferenceSession, "get_providers", lambda self: WITH_CUDA[1:]
    )  # as on a GPU machine
    s = OnnxSession(
        _model(scenario), intra_op_threads=1, inter_op_threads=1, execution_provider="cuda",
        device_id=3,
    )  # fmt: skip
    assert s.execution_provider == "CUDAExecutionProvider"
    calls: list[tuple[Any, ...]] = []
    real = s._sess
    monkeypatch.setattr(real, "io_binding", lambda: _RecordingBinding(real, calls))
    monkeypatch.setattr(real, "run_with_iobinding", lambda b: calls.append(("run",)))
    feeds = _feeds(s, batch=4)
    got = s.run({k: np.asfortranarray(v) for k, v in feeds.items()})  # made contiguous
    outputs = [o.name for o in s.outputs]
    assert calls == [
        *(("input", name, v.shape) for name, v in feeds.items()),
        *(("output", name, "cuda", 3) for name in outputs),
        ("run",),
        ("copy",),
    ]
    want = OnnxSession(_model(scenario), intra_op_threads=1, inter_op_threads=1).run(feeds)
    for name in outputs:
        np.testing.assert_array_equal(got[name], want[name])


async def test_models_listing_shows_the_execution_provider(client: httpx.AsyncClient) -> None:
    body = (await client.get("/v1/models")).json()
    for p in body["pipelines"]:
        assert p["detector"]["execution_provider"] == "CPUExecutionProvider"
        assert p["pose_model"]["execution_provider"] == "CPUExecutionProvider"
