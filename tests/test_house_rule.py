"""The rule of the evaluation's house (src/mlfst/evaluation/__init__.py), on its import graph:
only stages know DVC paths, open MLflow runs or import the monitor; imports go down the rooms
(stages -> report -> protocols -> baselines -> scoring), never up; `result` imports nothing of
the project. Every import counts, at the top of a module or inside a function."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
EVALUATION = SRC / "mlfst" / "evaluation"
ROOMS = ("scoring", "baselines", "protocols", "report", "stages")   # bottom to top
# what no room below the stages may import
STAGE_ONLY = ("mlflow", "mlfst.paths", "mlfst.tracking", "mlfst.monitor", "mlfst.evaluation.stages")
# beyond the rooms above it, what each room may not import
FORBIDDEN = {
    "scoring": ("mlfst.model", "mlfst.data.windows", "torch"),
    "baselines": (),
    "protocols": (),
    "report": ("mlfst.model", "mlfst.evaluation.protocols.score",
               "mlfst.evaluation.protocols.streams", "torch"),
}


def imports(path: Path) -> set[str]:
    """Every module `path` imports, absolute names, anywhere in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import"
            out.add(node.module or "")
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def room_of(path: Path) -> str | None:
    rel = path.relative_to(EVALUATION).parts
    return rel[0] if len(rel) > 1 else None


def hits(names: set[str], prefixes: tuple[str, ...]) -> list[str]:
    return sorted(n for n in names for p in prefixes if n == p or n.startswith(p + "."))


MODULES = sorted(EVALUATION.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(EVALUATION)))
def test_each_module_keeps_to_its_room(path: Path) -> None:
    room, names = room_of(path), imports(path)
    if path.name == "result.py":
        assert not hits(names, ("mlfst",)), "result imports nothing of the project"
        return
    if room is None or room == "stages":
        return
    above = tuple(f"mlfst.evaluation.{r}" for r in ROOMS[ROOMS.index(room) + 1:])
    wrong = hits(names, STAGE_ONLY + above + FORBIDDEN[room])
    assert not wrong, f"{room}/{path.name} imports {wrong}: {room} may not (the house rule)"


def test_every_module_says_what_it_owns() -> None:
    """Each module opens with a docstring; each room's __init__ states its rule."""
    for path in MODULES:
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
        assert doc, f"{path.relative_to(SRC)} has no opening docstring"
        if path.name == "__init__.py" and room_of(path):
            assert "Rule:" in doc, f"{path.relative_to(SRC)} does not state its rule"


def test_the_rule_is_checked_by_this_test(tmp_path: Path) -> None:
    """A module that breaks the rule is found: the check is real."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    import mlflow\n    from mlfst.paths import resolve\n")
    assert hits(imports(bad), STAGE_ONLY) == ["mlflow", "mlfst.paths", "mlfst.paths.resolve"]
