"""`mlfst repro`: its phases against dvc.yaml's DAG, and its arms as real processes side by side
(the whole run on a tiny project: tests/test_pipeline_e2e.py, whose fixture runs it)."""

from __future__ import annotations

import functools
import io
import operator
import sys
import time
from pathlib import Path

import yaml

from mlfst import repro

ROOT = Path(__file__).resolve().parents[1]


def _stages() -> dict[str, dict]:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def _paths(entries: list) -> set[str]:
    return {str(e if isinstance(e, str) else next(iter(e))) for e in entries or []}


def _outs(stage: dict) -> set[str]:
    return _paths(stage.get("outs", [])) | _paths(stage.get("metrics", [])) | _paths(
        stage.get("plots", []))


def _upstream(name: str, stages: dict[str, dict]) -> set[str]:
    """Every stage whose outputs `name` reads, directly or not."""
    producer = {out: s for s, st in stages.items() for out in _outs(st)}
    found, todo = set(), [name]
    while todo:
        for dep in _paths(stages[todo.pop()].get("deps", [])):
            if dep in producer and producer[dep] not in found:
                found.add(producer[dep])
                todo.append(producer[dep])
    return found


def test_the_phases_run_every_stage_after_what_it_reads() -> None:
    stages = _stages()
    first = {s for arm in repro.PHASES[0] for s in arm}
    done = first | set().union(*(_upstream(s, stages) for s in first))
    for phase in repro.PHASES[1:-1]:
        for arm in phase:
            made = set(done)
            for stage in arm:
                missing = _upstream(stage, stages) - made
                assert not missing, f"{stage} runs before {missing}"
                made.add(stage)
        done |= {s for arm in phase for s in arm}
    assert done == set(stages), f"no phase runs {set(stages) - done}"
    assert repro.PHASES[-1] == ((),)   # the plain `dvc repro` that checks what is left


def test_arms_side_by_side_never_write_what_the_other_reads_or_writes() -> None:
    stages = _stages()
    def writes(arm: tuple[str, ...]) -> set[str]:
        return set().union(*(_outs(stages[s]) for s in arm))

    def touches(arm: tuple[str, ...]) -> set[str]:
        return writes(arm) | set().union(*(_paths(stages[s].get("deps")) for s in arm))

    for phase in repro.PHASES:
        for arm in phase:
            for other in phase:
                if other is not arm:
                    assert not writes(arm) & touches(other), (arm, other)


def test_side_by_side_only_for_single_threaded_single_process_trainings() -> None:
    cfg = {"train": {"num_threads": 1}, "trainer": {"devices": 1, "num_nodes": 1}}
    assert repro.side_by_side(cfg)
    assert not repro.side_by_side({**cfg, "train": {"num_threads": 2}})
    assert not repro.side_by_side({**cfg, "trainer": {"devices": 2, "num_nodes": 1}})


def test_an_arm_beside_another_reproduces_its_stages_one_by_one() -> None:
    assert repro.arm_commands(("label",), first=True) == [["dvc", "repro", "label"]]
    assert repro.arm_commands((), first=False) == [["dvc", "repro"]]
    assert repro.arm_commands(("split", "train"), first=False) == [
        ["dvc", "--quiet", "--wait-for-lock", "repro", "--single-item", "split"],
        ["dvc", "--quiet", "--wait-for-lock", "repro", "--single-item", "train"]]


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_arms_run_side_by_side_with_their_lines_named() -> None:
    out = io.StringIO()
    # each arm waits for the other's file: only side by side can both end
    a, b = (Path(f"/tmp/mlfst-arm-{time.monotonic_ns()}-{k}") for k in "ab")
    wait = "import pathlib,sys,time\nfor _ in range(200):\n    " \
           "if pathlib.Path(sys.argv[1]).exists(): break\n    time.sleep(0.05)\nelse: sys.exit(3)"
    arms = [[_py(f"import pathlib; pathlib.Path({str(a)!r}).touch()"),
             [*_py(wait), str(b)], _py("print('a done\\r', end=''); print('bar 1\\rbar 2')")],
            [_py(f"import pathlib; pathlib.Path({str(b)!r}).touch()"), [*_py(wait), str(a)],
             _py("print('b done')")]]
    try:
        assert repro.run_phase(arms, ["one", "two"], out) == 0
    finally:
        a.unlink(missing_ok=True)
        b.unlink(missing_ok=True)
    lines = out.getvalue().splitlines()
    assert "[one] bar 2" in lines and "[two] b done" in lines
    assert not any("bar 1" in line or "a done" in line for line in lines)  # a bar's passing states


