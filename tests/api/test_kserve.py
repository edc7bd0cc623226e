"""The Open Inference Protocol (KServe v2) under /v2: through the ASGI app, then with
``tritonclient`` (a client nobody here wrote) against real servers on the fixture store and the
bundled one. Model outputs are compared with onnxruntime run directly on the model files."""

from __future__ import annotations

import asyncio
import gzip
import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import onnxruntime as ort
import pytest
import tritonclient.http as tritonclient_http
from tritonclient.utils import InferenceServerException

from service.api.app import create_app
from service.store.loader import onnx_session_factory
from service.store.manifest import ModelManifest
from service.testing.server import serving
from service.testing.stores import KINDS, Scenario
from tests.conftest import make_settings, running_client

ROOT = Path(__file__).resolve().parents[2]
BUNDLED = ROOT / "model_store"
NUMPY = {"FP32": np.float32, "FP16": np.float16, "INT64": np.int64, "INT32": np.int32}
# onnxruntime may pick other kernels for other batch sizes: rows batched with others can differ
# from a lone call by float rounding
ATOL = 1e-4


def manifests(store: Path) -> dict[str, ModelManifest]:
    out = {}
    for path in sorted(store.glob("models/*/manifest.json")):
        m = ModelManifest.model_validate_json(path.read_text())
        out[m.name] = m
    return out


def model_file(store: Path, name: str) -> Path:
    (path,) = sorted(store.glob(f"models/{name}/*/model.onnx"))[-1:]
    return path


