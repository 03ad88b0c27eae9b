"""Every DVC stage lists, in its `deps`, all the code it runs: a change to any of it reruns it.

The rule, derived from the code rather than kept by hand:
- a stage's command is parsed by the CLI's own parser (`mlfst.cli.build_parser`), which names
  its handler. The code the command runs starts at `mlfst/cli.py`: its module-level imports, the
  imports inside the handler and inside the cli functions the handler calls, and, for a pipeline
  stage (a parser with a `stage` default), the module `cli.STAGE_MODULES` names for it;
- from there every `mlfst.*` import is followed, transitively, wherever it is written (inside
  functions too: it runs when the function does);
- importing a module runs its packages' `__init__.py` (`mlfst/__init__.py` for every stage);
- shared base modules (paths, config, atomic, tracking) are no exception: a change to how a
  stage reads params.yaml or writes its outputs can change what it writes.

A dep on a folder (`src/mlfst/tune`) covers the modules under it. The second test keeps deps
exact: a listed module or folder that the stage never runs would rerun it for nothing.
"""

from __future__ import annotations

import argparse
import ast
import inspect
import shlex
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from mlfst import cli

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PIPELINES = ("dvc.yaml", "studies/dvc.yaml")
PACKAGE = "mlfst"


# --- the import closure -------------------------------------------------------------------------

def module_file(name: str, src: Path = SRC) -> Path | None:
    """The file of module `name` under src (a package is its __init__.py), None if not ours."""
    base = src.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def imported_modules(tree: ast.AST, module: str, is_package: bool, src: Path = SRC) -> set[str]:
    """The project modules an AST imports, anywhere in it (relative imports resolved)."""
    package = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            candidates = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[:len(parts) - (node.level - 1)]
                base = ".".join([*parts, base] if base else parts)
            # `from mlfst import atomic` imports the module mlfst.atomic; `from mlfst import
            # STATES` only mlfst itself.
            candidates = [f"{base}.{a.name}" if module_file(f"{base}.{a.name}", src) else base
                          for a in node.names]
        else:
            continue
        found.update(c for c in candidates
                     if c.split(".")[0] == PACKAGE and module_file(c, src) is not None)
    return found


def parse(name: str, src: Path = SRC) -> ast.Module:
    path = module_file(name, src)
    assert path is not None, f"no module {name} under {src}"
    return ast.parse(path.read_text(), filename=str(path))


def closure(roots: set[str], src: Path = SRC) -> set[str]:
    """`roots` and every project module they import, transitively, with their packages."""
    seen: set[str] = set()
    todo = list(roots)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]  # packages run __init__
        path = module_file(name, src)
        assert path is not None
        todo += imported_modules(parse(name, src), name, path.name == "__init__.py", src)
    return seen


def handler_roots(func: Any, tree: ast.Module) -> set[str]:
    """The modules a cli handler imports, itself or in the cli functions it calls."""
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    todo, seen, found = [func.__name__], set(), set()
    while todo:
        name = todo.pop()
        if name in seen or name not in functions:
            continue
        seen.add(name)
        node = functions[name]
        found |= imported_modules(node, cli.__name__, False)
        todo += [n.id for n in ast.walk(node) if isinstance(n, ast.Name)]
    return found


def command_modules(cmd: str) -> set[str]:
    """Every project module `cmd` (an `mlfst ...` command line) runs."""
    argv = shlex.split(cmd)
    assert argv[0] == "mlfst", f"not an mlfst command: {cmd}"
    args = cli.build_parser().parse_args(argv[1:])
    tree = ast.parse(inspect.getsource(cli))
    top = ast.Module(body=[n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))],
                     type_ignores=[])
    roots = {*imported_modules(top, cli.__name__, False), *handler_roots(args.func, tree)}
    if isinstance(getattr(args, "stage", None), str):
        roots.add(cli.STAGE_MODULES[args.stage])
    # cli.py itself runs, but only along the handler's path, not every command's imports
    return {cli.__name__, *closure(roots)}


# --- the stages ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Stage:
    pipeline: str
    name: str
    cmd: str
    deps: tuple[Path, ...]   # relative to the repository root

    def __str__(self) -> str:
        return f"{self.pipeline}:{self.name}"


