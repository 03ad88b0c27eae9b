"""Shared fixtures: the composed default configuration and a small synthetic raw dataset."""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Any

import pytest

TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent
if str(TESTS_DIR) not in sys.path:
    sys.path.insert(0, str(TESTS_DIR))

from synthetic import write_dataset  # noqa: E402


@pytest.fixture(scope="session")
def _composed_cfg() -> dict[str, Any]:
    from mlfst.config import as_dict, compose_config

    # conf/ is named explicitly, so composing does not depend on repo_root() or the cwd.
    return as_dict(compose_config(conf_dir=REPO_ROOT / "conf"))


@pytest.fixture
def cfg(_composed_cfg: dict[str, Any]) -> dict[str, Any]:
    """The default configuration (conf/) as plain dicts; a fresh copy per test."""
    return copy.deepcopy(_composed_cfg)


@pytest.fixture
def synthetic_raw(tmp_path: Path) -> Path:
    """raw/flights/1..4.csv on route R1 plus ground test 5 on route A1, and parameters.csv."""
    return write_dataset(tmp_path / "raw", n_flights=4, ground_tests=1)
