"""The one error-to-problem mapping: statuses found through the class hierarchy."""

from __future__ import annotations

import json

import pytest

from service import errors as e
from service.api.problems import STATUS_BY_ERROR, problem_for, status_for


@pytest.mark.parametrize(
    "exc,status",
    [
        (e.ImageDecodeError("x"), 400),
        (e.CameraError("x"), 400),
        (e.DepthError("x"), 400),
        (e.UnknownPipeline("x"), 404),
        (e.PayloadTooLarge("x"), 413),
        (e.UnsupportedMediaType("x"), 415),
        (e.ForbiddenURL("x"), 400),
        (e.FetchTimeout("x"), 504),
        (e.ShapeError("x"), 422),
        (e.SolverFailed("x"), 422),
        (e.Overloaded("x"), 503),
        (e.DeadlineExceeded("x"), 504),
        (e.Unauthorized("x"), 401),
        (e.InferenceError("x"), 500),
        (e.ManifestError("x", path="m.json"), 500),
        (ValueError("x"), 500),
    ],
)
def test_status_by_class(exc: Exception, status: int) -> None:
    assert status_for(exc)[0] == status


def test_a_new_subclass_inherits_its_parents_status() -> None:
    class TooBlurry(e.ImageDecodeError):
        pass

    assert TooBlurry not in STATUS_BY_ERROR
    assert status_for(TooBlurry("blurred")) == (400, "unreadable-image")


def test_problem_body_and_headers() -> None:
    r = problem_for(e.Overloaded("queue full", retry_after_s=3))
    body = json.loads(r.body)
    assert r.status_code == 503 and r.headers["retry-after"] == "3"
    assert r.media_type == "application/problem+json"
    assert body == {
        "type": "/problems/overloaded",
        "title": "Service overloaded",
        "status": 503,
        "detail": "queue full",
    }
    r = problem_for(e.CameraError("camera.fx must be > 0", field="camera.fx"))
    assert json.loads(r.body)["field"] == "camera.fx"


def test_unmapped_errors_are_500_without_internals(caplog: pytest.LogCaptureFixture) -> None:
    r = problem_for(RuntimeError("secret internals"))
    body = json.loads(r.body)
    assert r.status_code == 500 and "secret" not in body["detail"]
    assert any("unhandled" in rec.message for rec in caplog.records)
