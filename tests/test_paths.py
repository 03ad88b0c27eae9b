"""The workspace and the MLflow store's project, inside and outside DVC experiments."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from mlfst.paths import repo_root, store_root


def _project(path: Path) -> Path:
    (path / "conf").mkdir(parents=True)
    (path / "dvc.yaml").write_text("stages: {}\n")
    return path


@pytest.fixture
def fresh(monkeypatch: pytest.MonkeyPatch) -> Iterator[pytest.MonkeyPatch]:
    for var in ("MLFST_ROOT", "DVC_ROOT"):
        monkeypatch.delenv(var, raising=False)
    repo_root.cache_clear()
    yield monkeypatch
    repo_root.cache_clear()


def test_a_queued_experiment_works_in_its_copy_and_tracks_in_the_parent(
        tmp_path: Path, fresh: pytest.MonkeyPatch) -> None:
    # what DVC does for `dvc exp run --queue`: the stage runs in a copy under .dvc/tmp/exps/
    # (here from a subfolder, as studies/dvc.yaml's stages do), DVC_ROOT names the parent
    parent = _project(tmp_path / "project")
    copy = _project(parent / ".dvc" / "tmp" / "exps" / "tmpabc")
    (copy / "studies").mkdir()
    fresh.chdir(copy / "studies")
    fresh.setenv("DVC_ROOT", str(parent))
    assert repo_root() == copy.resolve()
    assert store_root() == parent.resolve()


def test_outside_experiments_both_are_the_project(tmp_path: Path,
                                                  fresh: pytest.MonkeyPatch) -> None:
    root = _project(tmp_path / "project")
    fresh.chdir(root)
    assert repo_root() == store_root() == root.resolve()
    # a command started outside the project by `dvc repro` still finds it
    fresh.chdir(tmp_path)
    fresh.setenv("DVC_ROOT", str(root))
    repo_root.cache_clear()
    assert repo_root() == store_root() == root.resolve()


def test_mlfst_root_wins(tmp_path: Path, fresh: pytest.MonkeyPatch) -> None:
    root, other = _project(tmp_path / "a"), _project(tmp_path / "b")
    fresh.chdir(other)
    fresh.setenv("MLFST_ROOT", str(root))
    fresh.setenv("DVC_ROOT", str(other))
    assert repo_root() == store_root() == root.resolve()


def test_a_command_outside_any_project_says_so_in_one_line(
        tmp_path: Path, fresh: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from mlfst.cli import main
    from synthetic import make_flight

    flight = tmp_path / "7.csv"   # a flight with every channel, no --model: the project's default
    make_flight(seed=7)[0].to_csv(flight, index=False)
    fresh.chdir(tmp_path)
    assert main(["monitor", str(flight)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: cannot find the MLF-ST project root from ")
