"""The package layers of docs/architecture.md, checked from the source (AST, nothing imported).

Every package (or top-level module) of ``src/apsim`` may import only packages of a lower
layer or its own; the graph must have no cycle; the compatibility module ``apsim.training``
is imported by nothing inside apsim.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "apsim"
DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"

#: Bottom to top, in the order data flows. Units on one line share a layer.
LAYERS: list[tuple[str, ...]] = [
    ("errors",),
    ("inputs", "resources", "documents"),
    ("sim",),
    ("cohort",),
    ("scenario",),
    ("episode",),
    ("envs",),
    ("metrics",),
    ("artifacts",),
    ("policy",),
    ("agents",),
    ("plugins",),
    ("runs",),
    ("experiments",),
    ("report",),
    ("cli",),
    ("integrations",),  # adapters to other libraries (SB3): for users' code, never imported by apsim
]
COMPAT = "training"
ROOT_MODULES = {"__init__", "__main__"}  # the package facade and ``python -m apsim``


def _unit(path: Path) -> str:
    """The package (first directory under src/apsim) or top-level module a file belongs to."""
    rel = path.relative_to(SRC)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imports(path: Path) -> set[str]:
    """Units of apsim that ``path`` imports (absolute imports; relative ones resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                names = ["apsim." + _unit(path)]  # a relative import stays inside its own package
            else:
                names = [node.module or ""]
                if node.module == "apsim":
                    names = [f"apsim.{alias.name}" for alias in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "apsim" and len(parts) > 1:
                found.add(parts[1])
    return found


def import_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in SRC.rglob("*.py"):
        unit = _unit(path)
        graph.setdefault(unit, set()).update(_imports(path) - {unit})
    return graph


def _rank() -> dict[str, int]:
    return {unit: level for level, units in enumerate(LAYERS) for unit in units}


def test_every_unit_has_a_layer():
    units = set(import_graph()) - ROOT_MODULES - {COMPAT}
    assert units == set(_rank()), "add new packages to LAYERS and docs/architecture.md"


def test_imports_run_down_the_layers_only():
    rank = _rank()
    wrong = [
        f"{unit} (layer {rank[unit]}) imports {dep} (layer {rank[dep]})"
        for unit, deps in import_graph().items() if unit in rank
        for dep in deps if dep in rank and rank[dep] >= rank[unit] and dep != unit
    ]
    assert wrong == []


def test_no_import_cycle():
    graph = import_graph()
    state: dict[str, int] = {}

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                pytest.fail("import cycle: " + " -> ".join([*trail, node, dep]))
            if dep not in state:
                visit(dep, [*trail, node])
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node, [])


def test_nothing_inside_apsim_imports_the_compatibility_module():
    users = sorted(unit for unit, deps in import_graph().items() if COMPAT in deps and unit != COMPAT)
    assert users == []


def test_the_checker_sees_a_violation(tmp_path, monkeypatch):
    """The graph is built from the source: an upward import written into a file shows up."""
    fake = tmp_path / "apsim"
    (fake / "sim").mkdir(parents=True)
    (fake / "sim" / "bad.py").write_text("from apsim.cli import main\nfrom . import model\n")
    monkeypatch.setattr(sys.modules[__name__], "SRC", fake)
    assert import_graph() == {"sim": {"cli"}}


def test_old_import_paths_still_work():
    """Plugins written against apsim 0.1 import these paths (docs/plugins.md named them)."""
    from apsim.episode import seeding
    from apsim.runs import evaluation
    from apsim.training.evaluation import evaluate_policy
    from apsim.training.seeding import training_env_seed

    assert training_env_seed is seeding.training_env_seed
    assert evaluate_policy is evaluation.evaluate_policy


def test_architecture_doc_names_every_layer():
    text = DOC.read_text(encoding="utf-8")
    for units in LAYERS:
        for unit in units:
            assert re.search(rf"`{unit}(/|\.py)?`", text), f"docs/architecture.md does not describe {unit}"
    assert "`training`" in text or "apsim.training" in text
