"""dvc.yaml's code deps = each stage command's import graph (inside pipeline/ and stages/).

A module a stage imports but does not list is the one thing a content-addressed pipeline must
never have: editing it leaves stale cached outputs while ``dvc status`` says all is well.  A
listed code dep that no import reaches reruns the stage for nothing.  The graph is read with
``ast`` (every ``import``, function-local ones included), so nothing is executed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

from tests.conftest import REPO

CODE_ROOTS = ("pipeline", "stages")


def module_file(root: Path, name: str) -> Path | None:
    """``pipeline.sim.scene`` -> its file under ``root`` (module or package), or None."""
    base = root.joinpath(*name.split("."))
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


def _is_trivial(path: Path) -> bool:
    """A file with nothing but a docstring and ``from __future__`` imports cannot change output."""
    body = ast.parse(path.read_text()).body
    for node in body:
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue
        if isinstance(node, ast.ImportFrom) and node.module == "__future__":
            continue
        return False
    return True


def _imported_names(path: Path, root: Path) -> set[str]:
    """Dotted names of every pipeline/stages module ``path`` imports (incl. parent packages)."""
    rel = path.relative_to(root).with_suffix("")
    package = list(rel.parts[:-1])  # a module's package; for __init__.py, the package itself
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names.add(mod)
            names.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import submodule`
    out: set[str] = set()
    for n in names:
        parts = n.split(".")
        if parts[0] not in CODE_ROOTS:
            continue
        out.update(".".join(parts[:k]) for k in range(1, len(parts) + 1))
    return out


def import_graph(root: Path, start: str) -> set[Path]:
    """Files (relative to ``root``) of every module reachable from module ``start``."""
    seen: set[str] = set()
    files: set[Path] = set()
    todo = [start]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        f = module_file(root, name)
        if f is None:  # `from pkg import function`: the name is no module
            continue
        if not _is_trivial(f):
            files.add(f.relative_to(root))
        todo.extend(_imported_names(f, root) - seen)
    return files


def code_deps(stage: dict) -> list[Path]:
    return [
        Path(d) for d in stage.get("deps", []) if isinstance(d, str) and d.startswith(CODE_ROOTS)
    ]


def check_stage(root: Path, name: str, stage: dict) -> tuple[list[str], list[str]]:
    """(imported files not covered by deps, code deps no import reaches) for one stage."""
    cmd = stage["cmd"].split()
    if cmd[:2] != ["mvp", name]:
        raise AssertionError(f"stage {name}: cmd should start with `mvp {name}`, got {cmd[:2]}")
    graph = import_graph(root, f"stages.{name}")
    deps = code_deps(stage)

    def covered(f: Path, d: Path) -> bool:
        return f == d or d in f.parents

    missing = sorted(str(f) for f in graph if not any(covered(f, d) for d in deps))
    unused = sorted(str(d) for d in deps if not any(covered(f, d) for f in graph))
    return missing, unused


STAGES = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]


@pytest.mark.parametrize("name", list(STAGES))
def test_stage_deps_equal_its_imports(name):
    missing, unused = check_stage(REPO, name, STAGES[name])
    assert not missing, (
        f"dvc.yaml stage {name!r} imports {missing} without listing them in its deps: "
        "add them, or an edit there leaves stale cached outputs"
    )
    assert not unused, f"dvc.yaml stage {name!r} lists {unused}, which it never imports"


def test_a_missing_dep_is_caught(tmp_path):
    """Remove one imported module from a stage's deps: the check must name it."""
    stage = dict(STAGES["optimum"])
    victim = next(d for d in stage["deps"] if d == "pipeline/optimum.py")
    stage["deps"] = [d for d in stage["deps"] if d != victim]
    missing, _ = check_stage(REPO, "optimum", stage)
    assert missing == [victim]


def test_graph_follows_relative_function_local_and_submodule_imports(tmp_path):
    root = tmp_path
    (root / "stages").mkdir()
    (root / "pipeline" / "sub").mkdir(parents=True)
    (root / "stages" / "__init__.py").write_text("")
    (root / "pipeline" / "__init__.py").write_text('"""doc only"""\n')
    (root / "pipeline" / "sub" / "__init__.py").write_text("X = 1\n")
    (root / "stages" / "go.py").write_text("def f():\n    from pipeline.sub import leaf\n")
    (root / "pipeline" / "sub" / "leaf.py").write_text("from . import other\n")
    (root / "pipeline" / "sub" / "other.py").write_text("import numpy\n")
    (root / "pipeline" / "unused.py").write_text("Y = 2\n")
    got = {str(p) for p in import_graph(root, "stages.go")}
    assert got == {
        "stages/go.py",
        "pipeline/sub/__init__.py",
        "pipeline/sub/leaf.py",
        "pipeline/sub/other.py",
    }
