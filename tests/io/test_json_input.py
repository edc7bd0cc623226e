"""The one JSON reader: hostile JSON is a typed error naming the field and the path, never a
RecursionError, OverflowError or ValueError."""

from __future__ import annotations

import pytest

from service.errors import CameraError, InputError, ValidationFailed
from service.io.json_input import MAX_DEPTH, MAX_SAFE_INTEGER, load_json


@pytest.mark.parametrize(
    ("text", "where", "message"),
    [
        ("[" * 100_000 + "]" * 100_000, "camera", "more than"),
        ("[" * 900 + "]" * 900, "camera.0.0", "nested deeper"),
        ('{"a": ' * 40 + "1" + "}" * 40, "camera.a.a", "nested deeper"),
        ('{"fx": ' + "9" * 5000 + "}", "camera.fx", "integer out of range"),
        ('{"fx": ' + "9" * 400 + "}", "camera.fx", "integer out of range"),
        ('{"fx": 9007199254740993}', "camera.fx", "integer out of range"),
        ('{"fx": 1e400}', "camera.fx", "out of range for a float64"),
        ('{"fx": -' + "1" * 400 + ".5}", "camera.fx", "out of range for a float64"),
        ('{"fx": NaN}', "camera.fx", "NaN is not a JSON number"),
        ('{"fx": [1, Infinity]}', "camera.fx.1", "Infinity is not a JSON number"),
        ('{"fx": 1, "fx": 2}', "camera.fx", "given twice"),
        ("[" + ",".join(["0"] * 20_000) + "]", "camera", "values"),
        ("{not json", "camera", "not valid JSON"),
    ],
)
def test_hostile_json_is_refused_naming_the_path(text: str, where: str, message: str) -> None:
    with pytest.raises(CameraError, match=message) as info:
        load_json(text, field="camera", error=CameraError)
    assert info.value.field == where
    assert len(info.value.detail) < 300


def test_the_body_names_paths_without_a_prefix_and_its_own_error_types() -> None:
    with pytest.raises(ValidationFailed) as info:
        load_json(
            '{"camera": {"fx": 1e999}}', field="body", path_error=ValidationFailed, path_prefix=""
        )
    assert info.value.field == "camera.fx"
    with pytest.raises(InputError) as unreadable:
        load_json(b"\xff\xfe{}", field="body", path_error=ValidationFailed, path_prefix="")
    assert unreadable.value.field == "body" and not isinstance(unreadable.value, ValidationFailed)


def test_ordinary_json_reads_as_json() -> None:
    value = load_json(
        f'{{"fx": 572.4, "n": -3, "big": {MAX_SAFE_INTEGER}, "l": [1, "a", null, true], '
        '"o": {}}',
        field="f",
    )
    assert value == {
        "fx": 572.4,
        "n": -3,
        "big": MAX_SAFE_INTEGER,
        "l": [1, "a", None, True],
        "o": {},
    }
    nested = "[" * MAX_DEPTH + "]" * MAX_DEPTH
    assert load_json(nested, field="f") is not None
