"""The shape of cli/: no import cycle among its modules (the shared helpers
live in cli/common.py, which imports no other cli module), and one mapping
from exceptions to exit codes."""

from __future__ import annotations

import ast
from pathlib import Path

from mnn_cli.common import RuntimeFailure, UsageFailure, exit_code
from mnn_torch.checkpoint import CheckpointError
from mnn_torch.config import ConfigError
from mnn_torch.data.store import DatasetError

CLI = Path(__file__).resolve().parents[1] / "cli"


def _cli_imports(path: Path) -> set:
    """Names of the cli modules a file imports, at any depth of its AST."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "mnn_cli":
                found |= {a.name for a in node.names}
            elif node.module.startswith("mnn_cli."):
                found.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("mnn_cli.")}
    return found


def test_cli_modules_import_each_other_without_a_cycle():
    graph = {p.stem: _cli_imports(p) for p in CLI.glob("*.py") if p.stem != "__init__"}
    assert graph["common"] == set()
    assert "main" not in set().union(*graph.values())

    def visit(node, stack):
        assert node not in stack, f"import cycle: {' -> '.join(stack + [node])}"
        for nxt in graph.get(node, ()):
            visit(nxt, stack + [node])

    for mod in graph:
        visit(mod, [])


def test_exit_codes_come_from_one_mapping():
    for exc in (UsageFailure("x"), ConfigError("x"), DatasetError("x"), CheckpointError("x")):
        assert exit_code(exc) == 2
    for exc in (RuntimeFailure("x"), RuntimeError("x"), OSError("x"), ValueError("x")):
        assert exit_code(exc) == 1
    assert exit_code(KeyboardInterrupt()) == 130
