"""`mlfst repro` (`make repro`): every stage of dvc.yaml, as `dvc repro` runs them, with the
pipeline's two independent arms side by side, one per core.

`dvc dag` shows the arms: leave one value out (leave-out-train, leave-out) needs only
data/labelled, and portable-train only that and data/splits; evaluate needs leave-out and train.
So after prepare and label, one arm runs leave-out-train and leave-out while the other runs
split, windows, train and portable-train; then evaluate runs alone, its baselines fitting on both
cores. DVC runs a stage's command outside its repository lock (each stage's own inputs and
outputs stay locked), so two `dvc --wait-for-lock repro` processes can share one project. Each
training is one single-threaded process (`train.num_threads: 1`), so it gives the weights it
gives alone, and no figure depends on what ran beside it. The last phase is a plain `dvc repro`:
a stage no phase names runs there, and it says when nothing is left.

`mlfst repro --studies` (`make studies`) then runs studies/dvc.yaml the same way: its studies
read only the pipeline's outputs, never each other's, so they run in two arms of about equal
cost (`study_phases`), then the report alone.
"""

from __future__ import annotations

import io
import subprocess
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

# The phases, each a few arms side by side; an arm is stages in order. The first phase makes
# what both arms read; `()` is the plain `dvc repro` of the whole DAG.
Arm = tuple[str, ...]
PHASES: tuple[tuple[Arm, ...], ...] = (
    (("label",),),
    (("leave-out-train", "leave-out"), ("split", "windows", "train", "portable-train")),
    # alone: its baselines fit on both cores (beside a training it took 1.5 times as long)
    (("evaluate",),),
    ((),),
)


STUDIES = "studies/dvc.yaml"
# A leave-one-value-out study trains a model and fits every baseline on its split: about three
# times a single-task model or a seed, which only train (BENCHMARKS, "`make studies`").
STUDY_COST = {"leave_out": 3}


def study_cost(stage: str) -> int:
    """The relative cost of a study stage named as `dvc stage list` names it
    (`studies/dvc.yaml:leave_out@speed=12`)."""
    return STUDY_COST.get(stage.split(":")[-1].split("@")[0], 1)


def study_phases(stages: Sequence[str]) -> tuple[tuple[Arm, ...], ...]:
    """The studies but the report in two arms, each next study to the cheaper arm (the costly
    first), then the plain `dvc repro` of studies/dvc.yaml, which runs the report."""
    arms: list[list[str]] = [[], []]
    for stage in sorted((s for s in stages if not s.endswith(":report")), key=study_cost,
                        reverse=True):
        min(arms, key=lambda arm: sum(map(study_cost, arm))).append(stage)
    return (tuple(tuple(arm) for arm in arms if arm), ((),))


def listed_stages(dvc_yaml: str, dvc: str = "dvc") -> list[str]:
    """The stages of a dvc.yaml with their foreach items expanded, as DVC names them."""
    out = subprocess.run([dvc, "stage", "list", "--name-only", dvc_yaml], check=True,
                         capture_output=True, text=True).stdout
    return [f"{dvc_yaml}:{name}" if ":" not in name else name for name in out.split()]


def side_by_side(cfg: Mapping[str, Any]) -> bool:
    """Whether the arms may share the machine: only when each training is one process on one
    thread (DDP, or more threads, would give two arms more workers than cores, or share a GPU)."""
    return int(cfg["train"]["num_threads"]) == 1 and int(cfg["trainer"]["devices"]) == 1 \
        and int(cfg["trainer"]["num_nodes"]) == 1


def arm_commands(arm: Arm, first: bool, dvc: str = "dvc",
                 target: str | None = None) -> list[list[str]]:
    """The `dvc repro` command lines of an arm's stages, in order. Beside another arm, each
    reproduces its one stage only (`--single-item`): checking an upstream stage locks its
    outputs for writing, which the other arm may be reading. The first phase's arm checks
    everything upstream of it; `()` is one plain `dvc repro` (of `target`, a dvc.yaml)."""
    if not arm:
        return [[dvc, "repro", *([target] if target else [])]]
    if first:
        return [[dvc, "repro", *arm]]
    # --quiet: the stages' own lines say what runs; DVC's git hints would repeat each stage
    return [[dvc, "--quiet", "--wait-for-lock", "repro", "--single-item", stage]
            for stage in arm]


