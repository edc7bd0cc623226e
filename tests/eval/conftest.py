"""The synthetic BOP dataset (``tests.eval.synthetic_bop``), written once per test module."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.eval.synthetic_bop import write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("bop"))
