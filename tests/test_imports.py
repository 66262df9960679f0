"""Data flows one way: no module of the two packages imports one that imports it back, at module
level or inside a function (a deferred import hides a circle, it does not break it)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nonprehensile_gym", "nonprehensile_rl")


def import_graph() -> dict[str, set[str]]:
    """Module -> the first-party modules it imports (a submodule's own parent packages left out)."""
    files = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for module, path in files.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets |= {node.module, *(f"{node.module}.{alias.name}" for alias in node.names)}
            elif isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
        graph[module] = {t for t in targets if t in files and t != module and not module.startswith(t + ".")}
    return graph


def test_no_module_imports_one_that_imports_it_back():
    graph = import_graph()
    assert "nonprehensile_gym.objects.mjcf" in graph and graph["nonprehensile_gym.objects.mjcf"]
    reach: dict[str, set[str]] = {}

    def reachable(module: str) -> set[str]:
        if module not in reach:
            reach[module], todo = set(), list(graph[module])
            while todo:
                nxt = todo.pop()
                if nxt not in reach[module]:
                    reach[module].add(nxt)
                    todo.extend(graph[nxt])
        return reach[module]

    circles = sorted(m for m in graph if m in reachable(m))
    assert not circles, f"modules on an import circle: {circles}"


def _imports_of(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
    return names


def test_scripts_and_experiments_never_import_each_other():
    """Both are programs over the libraries (a trained model: ``nonprehensile_rl.models``)."""
    for folder, other in (("scripts", "experiments"), ("experiments", "scripts")):
        for path in sorted((ROOT / folder).glob("*.py")):
            wrong = sorted(n for n in _imports_of(path) if n == other or n.startswith(other + "."))
            assert not wrong, f"{folder}/{path.name} imports {wrong}"


def test_the_programs_are_short_and_table1_is_a_command_line_over_its_pipeline():
    lines = {p.relative_to(ROOT): len(p.read_text().splitlines())
             for folder in ("benchmarks", "scripts", "experiments") for p in (ROOT / folder).rglob("*.py")}  # fmt: skip
    assert not {str(p): n for p, n in lines.items() if n > 600}
    assert lines[Path("benchmarks/table1.py")] <= 250
