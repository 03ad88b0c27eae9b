"""Shared fixtures: the composed default configuration, a small synthetic raw dataset, the tiny
trained checkpoint, the tuning project, and the PostgreSQL and MLflow servers (one of each per
test session, or per pytest-xdist worker that needs it)."""

from __future__ import annotations

import copy
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent
if str(TESTS_DIR) not in sys.path:
    sys.path.insert(0, str(TESTS_DIR))

# Bytecode is written during the tests, whatever the shell says: the suite starts over a hundred
# Python processes (every `mlfst` stage of a tiny `dvc repro`, dvc itself, tuning workers, DDP
# ranks, `mlflow server`), and with PYTHONDONTWRITEBYTECODE set and `make install --no-compile`
# each of them compiled torch, Lightning and MLflow from source again (about 15 s of CPU each,
# measured: BENCHMARKS.md, "Test suite"). __pycache__/ is git-ignored.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
sys.dont_write_bytecode = False
# One thread per OpenMP / BLAS pool in the test processes and what they start, unless the shell
# chose: the fits here are tiny, where a second thread costs more than it gains, and two
# runtimes (torch's and scikit-learn's OpenMP) spinning beside each other on the 2 shared cores
# made a small boosting test (nine models of 100 iterations on 400 rows) take 70 s in the
# one-process fast tier; alone it took 11 s with two threads and 3.5 s with one. Set before
# numpy loads its BLAS.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from synthetic import write_dataset  # noqa: E402

# The longest test files (measured: BENCHMARKS.md, "Test suite"), longest first. Under pytest-xdist
# (`make test`: --dist loadfile --no-loadscope-reorder) files are handed to the workers in
# collection order, so these start first and the short files fill in around them; a file not
# named here keeps its place after them. Only the order changes, never what runs.
LONGEST_FIRST = (
    "test_pipeline_e2e.py",
    "test_tune.py",
    "test_team.py",
    "test_ddp.py",
    "test_serving.py",
)


def pytest_configure(config: pytest.Config) -> None:
    """Under pytest-xdist, each worker's torch gets its share of the cores: two workers of
    torch's default (every core) on two cores would each wait on the other's threads."""
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        import torch

        torch.set_num_threads(max(1, (os.cpu_count() or 1) // int(workers)))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    # a stable sort on the file alone: each file's tests keep their order
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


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


@pytest.fixture(autouse=True)
def _restore_threads() -> Iterator[None]:
    """A test that sets torch's global thread count (load_predictor(threads=1) does) gives it
    back."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def ckpt(_composed_cfg: dict[str, Any], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny MLF-ST checkpoint (helpers.tiny_checkpoint), trained on one thread once per test
    session; tests only read it."""
    import torch

    from helpers import tiny_checkpoint

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return tiny_checkpoint(_composed_cfg, tmp_path_factory.mktemp("tiny"))
    finally:
        torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def tune_root(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A project root (MLFST_ROOT) with conf/ and the prepare, label and split outputs of six
    synthetic flights: what `mlfst tune` trains on."""
    import os
    import shutil

    from mlfst.config import as_dict, compose_config
    from mlfst.data import labels, prepare, split
    from mlfst.paths import repo_root

    root = tmp_path_factory.mktemp("tune_root")
    shutil.copytree(REPO_ROOT / "conf", root / "conf", ignore=shutil.ignore_patterns("tuned.yaml"))
    write_dataset(root / "data" / "raw", n_flights=6)
    old = os.environ.get("MLFST_ROOT")
    os.environ["MLFST_ROOT"] = str(root)
    repo_root.cache_clear()
    try:
        cfg = as_dict(compose_config())
        prepare.run(cfg)
        labels.run(cfg)
        split.run(cfg)
        yield root
    finally:
        if old is None:
            os.environ.pop("MLFST_ROOT", None)
        else:
            os.environ["MLFST_ROOT"] = old
        repo_root.cache_clear()


MLFLOW_VARS = ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI", "MLFLOW_TRACKING_USERNAME",
               "MLFLOW_TRACKING_PASSWORD")


@pytest.fixture(scope="session", autouse=True)
def _no_mlflow_server_from_the_shell() -> None:
    """Tests use the project's (temporary) store, never a server the shell points at."""
    import os

    for name in MLFLOW_VARS:
        os.environ.pop(name, None)


@pytest.fixture(autouse=True)
def _own_mlflow_store(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """No test sees another's MLflow variables (a test that sets them uses monkeypatch), nor
    the tracking and registry URIs an earlier test set in this process (mlflow.set_*_uri keep
    them in module globals: a client made later without a registry URI would look for
    registered models in that earlier test's store)."""
    import os

    from mlflow.tracking._model_registry import utils as registry
    from mlflow.tracking._tracking_service import utils as tracking_service

    for name in MLFLOW_VARS:
        monkeypatch.delenv(name, raising=False)
    yield
    for name in MLFLOW_VARS:
        os.environ.pop(name, None)
    tracking_service._tracking_uri = None
    registry._registry_uri = None


@pytest.fixture(scope="session")
def postgres() -> Iterator[Any]:
    """A PostgreSQL 15 server of this test session (tests/services.py), on a loopback port.

    Skipped where PostgreSQL is not installed, except in CI (CI=true), where .ci/run installs
    it and its absence is a failure.
    """
    import os

    import services

    if services.pg_bindir() is None:
        if os.environ.get("CI"):
            pytest.fail("PostgreSQL is not installed: .ci/run installs postgresql")
        pytest.skip("PostgreSQL is not installed (apt-get install postgresql)")
    with services.postgres_server() as pg:
        yield pg


@pytest.fixture(scope="session")
def mlflow_server(postgres: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """`mlflow server --app-name basic-auth` on the session's PostgreSQL; .env() gives a
    client's variables (URI, user, password)."""
    import services

    with services.mlflow_server(postgres, tmp_path_factory.mktemp("mlflow_server")) as server:
        yield server