def random_inputs(m: ModelManifest, batch: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {t.name: rng.uniform(-1.0, 1.0, [batch, *t.shape[1:]]).astype(t.dtype) for t in m.inputs}


def reference(store: Path, name: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The model file run by onnxruntime itself, outside the service."""
    sess = ort.InferenceSession(str(model_file(store, name)), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    return dict(zip(names, sess.run(names, feeds), strict=True))


def json_body(feeds: dict[str, np.ndarray], **extra: Any) -> dict[str, Any]:
    return {
        "inputs": [
            {"name": n, "shape": list(a.shape), "datatype": "FP32", "data": a.ravel().tolist()}
            for n, a in feeds.items()
        ],
        **extra,
    }


def outputs_of(body: dict[str, Any]) -> dict[str, np.ndarray]:
    return {
        o["name"]: np.asarray(o["data"], NUMPY[o["datatype"]]).reshape(o["shape"])
        for o in body["outputs"]
    }


# --- through the ASGI app, fixture store -----------------------------------------------------


async def test_server_metadata_health_and_index(client: httpx.AsyncClient) -> None:
    meta = (await client.get("/v2")).json()
    assert meta["name"] == "sextant" and "binary_tensor_data" in meta["extensions"]
    for path in ("/v2/health/live", "/v2/health/ready"):
        r = await client.get(path)
        assert r.status_code == 200 and r.content == b""
    index = (await client.post("/v2/repository/index")).json()
    assert {e["name"] for e in index} == {"det", *(f"pose-{k}" for k in KINDS)}
    assert all(e["state"] == "READY" and e["version"] == "1" for e in index)
    ready_only = (await client.post("/v2/repository/index", json={"ready": True})).json()
    assert ready_only == index


@pytest.mark.parametrize("name", ["det", *(f"pose-{k}" for k in KINDS)])
async def test_metadata_config_and_infer_of_each_fixture_model(
    client: httpx.AsyncClient, scenario: Scenario, name: str
) -> None:
    m = manifests(scenario.store)[name]
    meta = (await client.get(f"/v2/models/{name}")).json()
    assert meta == (await client.get(f"/v2/models/{name}/versions/1")).json()
    assert meta["versions"] == ["1"] and meta["platform"] == "onnxruntime_onnx"
    assert [(t["name"], t["shape"], t["datatype"]) for t in meta["inputs"]] == [
        (t.name, t.shape, "FP32") for t in m.inputs
    ]
    assert [t["name"] for t in meta["outputs"]] == [t.name for t in m.outputs]
    config = (await client.get(f"/v2/models/{name}/config")).json()
    assert config["input"][0]["dims"] == m.inputs[0].shape[1:]
    assert config["max_batch_size"] == m.batching.max_batch_size
    assert (await client.get(f"/v2/models/{name}/ready")).status_code == 200

    feeds = random_inputs(m, batch=2)
    r = await client.post(f"/v2/models/{name}/infer", json=json_body(feeds, id="req-7"))
    assert r.status_code == 200, r.text
    body = r.json()
    assert (body["model_name"], body["model_version"], body["id"]) == (name, "1", "req-7")
    got, want = outputs_of(body), reference(scenario.store, name, feeds)
    assert set(got) == set(want)
    for out in want:
        np.testing.assert_allclose(got[out], want[out], atol=ATOL, rtol=1e-5)


def binary_request(feeds: dict[str, np.ndarray], outputs: list[dict[str, Any]]) -> tuple:
    header = {
        "inputs": [
            {
                "name": n,
                "shape": list(a.shape),
                "datatype": "FP32",
                "parameters": {"binary_data_size": a.nbytes},
            }
            for n, a in feeds.items()
        ],
        "outputs": outputs,
    }
    head = json.dumps(header).encode()
    body = head + b"".join(a.astype("<f4").tobytes() for a in feeds.values())
    return body, {
        "Inference-Header-Content-Length": str(len(head)),
        "Content-Type": "application/octet-stream",
    }


async def test_binary_tensors_both_ways(client: httpx.AsyncClient, scenario: Scenario) -> None:
    name = "pose-keypoints3d"  # two inputs: image and points
    m = manifests(scenario.store)[name]
    feeds = random_inputs(m, batch=3, seed=1)
    first, second = (t.name for t in m.outputs[:2])
    body, headers = binary_request(
        feeds, [{"name": second, "parameters": {"binary_data": True}}, {"name": first}]
    )
    r = await client.post(f"/v2/models/{name}/versions/1/infer", content=body, headers=headers)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/octet-stream"
    n = int(r.headers["inference-header-content-length"])
    head = json.loads(r.content[:n])
    assert [o["name"] for o in head["outputs"]] == [second, first]  # the order asked for
    raw, as_json = head["outputs"]
    assert "data" not in raw and raw["parameters"]["binary_data_size"] == len(r.content) - n
    want = reference(scenario.store, name, feeds)
    got_raw = np.frombuffer(r.content[n:], "<f4").reshape(raw["shape"])
    np.testing.assert_allclose(got_raw, want[second], atol=ATOL)
    np.testing.assert_allclose(
        np.asarray(as_json["data"], np.float32).reshape(as_json["shape"]), want[first], atol=ATOL
    )


async def test_a_gzip_body_and_binary_data_output(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    m = manifests(scenario.store)["det"]
    feeds = random_inputs(m, batch=1)
    body = gzip.compress(
        json.dumps(json_body(feeds, parameters={"binary_data_output": True})).encode()
    )
    r = await client.post(
        "/v2/models/det/infer",
        content=body,
        headers={"Content-Encoding": "gzip", "Content-Type": "application/json"},
    )
    assert r.status_code == 200, r.text
    n = int(r.headers["inference-header-content-length"])
    (out,) = json.loads(r.content[:n])["outputs"]
    want = reference(scenario.store, "det", feeds)[out["name"]]
    np.testing.assert_allclose(
        np.frombuffer(r.content[n:], "<f4").reshape(out["shape"]), want, atol=ATOL
    )


def _det_input(shape: list[int] | None = None, **over: Any) -> dict[str, Any]:
    shape = shape or [1, 3, 320, 320]
    return {
        "name": "images",
        "shape": shape,
        "datatype": "FP32",
        "data": [0.0] * int(np.prod(shape)),
        **over,
    }


BAD_REQUESTS = [
    ("/v2/models/nope/infer", {"inputs": [_det_input()]}, 404, "no model 'nope'"),
    ("/v2/models/det/versions/2/infer", {"inputs": [_det_input()]}, 404, "no version '2'"),
    ("/v2/models/det/infer", {"inputs": []}, 400, "at least 1"),
    ("/v2/models/det/infer", {"inputs": [_det_input(datatype="FP64")]}, 400, "is FP32, not FP64"),
    ("/v2/models/det/infer", {"inputs": [_det_input([1, 3, 32, 32])]}, 400, "axis 2 differs"),
    ("/v2/models/det/infer", {"inputs": [_det_input([1, 3, 320])]}, 400, "rank 4"),
    ("/v2/models/det/infer", {"inputs": [_det_input(data=[1.0])]}, 400, "1 values for shape"),
    ("/v2/models/det/infer", {"inputs": [_det_input(data=None)]}, 400, "neither"),
    ("/v2/models/det/infer", {"inputs": [_det_input(name="x")]}, 400, "no input 'x'"),
    ("/v2/models/det/infer", {"inputs": [_det_input()] * 2}, 400, "given twice"),
    (
        "/v2/models/det/infer",
        {"inputs": [{**_det_input(), "shape": ["1", 3, 320, 320]}]},
        400,
        "valid integer",
    ),
    (
        "/v2/models/det/infer",
        {"inputs": [_det_input()], "outputs": [{"name": "nope"}]},
        400,
        "no output 'nope'",
    ),
    (
        "/v2/models/det/infer",
        {"inputs": [_det_input()], "parameters": {"binary_data_output": "yes"}},
        400,
        "true or false",
    ),
    ("/v2/models/pose-keypoints3d/infer", {"inputs": []}, 400, "at least 1"),
]


@pytest.mark.parametrize(("path", "body", "status", "message"), BAD_REQUESTS)
async def test_bad_requests_get_the_protocols_error_body(
    client: httpx.AsyncClient, path: str, body: dict, status: int, message: str
) -> None:
    r = await client.post(path, json=body)
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/json"
    assert message in r.json()["error"], r.json()


async def test_more_malformed_bodies(client: httpx.AsyncClient, scenario: Scenario) -> None:
    det = "/v2/models/det/infer"
    r = await client.post(det, content=b"\xff not json")
    assert r.status_code == 400 and "not JSON" in r.json()["error"]
    inputs = random_inputs(manifests(scenario.store)["pose-keypoints3d"], batch=1)
    r = await client.post(
        "/v2/models/pose-keypoints3d/infer", json=json_body({"image": inputs["image"]})
    )
    assert r.status_code == 400 and "also needs input(s) points" in r.json()["error"]
    body, headers = binary_request(random_inputs(manifests(scenario.store)["det"], 1), [])
    r = await client.post(det, content=body[:-4], headers=headers)
    assert r.status_code == 400 and "binary bytes" in r.json()["error"]
    r = await client.post(
        det, content=body, headers={**headers, "Inference-Header-Content-Length": "x"}
    )
    assert r.status_code == 400 and "Inference-Header-Content-Length" in r.json()["error"]
    r = await client.post(det, content=body, headers={"Content-Encoding": "br"})
    assert r.status_code == 400 and "'br' is not supported" in r.json()["error"]
    too_many = [5, 3, 320, 320]  # the fixture detector batches at most 4
    r = await client.post(det, json={"inputs": [_det_input(too_many)]})
    assert r.status_code == 400 and "at most 4" in r.json()["error"]
    r = await client.get("/v2/models/det/nothing")
    assert r.status_code == 404 and "no v2 endpoint" in r.json()["error"]


async def test_v2_routes_need_the_api_key(client_for: Any) -> None:
    async with client_for(auth={"api_keys": ["k1"]}) as c:
        r = await c.get("/v2/models/det")
        # refused before any route runs, yet in the protocol's form on /v2
        assert r.status_code == 401 and "API key" in r.json()["error"]
        assert r.headers["www-authenticate"].startswith("Bearer")
        r = await c.get("/v2/models/det", headers={"Authorization": "Bearer k1"})
        assert r.status_code == 200 and r.json()["name"] == "det"
        r = await c.get("/v1/models")
        assert r.status_code == 401 and r.headers["content-type"] == "application/problem+json"


async def test_a_body_over_the_limit_is_a_v2_error(client_for: Any) -> None:
    async with client_for(limits={"max_request_bytes": 1024}) as c:
        r = await c.post("/v2/models/det/infer", content=b"{" + b" " * 4096 + b"}")
        assert r.status_code == 413 and "limit" in r.json()["error"]


async def test_not_ready_while_warming_up(scenario: Scenario) -> None:
    gate = threading.Event()
    real = onnx_session_factory(1, 1)

    class Gated:  # the warm-up's model calls wait for the gate
        def __init__(self, path: Path) -> None:
            self.inner = real(path)
            self.inputs, self.outputs = self.inner.inputs, self.inner.outputs

        def run(self, feeds: Any) -> Any:
            gate.wait(10)
            return self.inner.run(feeds)

    app = create_app(make_settings(scenario.store), session_factory=Gated)
    transport = httpx.ASGITransport(app=app)
    client = httpx.AsyncClient(transport=transport, base_url="http://t")
    async with client as c, app.router.lifespan_context(app):
        assert (await c.get("/v2/health/live")).status_code == 200
        assert (await c.get("/v2/health/ready")).status_code == 400
        assert (await c.get("/v2/models/det/ready")).status_code == 400
        index = (await c.post("/v2/repository/index")).json()
        assert {e["state"] for e in index} == {"UNAVAILABLE"}
        assert (await c.post("/v2/repository/index", json={"ready": True})).json() == []
        r = await c.post("/v2/models/det/infer", json={"inputs": [_det_input()]})
        assert r.status_code == 503 and r.headers["retry-after"] == "2"
        assert "warming up" in r.json()["error"]
        gate.set()
        await app.state.runtime.wait_ready()
        assert (await c.get("/v2/health/ready")).status_code == 200


async def test_infer_rows_share_the_detectors_batches_with_pose_requests(
    scenario: Scenario,
) -> None:
    """While the detector is busy, a pose request and a v2 row queue up; they are served in one
    batch (the pose response reports a detector batch of 2)."""
    gate = threading.Event()
    started = threading.Event()
    real = onnx_session_factory(1, 1)

    class HeldDetector:
        def __init__(self, path: Path) -> None:
            self.inner = real(path)
            self.inputs, self.outputs = self.inner.inputs, self.inner.outputs
            self.detector = path.parts[-3] == "det"

        def run(self, feeds: Any) -> Any:
            if self.detector and not gate.is_set():
                started.set()
                gate.wait(10)
            return self.inner.run(feeds)

    # one batch at a time: the two later calls wait in the detector's queue, then share a batch
    settings = make_settings(scenario.store, batching={"warmup": False, "concurrency": 1})
    app = create_app(settings, session_factory=HeldDetector)
    async with running_client(app) as c:
        det = manifests(scenario.store)["det"]
        first = asyncio.ensure_future(
            c.post("/v2/models/det/infer", json=json_body(random_inputs(det, 1)))
        )
        await asyncio.to_thread(started.wait, 10)  # the detector is busy with the first row
        pose = asyncio.ensure_future(
            c.post(
                "/v1/pose",
                files={"rgb": ("a.png", scenario.rgb_png, "image/png")},
                data={"camera": json.dumps(scenario.camera), "pipeline": "test-keypoints2d"},
            )
        )
        row = asyncio.ensure_future(
            c.post("/v2/models/det/infer", json=json_body(random_inputs(det, 1, seed=2)))
        )
        worker = app.state.runtime.workers["det"]
        for _ in range(500):  # both wait in the detector's queue
            if worker.depth == 2:
                break
            await asyncio.sleep(0.01)
        assert worker.depth == 2
        gate.set()
        r_first, r_pose, r_row = await asyncio.gather(first, pose, row)
    assert r_first.status_code == r_row.status_code == 200
    assert r_pose.status_code == 200, r_pose.text
    assert r_pose.json()["batch"]["detector"] == 2
    assert len(r_pose.json()["poses"]) == 1


# --- tritonclient against real servers ---------------------------------------------------------


@pytest.fixture(scope="module")
def fixture_server(scenario: Scenario) -> Iterator[str]:
    with serving(scenario.store, SEXTANT_BATCHING__WARMUP="false") as url:
        yield url


def triton(url: str) -> Any:
    return tritonclient_http.InferenceServerClient(url.removeprefix("http://"))


def triton_infer(
    client: Any, name: str, feeds: dict[str, np.ndarray], *, binary: bool, version: str = ""
) -> dict[str, np.ndarray]:
    inputs = []
    for n, a in feeds.items():
        i = tritonclient_http.InferInput(n, list(a.shape), "FP32")
        i.set_data_from_numpy(a, binary_data=binary)
        inputs.append(i)
    result = client.infer(name, inputs, model_version=version, request_id="t-1")
    response = result.get_response()
    assert response["model_name"] == name and response["id"] == "t-1"
    return {o["name"]: result.as_numpy(o["name"]) for o in response["outputs"]}


@pytest.mark.live
def test_tritonclient_on_the_fixture_store(fixture_server: str, scenario: Scenario) -> None:
    client = triton(fixture_server)
    assert client.is_server_live() and client.is_server_ready()
    assert client.get_server_metadata()["name"] == "sextant"
    index = client.get_model_repository_index()
    names = sorted(e["name"] for e in index)
    assert names == sorted(manifests(scenario.store))
    for name, m in manifests(scenario.store).items():
        assert client.is_model_ready(name) and client.is_model_ready(name, "1")
        meta = client.get_model_metadata(name)
        assert [t["name"] for t in meta["inputs"]] == [t.name for t in m.inputs]
        config = client.get_model_config(name)
        assert config["max_batch_size"] == m.batching.max_batch_size
        feeds = random_inputs(m, batch=2, seed=3)
        want = reference(scenario.store, name, feeds)
        for binary in (True, False):
            got = triton_infer(client, name, feeds, binary=binary, version="1")
            for out in want:
                np.testing.assert_allclose(got[out], want[out], atol=ATOL, rtol=1e-5)
    # a few calls at once: the rows batch together and each gets its own outputs back
    m = manifests(scenario.store)["det"]
    feeds = [random_inputs(m, batch=1, seed=s) for s in range(6)]
    clients = [triton(fixture_server) for _ in feeds]
    results: list[Any] = [None] * len(feeds)

    def call(i: int) -> None:
        results[i] = triton_infer(clients[i], "det", feeds[i], binary=True)

    threads = [threading.Thread(target=call, args=(i,)) for i in range(len(feeds))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    for f, got in zip(feeds, results, strict=True):
        np.testing.assert_allclose(
            got["output0"], reference(scenario.store, "det", f)["output0"], atol=ATOL
        )


@pytest.mark.live
def test_tritonclient_sees_the_protocols_errors(fixture_server: str) -> None:
    client = triton(fixture_server)
    assert not client.is_model_ready("nope")
    with pytest.raises(InferenceServerException) as err:
        client.get_model_metadata("nope")
    assert err.value.status() == "404" and "no model 'nope'" in err.value.message()
    with pytest.raises(InferenceServerException) as err:
        client.get_model_metadata("det", "7")
    assert err.value.status() == "404"
    wrong = tritonclient_http.InferInput("images", [1, 3, 8, 8], "FP32")
    wrong.set_data_from_numpy(np.zeros((1, 3, 8, 8), np.float32))
    with pytest.raises(InferenceServerException) as err:
        client.infer("det", [wrong])
    assert err.value.status() == "400" and "axis 2 differs" in err.value.message()
    typed = tritonclient_http.InferInput("images", [1, 3, 320, 320], "INT32")
    typed.set_data_from_numpy(np.zeros((1, 3, 320, 320), np.int32))
    with pytest.raises(InferenceServerException) as err:
        client.infer("det", [typed])
    assert err.value.status() == "400" and "is FP32, not INT32" in err.value.message()


@pytest.mark.live
@pytest.mark.slow
def test_tritonclient_on_each_bundled_model() -> None:
    with serving(BUNDLED, SEXTANT_BATCHING__WARMUP="false") as url:
        client = triton(url)
        assert client.is_server_ready()
        bundled = manifests(BUNDLED)
        assert {e["name"] for e in client.get_model_repository_index()} == set(bundled)
        assert {"lmo-detector", "lmo-kp2d", "lmo-kp3d"} <= set(bundled)
        for name, m in bundled.items():
            meta = client.get_model_metadata(name)
            assert [(t["name"], t["shape"]) for t in meta["inputs"]] == [
                (t.name, t.shape) for t in m.inputs
            ]
            feeds = random_inputs(m, batch=3, seed=4)
            got = triton_infer(client, name, feeds, binary=True)
            want = reference(BUNDLED, name, feeds)
            assert set(got) == set(want)
            for out in want:
                np.testing.assert_allclose(got[out], want[out], atol=ATOL, rtol=1e-4)