def test_the_first_failure_stops_the_other_arm_and_is_the_status() -> None:
    out = io.StringIO()
    start = time.monotonic()
    status = repro.run_phase([[_py("import time; time.sleep(60)"), _py("print('never')")],
                              [_py("import sys; print('broken'); sys.exit(4)")]],
                             ["slow", "bad"], out)
    assert status == 4
    assert time.monotonic() - start < 30          # the sleeping arm was stopped, not waited for
    text = out.getvalue()
    assert "[bad] broken" in text and "failed (exit 4)" in text and "never" not in text


def test_the_dvc_beside_this_python_runs_the_stages() -> None:
    # `mlfst repro` run from the project's .venv without it on PATH still finds its dvc
    assert Path(repro.dvc_command()) == Path(sys.executable).with_name("dvc")


def _study_stages() -> dict[str, dict]:
    return yaml.safe_load((ROOT / repro.STUDIES).read_text())["stages"]


def test_the_studies_read_only_the_pipelines_outputs_never_each_others() -> None:
    # what lets `study_phases` put any two studies side by side; the report reads them all
    for name, stage in _study_stages().items():
        deps = _paths(stage.get("do", stage).get("deps"))
        reads_studies = {d for d in deps if d.startswith("studies/")}
        assert bool(reads_studies) == (name == "report"), (name, reads_studies)


def test_every_study_runs_once_in_two_arms_of_about_equal_cost_then_the_report() -> None:
    listed = repro.listed_stages(repro.STUDIES, repro.dvc_command())   # DVC's own expansion
    params = yaml.safe_load((ROOT / "params.yaml").read_text())

    def items(foreach: list | str) -> list:   # a list, or "${a.b}" of params.yaml
        return foreach if isinstance(foreach, list) else functools.reduce(
            operator.getitem, foreach.strip("${}").split("."), params)

    assert len(listed) == 1 + sum(len(items(st["foreach"])) for st in _study_stages().values()
                                  if "foreach" in st)
    arms, last = repro.study_phases(listed)
    assert last == ((),)                           # the plain `dvc repro` runs the report
    assert sorted(s for arm in arms for s in arm) == sorted(s for s in listed
                                                            if not s.endswith(":report"))
    costs = [sum(map(repro.study_cost, arm)) for arm in arms]
    assert len(arms) == 2 and abs(costs[0] - costs[1]) <= max(repro.STUDY_COST.values())
    assert repro.study_cost("studies/dvc.yaml:leave_out@speed=12") == 3
    assert repro.study_cost("studies/dvc.yaml:seed@1") == 1
    assert repro.arm_commands((), first=False, target=repro.STUDIES) == [
        ["dvc", "repro", "studies/dvc.yaml"]]


def test_the_cheaper_arm_takes_the_next_study() -> None:
    stages = ["s:seed@1", "s:leave_out@a", "s:seed@2", "s:leave_out@b", "s:leave_out@c",
              "s:single_task@x", "s:report"]
    arms, _ = repro.study_phases(stages)
    assert arms == (("s:leave_out@a", "s:leave_out@c"),
                    ("s:leave_out@b", "s:seed@1", "s:seed@2", "s:single_task@x"))


def test_an_arms_lines_are_named_by_the_stage_running() -> None:
    arm = repro.arm_commands(("windows", "studies/dvc.yaml:seed@1"), first=False)
    assert [repro.line_label("portable-train", cmd) for cmd in arm] == ["windows", "seed@1"]
    assert repro.line_label("label", ["dvc", "repro", "label"]) == "label"
