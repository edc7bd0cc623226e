"""Every kind in the registry: its fixture model meets its contract, and the docs' table agrees."""

from __future__ import annotations

import json
import re
from pathlib import Path

import onnx
import pytest

from service.kinds.registry import KINDS, DetectorKind, Kind
from service.store.contracts import keypoint_count
from service.store.loader import load_model, onnx_session_factory
from service.testing.stores import Scenario, write_detector

FACTORY = onnx_session_factory(1, 1)
DOC = Path(__file__).parents[2] / "docs/model-contracts.md"


@pytest.fixture(scope="module")
def fixture_models(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Kind -> folder of a fixture model of that kind: the fixture store's models, plus its
    detector in the end-to-end and the ssd forms (``write_detector``, as the stores of
    tests/api/test_end2end_detector.py and tests/kinds/test_ssd.py have it)."""
    root = tmp_path_factory.mktemp("kinds")
    e2e = write_detector(root / "det-end2end", "end2end")
    ssd = write_detector(root / "det-ssd", "ssd")
    folders: dict[str, Path] = {}
    for folder in [*sorted((scenario.store / "models").iterdir()), e2e, ssd]:
        kind = json.loads((folder / "manifest.json").read_text())["kind"]
        folders.setdefault(kind, folder)
    return folders


def _ranks(values: list[onnx.ValueInfoProto]) -> dict[str, int]:
    return {v.name: len(v.type.tensor_type.shape.dim) for v in values}


@pytest.mark.parametrize("name", list(KINDS))
def test_the_fixture_model_of_each_kind_meets_its_contract(
    name: str, fixture_models: dict[str, Path], scenario: Scenario
) -> None:
    assert name in fixture_models, f"no fixture model of kind {name!r} (service/testing/stores.py)"
    kind = KINDS[name]
    # load_model checks the manifest against the kind's contract and against the graph
    model = load_model(fixture_models[name], FACTORY)
    assert model.manifest.kind == kind.name == name and model.manifest.role == kind.role
    graph = onnx.load(str(model.path)).graph
    c = kind.contract
    assert _ranks(list(graph.input)) == dict(c.inputs)
    outputs = _ranks(list(graph.output))
    if c.single_output_rank is not None:
        assert list(outputs.values()) == [c.single_output_rank]
    else:
        declared = {**c.outputs, **c.optional_outputs}
        assert set(c.outputs) <= set(outputs) <= set(declared)
        assert outputs == {n: declared[n] for n in outputs}
    objects = json.loads((scenario.store / "objects/test/objects.json").read_text())["objects"]
    k = len(objects[0]["keypoints_mm"])
    assert keypoint_count(model.manifest) == (k if kind.keypoints is not None else None)


@pytest.mark.parametrize("name", list(KINDS))
def test_each_kind_fits_the_batch_functions(name: str) -> None:
    """What DetectorBatch and PoseBatch feed: ``images``; ``image`` and depth ``points``, and
    ``points_uv`` to a model of a points kind that declares it."""
    kind = KINDS[name]
    c = kind.contract
    if isinstance(kind, DetectorKind):
        assert dict(c.inputs) == {"images": 4} and not c.needs_depth and kind.keypoints is None
    else:
        assert c.inputs.get("image") == 4 and set(c.inputs) <= {"image", "points"}
        assert c.needs_depth or "points" not in c.inputs
        assert set(c.optional_inputs) <= ({"points_uv"} if "points" in c.inputs else set())
        assert c.single_output_rank is None
    if kind.keypoints is not None:
        assert kind.keypoints.axis < c.outputs[kind.keypoints.output]


_ROW = re.compile(r"^\| `(\w+)` \| (\w+) \| (.+) \| (.+) \| (yes|no) \| (.+) \|$")
_TENSOR = re.compile(r"`([\w*]+)` `\[([^\]]+)\]`( \(optional\))?")
_K = re.compile(r"^`(\w+)` axis (\d+)(?: / (\d+))?$")


def _doc_rows() -> dict[str, tuple[object, ...]]:
    """The kinds table of docs/model-contracts.md, each row as ``_described`` gives it."""
    section = DOC.read_text(encoding="utf-8").split("## Kinds at a glance", 1)[1]
    section = section.split("\n## ", 1)[0]
    rows: dict[str, tuple[object, ...]] = {}
    for line in section.splitlines():
        m = _ROW.match(line)
        if m is None:
            continue
        name, role, inputs, outputs, depth, k_cell = m.groups()
        ins = {n: (len(dims.split(",")), bool(opt)) for n, dims, opt in _TENSOR.findall(inputs)}
        outs = {n: (len(dims.split(",")), bool(opt)) for n, dims, opt in _TENSOR.findall(outputs)}
        k = _K.match(k_cell)
        axis = (k[1], int(k[2]), int(k[3] or 1)) if k else None
        assert k or k_cell == "—", f"K cell {k_cell!r} of {name}"
        rows[name] = (role, ins, outs, depth == "yes", axis)
    return rows


def _described(kind: Kind) -> tuple[object, ...]:
    c = kind.contract
    ins = {n: (r, False) for n, r in c.inputs.items()}
    ins |= {n: (r, True) for n, r in c.optional_inputs.items()}
    outs = {n: (r, False) for n, r in c.outputs.items()}
    outs |= {n: (r, True) for n, r in c.optional_outputs.items()}
    if c.single_output_rank is not None:
        outs["*"] = (c.single_output_rank, False)
    ka = kind.keypoints
    axis = (ka.output, ka.axis, ka.per_keypoint) if ka is not None else None
    return (kind.role, ins, outs, c.needs_depth, axis)


def test_the_docs_kinds_table_is_the_registry() -> None:
    rows = _doc_rows()
    assert list(rows) == list(KINDS)
    for name, kind in KINDS.items():
        assert rows[name] == _described(kind), name
