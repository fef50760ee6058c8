"""The import graph (issue 9): no module of mnn_torch or cli imports another
in a cycle (counting the imports inside functions too), and no library
module imports the trainer except those that train (reproduce, bench, launch).

The graph is read from the source with ``ast`` (every ``import`` and
``from ... import`` statement, at any depth), so a lazy import inside a
function counts like a top-level one.
"""

from __future__ import annotations

import ast
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("mnn_torch", "cli")
TRAINERS = {"mnn_torch.paper.reproduce", "mnn_torch.bench", "mnn_torch.train.launch"}


def _modules() -> dict:
    """module name -> source path for every .py file of the packages."""
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            mods[name] = path
    return mods


def _resolve(name: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def import_graph() -> dict:
    """module -> set of project modules it imports (anywhere in its source)."""
    mods = _modules()
    graph = {}
    for name, path in mods.items():
        deps = set()
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, path.name == "__init__.py", node)
                targets = [base] + [f"{base}.{a.name}" for a in node.names]
            for t in targets:
                # the deepest project module that the dotted name names
                while t and t not in mods:
                    t = t.rpartition(".")[0]
                if t and t != name and t not in PACKAGES:
                    deps.add(t)
        graph[name] = deps
    return graph


def _cycle(graph: dict):
    """One import cycle as a list of modules, or None (depth-first search)."""
    state, stack = {}, []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_the_walk_sees_every_module_and_known_edges():
    graph = import_graph()
    assert {"mnn_torch.nn.model", "mnn_torch.io", "cli.main", "cli.tools"} <= set(graph)
    # a check of the walker itself: edges that certainly exist
    assert "mnn_torch.nn.memory" in graph["mnn_torch.nn.model"]
    assert "mnn_torch.io" in graph["mnn_torch.checkpoint"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_between_project_modules():
    cycle = _cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def _imports_trainer() -> list:
    graph = import_graph()
    return sorted(m for m, deps in graph.items()
                  if m.startswith("mnn_torch.") and m not in TRAINERS | {"mnn_torch.train.trainer"} and "mnn_torch.train.trainer" in deps)


def test_no_library_module_imports_the_trainer_except_those_that_train():
    assert _imports_trainer() == []
