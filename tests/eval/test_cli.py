"""Tests of ``sextant eval`` (service.eval.cli) and the HTTP estimator over a mock transport."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.errors import GeometryError
from service.eval.bop_io import read_results_csv, write_results_csv
from service.eval.cli import add_eval_parser
from service.eval.estimators import EstimatorUnavailable, http_estimator, inprocess_estimator
from tests.eval.synthetic_bop import GTS, perfect_rows, write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("bop"))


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


def _pose_server(seen: list[httpx.Request]) -> httpx.MockTransport:
    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        g = GTS[0]
        return httpx.Response(
            200,
            json={
                "poses": [
                    {
                        "object_id": g.obj_id,
                        "confidence": 0.75,
                        "rotation": g.R.tolist(),
                        "translation_m": (g.t / 1000.0).tolist(),
                    }
                ],
                "timings_ms": {"detect": 1.5, "total": 4.0},
            },
        )

    return httpx.MockTransport(handler)


def test_http_estimator_posts_multipart_and_converts_to_mm() -> None:
    seen: list[httpx.Request] = []
    est = http_estimator(
        "http://sextant.test/", pipeline="lmo", api_key="k", transport=_pose_server(seen)
    )
    out = est(
        b"\x89PNG\r\n\x1a\nxx",
        b"depth",
        {"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5, "depth_scale": 1.0},
    )
    (e,) = out
    np.testing.assert_allclose(e.t_cam_from_obj_mm, GTS[0].t)
    assert e.score == 0.75 and e.timings_ms == {"detect": 1.5, "total": 4.0}
    req = seen[0]
    assert req.url.path == "/v1/pose" and req.headers["X-API-Key"] == "k"
    body = req.content.decode("latin-1")
    assert 'name="rgb"; filename="image.png"' in body and "image/png" in body
    assert 'name="depth"' in body and 'name="pipeline"' in body and '"fx": 1.0' in body


def test_http_estimator_maps_errors() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(422, json={"title": "Solver failed", "detail": "too few inliers"})

    est = http_estimator("http://sextant.test", transport=httpx.MockTransport(handler))
    with pytest.raises(GeometryError, match="too few inliers"):
        est(b"\xff\xd8x", None, {"fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5})

    def down(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused")

    est = http_estimator("http://sextant.test", transport=httpx.MockTransport(down))
    with pytest.raises(EstimatorUnavailable):
        est(b"x", None, {})


def test_cli_url_run_end_to_end(
    dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[httpx.Request] = []
    import service.eval.estimators as estimators

    real = estimators.http_estimator
    monkeypatch.setattr(
        estimators,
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
    assert scores["speed"]["stage_median_ms"] == {"detect": 1.5, "total": 4.0}
    assert scores["per_object"]["1"]["n_targets"] == 3


def test_inprocess_estimator_reports_missing_module(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "service.pipeline.inprocess", None)  # import fails
    with pytest.raises(EstimatorUnavailable, match="--url"):
        inprocess_estimator("model_store", "lmo")


def test_http_estimator_retries_overload() -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(1)
        if len(calls) < 3:
            return httpx.Response(503, headers={"Retry-After": "0"}, json={"detail": "busy"})
        return httpx.Response(200, json={"poses": [], "timings_ms": {}})

    est = http_estimator("http://sextant.test", transport=httpx.MockTransport(handler))
    assert est(b"x", None, {}) == []
    assert len(calls) == 3
