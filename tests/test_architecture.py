"""The layout's promises, checked on the source: no import circles, no branch on a kind's name outside
that kind's folder, and a loop's process that never loads rerun."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from harness.kinds import KINDS

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("harness", "plant")


def modules() -> dict[str, Path]:
    """Every module of the project's packages, by dotted name."""
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The project modules ``name`` imports, anywhere in it (a function-level import counts too)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names]
        else:
            continue
        found |= {t for t in targets if t in known}
    return found - {name}


def import_graph() -> dict[str, set[str]]:
    found = modules()
    return {name: imports_of(name, path, set(found)) for name, path in found.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in graph:
        if node not in index:
            visit(node)
    return found


def test_the_graph_is_read_right():
    """The checker itself: a known edge is seen, and a made-up circle is found."""
    graph = import_graph()
    assert "harness.loop.side" in graph["harness.loop.lockstep"]
    assert "harness.kinds.speed_loop" in graph["harness.kinds"]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_there_is_no_import_circle():
    assert cycles(import_graph()) == []


def test_the_loop_mechanism_knows_no_kind():
    graph = import_graph()
    for name, targets in graph.items():
        if name.startswith("harness.loop"):
            assert not any(t.startswith("harness.kinds") for t in targets), (name, targets)


def test_only_the_registry_imports_a_kind():
    """Outside harness/kinds/, the kinds are reached through the registry (harness.kinds), never a kind's folder."""
    for name, targets in import_graph().items():
        if not name.startswith("harness.kinds"):
            reached = [t for t in targets if t.startswith("harness.kinds.")]
            assert not reached, f"{name} imports {reached}"


def test_no_branch_on_a_kind_name_outside_its_folder():
    """No string literal naming a kind anywhere but in that kind's own folder."""
    folders = {"speed_loop": "speed_loop", "phase_current": "phase_current", "open_loop": "phase_current",
               "foc": "foc"}
    assert set(folders) == set(KINDS)
    for name, path in modules().items():
        literals = {node.value for node in ast.walk(ast.parse(path.read_text()))
                    if isinstance(node, ast.Constant) and isinstance(node.value, str)}
        for kind, folder in folders.items():
            if kind in literals:
                assert name.startswith(f"harness.kinds.{folder}"), f"{path}: names the kind {kind!r}"


def test_the_loop_process_never_imports_rerun():
    probe = "import sys, harness.bench, harness.cli, harness.view.live; print('rerun' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"