def lookup(params: Mapping[str, Any], dotted: str) -> Any:
    node: Any = params
    for part in dotted.split("."):
        node = node[part]
    return node


def foreach_items(foreach: Any, params: Mapping[str, Any]) -> list[Any]:
    if isinstance(foreach, str) and foreach.startswith("${") and foreach.endswith("}"):
        foreach = lookup(params, foreach[2:-1])
    assert isinstance(foreach, list), f"foreach {foreach!r}: only lists are supported here"
    return foreach


def stages() -> Iterator[Stage]:
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for pipeline in PIPELINES:
        spec = yaml.safe_load((ROOT / pipeline).read_text())
        for name, stage in spec["stages"].items():
            expanded = ([(f"{name}@{item}", stage["do"], item)
                         for item in foreach_items(stage["foreach"], params)]
                        if "foreach" in stage else [(name, stage, None)])
            for full, body, item in expanded:
                wdir = (ROOT / pipeline).parent / body.get("wdir", ".")
                deps = tuple((wdir / str(d)).resolve().relative_to(ROOT)
                             for d in body.get("deps", []))
                cmd = str(body["cmd"]).replace("${item}", str(item))
                yield Stage(pipeline, full, cmd, deps)


STAGES = list(stages())


def covered(path: Path, deps: tuple[Path, ...]) -> bool:
    return any(path == d or d in path.parents for d in deps)


def code_files(stage: Stage) -> set[Path]:
    return {module_file(m).relative_to(ROOT) for m in command_modules(stage.cmd)}  # type: ignore[union-attr]


@pytest.mark.parametrize("stage", STAGES, ids=str)
def test_every_module_a_stage_runs_is_one_of_its_deps(stage: Stage) -> None:
    missing = sorted(str(f) for f in code_files(stage) if not covered(f, stage.deps))
    assert not missing, (
        f"stage '{stage.name}' of {stage.pipeline} (`{stage.cmd}`) runs code it does not "
        f"depend on, so a change there would not rerun it; add to its deps:\n"
        + "\n".join(f"  - {f}" for f in missing))


@pytest.mark.parametrize("stage", STAGES, ids=str)
def test_no_stage_depends_on_code_it_does_not_run(stage: Stage) -> None:
    code = code_files(stage)
    extra = sorted(str(d) for d in stage.deps
                   if d.parts[0] == "src" and not any(covered(f, (d,)) for f in code))
    assert not extra, (f"stage '{stage.name}' of {stage.pipeline} lists code it never runs "
                       f"(a change there reruns it for nothing): {', '.join(extra)}")


def test_every_pipeline_stage_is_checked() -> None:
    names = {s.name for s in STAGES if s.pipeline == "dvc.yaml"}
    assert set(cli.STAGES) <= names
    assert {s.name.partition("@")[0] for s in STAGES if s.pipeline != "dvc.yaml"} == {
        "single_task", "seed", "leave_out", "report"}


# --- the closure rule itself, on a package made for it --------------------------------------------

def test_the_closure_follows_function_relative_and_package_imports(tmp_path: Path) -> None:
    pkg = tmp_path / PACKAGE
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "STATES = ()\n",
        "stage.py": "from mlfst import STATES, base\n\ndef run():\n    from .sub import deep\n",
        "base.py": "import json\n",
        "sub/__init__.py": "",
        "sub/deep.py": "from ..leaf import x\n",
        "leaf.py": "x = 1\n",
        "unused.py": "from mlfst import stage\n",
    }
    for rel, text in files.items():
        (pkg / rel).write_text(text)
    assert closure({"mlfst.stage"}, tmp_path) == {
        "mlfst", "mlfst.stage", "mlfst.base", "mlfst.sub", "mlfst.sub.deep", "mlfst.leaf"}


def test_a_stage_command_maps_to_its_module_through_the_cli_table() -> None:
    modules = command_modules("mlfst windows")
    assert {"mlfst.cli", "mlfst.data.windows", "mlfst.kinematics", "mlfst.config",
            "mlfst", "mlfst.data"} <= modules
    assert "mlfst.tune" not in modules and "mlfst.monitor" not in modules
    assert "mlfst.evaluation.stages.study_report" in command_modules("mlfst study report")
    assert isinstance(cli.build_parser().parse_args(["windows"]), argparse.Namespace)
