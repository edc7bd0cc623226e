"""Tests of ``sextant eval`` (service.eval.cli) and the HTTP estimator over a mock transport."""

from __future__ import annotations

import argparse
import io
import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from service.client import Timings
from service.errors import (
    GeometryError,
    InferenceError,
    InputError,
    UnknownPipeline,
    ValidationFailed,
)
from service.eval.bop_io import read_results_csv, write_results_csv
from service.eval.cli import add_eval_parser
from service.eval.estimators import EstimatorUnavailable, http_estimator
from tests.eval.synthetic_bop import GTS, perfect_rows


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="sextant")
    add_eval_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["eval", *argv])
    return int(args.func(args))


def test_score_round_trips_a_results_file(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    res = tmp_path / "res.csv"
    write_results_csv(res, perfect_rows())
    out = tmp_path / "out"
    assert run_cli(["--score", str(res), "--dataset", str(dataset), "--out", str(out)]) == 0
    scores = json.loads((out / "scores.json").read_text())
    assert scores["bop19"]["AR"] == pytest.approx(1.0)
    assert scores["bop19"]["vsd_available"] is True
    assert scores["speed"]["images_timed"] == 3
    assert (out / "report.md").exists() and (out / "curves" / "obj_000001.png").exists()
    assert "| **mean** |" in capsys.readouterr().out
    # The scored file is untouched and reads back to the same rows.
    again = read_results_csv(res)
    assert [(r.scene_id, r.im_id, r.obj_id, r.score) for r in again] == [
        (r.scene_id, r.im_id, r.obj_id, r.score) for r in perfect_rows()
    ]


def test_score_with_targets_file_and_no_vsd(dataset: Path, tmp_path: Path) -> None:
    res = tmp_path / "res.csv"
    write_results_csv(res, perfect_rows()[:1])
    tg = tmp_path / "targets.json"
    tg.write_text(
        json.dumps(
            [
                {"scene_id": 1, "im_id": 0, "obj_id": 1, "inst_count": 1},
                {"scene_id": 1, "im_id": 0, "obj_id": 2, "inst_count": 1},
            ]
        )
    )
    out = tmp_path / "out"
    argv = [
        "--score",
        str(res),
        "--dataset",
        str(dataset),
        "--targets",
        str(tg),
        "--out",
        str(out),
        "--no-vsd",
    ]
    assert run_cli(argv) == 0
    bop = json.loads((out / "scores.json").read_text())["bop19"]
    assert bop["AR_MSSD"] == pytest.approx(0.5)
    assert bop["AR_VSD"] is None


def test_usage_and_data_errors(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_cli(["--dataset", str(dataset)]) == 2
    assert run_cli(["--dataset", str(tmp_path / "nope"), "--score", "x.csv"]) == 2
    assert "dataset folder not found" in capsys.readouterr().err


def _pose_body(poses: list[dict[str, Any]], **timings_ms: float) -> dict[str, Any]:
    """A /v1/pose response as the service sends it."""
    return {
        "request_id": "r1",
        "pipeline": {"name": "lmo", "version": "1", "detector": "d", "pose_model": "p",
                     "kind": "keypoints2d"},
        "image": {"width": 4, "height": 3},
        "poses": poses,
        "timings_ms": timings_ms,
        "batch": {"detector": 1, "pose": [1] * len(poses)},
    }  # fmt: skip


def _pose(obj_id: int, confidence: float, R: np.ndarray, t_m: np.ndarray) -> dict[str, Any]:
    return {
        "object_id": obj_id,
        "object_name": f"obj_{obj_id:06d}",
        "confidence": confidence,
        "detection_score": confidence,
        "bbox_xyxy": [0.0, 0.0, 2.0, 2.0],
        "rotation": R.tolist(),
        "translation_m": t_m.tolist(),
        "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
        "cuboid_px": [[1.0, 1.0]] * 9,
        "solver": {"method": "pnp", "inliers": 9, "refined": False},
    }


def _pose_server(seen: list[httpx.Request]) -> httpx.MockTransport:
    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        g = GTS[0]
        body = _pose_body([_pose(g.obj_id, 0.75, g.R, g.t / 1000.0)], detect=1.5, total=4.0)
        return httpx.Response(200, json=body)

    return httpx.MockTransport(handler)


def _timings(**ms: float) -> dict[str, float]:
    """Every stage of the client's ``Timings``, 0 unless given."""
    return {f.name: ms.get(f.name, 0.0) for f in fields(Timings)}


def test_http_estimator_posts_multipart_and_converts_to_mm() -> None:
    seen: list[httpx.Request] = []
    est = http_estimator(
        "http://sextant.test/", pipeline="lmo", api_key="k", transport=_pose_server(seen)
    )
    depth_png = b"\x89PNG\r\n\x1a\ndd"
    out = est(
        b"\x89PNG\r\n\x1a\nxx",
        depth_png,
        {"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5, "depth_scale": 1.0},
    )
    (e,) = out
    np.testing.assert_allclose(e.t_cam_from_obj_mm, GTS[0].t)
    assert e.score == 0.75 and e.timings_ms == _timings(detect=1.5, total=4.0)
    req = seen[0]
    assert req.url.path == "/v1/pose" and req.headers["Authorization"] == "Bearer k"
    body = req.content.decode("latin-1")
    assert 'name="rgb"; filename="image.png"' in body and "image/png" in body
    assert 'name="depth"; filename="depth.png"' in body
    assert 'name="pipeline"' in body and '"fx": 1.0' in body


def test_http_estimator_sends_the_refine_option_only_when_given() -> None:
    seen: list[httpx.Request] = []
    png = b"\x89PNG\r\n\x1a\nxx"
    camera = {"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5}
    http_estimator("http://sextant.test/", transport=_pose_server(seen))(png, png, camera)
    http_estimator("http://sextant.test/", transport=_pose_server(seen), refine="none")(
        png, png, camera
    )
    unset, said = (r.content.decode("latin-1") for r in seen)
    assert 'name="refine"' not in unset  # the pipeline's default
    assert 'name="refine"\r\n\r\nnone' in said


def test_http_estimator_sends_npy_depth_as_npy() -> None:
    seen: list[httpx.Request] = []
    est = http_estimator("http://sextant.test", transport=_pose_server(seen))
    buf = io.BytesIO()
    np.save(buf, np.full((3, 4), 0.6, np.float32))
    est(b"\x89PNG\r\n\x1a\nxx", buf.getvalue(), {"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5})
    body = seen[0].content.decode("latin-1")
    head = 'name="depth"; filename="depth.npy"\r\nContent-Type: application/octet-stream\r\n'
    assert head + "\r\n\x93NUMPY" in body


@pytest.mark.parametrize(
    "status,problem_type,error",
    [
        (422, "/problems/pose-not-solved", GeometryError),
        (422, "/problems/validation", ValidationFailed),
        (404, "/problems/unknown-pipeline", UnknownPipeline),
        (401, "/problems/unauthorized", InputError),
        (500, "/problems/inference-failed", InferenceError),
    ],
)
def test_http_estimator_maps_errors(status: int, problem_type: str, error: type) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        body = {"type": problem_type, "title": "t", "status": status, "detail": "too few inliers"}
        return httpx.Response(status, json=body)

    est = http_estimator("http://sextant.test", transport=httpx.MockTransport(handler))
    with pytest.raises(error, match="too few inliers") as info:
        est(b"\xff\xd8x", None, {"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5})
    assert type(info.value) is error  # not a geometry error for a validation failure


def test_http_estimator_stops_when_the_service_is_down() -> None:
    def down(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused")

    est = http_estimator("http://sextant.test", transport=httpx.MockTransport(down))
    with pytest.raises(EstimatorUnavailable):
        est(b"x", None, {})

    def junk(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200, json={"poses": []})

    est = http_estimator("http://sextant.test", transport=httpx.MockTransport(junk))
    with pytest.raises(InferenceError, match="unexpected response"):
        est(b"x", None, {})


def test_cli_url_run_end_to_end(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[httpx.Request] = []
    import service.eval.cli as eval_cli

    real = eval_cli.http_estimator
    monkeypatch.setattr(
        eval_cli,
        "http_estimator",
        lambda url, **kw: real(url, **{**kw, "transport": _pose_server(seen)}),
    )
    out = tmp_path / "out"
    assert (
        run_cli(
            [
                "--dataset",
                str(dataset),
                "--url",
                "http://sextant.test",
                "--out",
                str(out),
                "--no-vsd",
            ]
        )
        == 0
    )
    assert len(seen) == 3
    assert len(read_results_csv(out / "results.csv")) == 3
    scores = json.loads((out / "scores.json").read_text())
    assert scores["speed"]["stage_median_ms"] == _timings(detect=1.5, total=4.0)
    assert scores["per_object"]["1"]["n_targets"] == 3


def test_inprocess_run_on_a_missing_store_is_a_usage_error(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--dataset", str(dataset), "--pipeline", "lmo", "--store", str(tmp_path / "nope")]
    assert run_cli([*argv, "--out", str(tmp_path / "out")]) == 2
    assert "sextant eval:" in capsys.readouterr().err


def test_http_estimator_retries_overload() -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        if len(calls) < 3:
            return httpx.Response(503, headers={"Retry-After": "0"}, json={"detail": "busy"})
        return httpx.Response(200, json=_pose_body([]))

    est = http_estimator("http://sextant.test", transport=httpx.MockTransport(handler))
    assert est(b"x", None, {}) == []
    assert len(calls) == 3