def _relay(name: str, source: IO[str], sink: IO[str]) -> None:
    """A process's lines to `sink`, each after its label; of a line that a progress bar
    redrew (carriage returns), only its last state."""
    for line in source:
        last = line.rstrip("\n").split("\r")[-1]
        if last.strip():
            sink.write(f"[{name}] {last}\n")
            sink.flush()


def line_label(arm_name: str, cmd: Sequence[str]) -> str:
    """What an arm's lines are named by while `cmd` runs: the one stage it reproduces (without
    its dvc.yaml), else the arm's name."""
    return cmd[-1].split(":")[-1] if "--single-item" in cmd else arm_name


class ArmRun:
    """One arm's commands in turn, on a thread of its own, its lines relayed under the name of
    the stage running (`line_label`); it stops at the first command that fails, or when `stop`
    is set."""

    def __init__(self, name: str, commands: Sequence[Sequence[str]], sink: IO[str],
                 stop: threading.Event) -> None:
        self.name, self.commands, self.sink, self.stop = name, commands, sink, stop
        self.status = 0
        self.proc: subprocess.Popen[bytes] | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for cmd in self.commands:
            if self.stop.is_set():
                return
            self.proc = subprocess.Popen(list(cmd), stdout=subprocess.PIPE,
                                         stderr=subprocess.STDOUT)
            label = line_label(self.name, cmd)
            # lines end at "\n" only, so that a bar's redraws stay in the line they end
            _relay(label, io.TextIOWrapper(self.proc.stdout, encoding="utf-8",
                                           errors="replace", newline="\n"), self.sink)
            code = self.proc.wait()
            if code and self.stop.is_set():   # terminated: the other arm's failure says why
                return
            if code:
                self.status = code
                self.sink.write(f"[{label}] {' '.join(cmd)} failed (exit {code})\n")
                self.stop.set()
                return

    def terminate(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()


def run_phase(arms: Sequence[Sequence[Sequence[str]]], names: Sequence[str],
              sink: IO[str] = sys.stdout) -> int:
    """Run the arms (each its commands in turn) side by side; the first command to fail stops
    the other arms. The exit status: 0, or the failed command's."""
    if len(arms) == 1 and len(arms[0]) == 1:   # one command: its own output, bars and all
        return subprocess.run(list(arms[0][0])).returncode
    stop = threading.Event()
    runs = [ArmRun(name, cmds, sink, stop) for name, cmds in zip(names, arms, strict=True)]
    for arm in runs:
        arm.thread.start()
    while any(arm.thread.is_alive() for arm in runs):
        if stop.wait(timeout=0.5):
            for arm in runs:
                arm.terminate()
            break
    for arm in runs:
        arm.thread.join()
    return next((arm.status for arm in runs if arm.status), 0)


def dvc_command() -> str:
    """The `dvc` installed beside this Python (the project's .venv), else the one on PATH."""
    beside = Path(sys.executable).with_name("dvc")
    return str(beside) if beside.exists() else "dvc"


def run(cfg: Mapping[str, Any], dvc: str | None = None, sink: IO[str] = sys.stdout,
        studies: bool = False) -> int:
    """Every phase in turn (of dvc.yaml, and with `studies` then of studies/dvc.yaml), its arms
    side by side, where `side_by_side(cfg)`; else one plain `dvc repro`. The exit status of the
    first command that fails, or 0."""
    from mlfst import tracking

    dvc = dvc or dvc_command()
    if not side_by_side(cfg):
        sink.write("the trainings are not one single-threaded process each (train.num_threads, "
                   "trainer.devices, trainer.num_nodes): `dvc repro`, one stage at a time\n")
        sink.flush()
        commands = arm_commands((), first=True, dvc=dvc)
        if studies:
            commands += arm_commands((), first=True, dvc=dvc, target=STUDIES)
        return run_phase([commands], ["repro"], sink)
    # MLflow creates a new store's tables on first use, and each experiment once: here, not by
    # two arms racing
    experiments = cfg["mlflow"]["experiments"]
    for name in ("pipeline", *(("studies", "leave_out") if studies else ())):
        tracking.experiment_id(str(experiments[name]))
    phases = [(phase, None) for phase in PHASES]
    if studies:
        phases += [(phase, STUDIES) for phase in study_phases(listed_stages(STUDIES, dvc))]
    for i, (phase, target) in enumerate(phases):
        arms = [arm_commands(arm, first=i == 0, dvc=dvc, target=target) for arm in phase]
        status = run_phase(arms, [arm[-1] if arm else "repro" for arm in phase], sink)
        if status:
            return status
    return 0
