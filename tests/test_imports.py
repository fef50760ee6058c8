"""The import graph: no module of mnn_torch or cli imports another in a cycle
(counting the imports inside functions too); the library never imports the
paper's lab (mnn_torch.paper); neither the library nor the lab imports cli
(mnn_cli, the benchmark mnn_cli.bench included); no module imports another
module's private (_underscore) names; no library module imports the trainer
except those that train; and using a trained network (load, solve with
refinement, export), run in a fresh interpreter, imports neither the trainer,
the dataset build, the lab, nor matplotlib, mujoco or typer.

The graph is read from the source with ``ast`` (every ``import`` and
``from ... import`` statement, at any depth), so a lazy import inside a
function counts like a top-level one.

The library is every mnn_torch module except mnn_torch.paper.*; cli (and the
benchmark, mnn_cli.bench) may use both.

Private names: ``from X import _y`` of a name of another project module, and
``X._y`` where X names an imported project module, are refused. One kind of
private name is allowed: a private *module* imported by a module of its own
package (mnn_torch.solve.fast imports mnn_torch.solve._kernel, the numba
kernel that only the solve package uses; it stays private so that nothing
outside the package reaches the kernel directly).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parents[1]
# import name -> folder (the cli/ folder installs as the package mnn_cli)
FOLDERS = {"mnn_torch": "mnn_torch", "mnn_cli": "cli"}
PACKAGES = tuple(FOLDERS)
TRAINERS = {"mnn_torch.paper.reproduce", "mnn_torch.train.launch"}
TRAINER = "mnn_torch.train.trainer"
LAB = "mnn_torch.paper"


def _modules() -> dict:
    """module name -> source path for every .py file of the packages."""
    mods = {}
    for pkg, folder in FOLDERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            parts = (pkg, *path.relative_to(ROOT / folder).with_suffix("").parts)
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
                # (a module's own parent packages are imported before it: never an edge)
                if t and t != name and t not in PACKAGES and not name.startswith(t + "."):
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
    assert {"mnn_torch.nn.model", "mnn_torch.io", "mnn_cli.main", "mnn_cli.tools", "mnn_torch.paper.evaluate", "mnn_torch.data.build"} <= set(graph)
    # a check of the walker itself: edges that certainly exist
    assert "mnn_torch.nn.memory" in graph["mnn_torch.nn.model"]
    assert "mnn_torch.io" in graph["mnn_torch.checkpoint"]
    assert "mnn_torch.kinematics.base" in graph["mnn_torch.kinematics.planar"]  # a relative import inside a subpackage
    assert "mnn_torch.solve._kernel" in graph["mnn_torch.solve.fast"]  # from . import _kernel
    assert "mnn_torch.paper.control.controllers" in graph["mnn_torch.paper.evaluate"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_between_project_modules():
    cycle = _cycle(import_graph())
    assert cycle is None, " -> ".join(cycle)


def _imports_trainer() -> list:
    graph = import_graph()
    return sorted(m for m, deps in graph.items()
                  if m.startswith("mnn_torch.") and m not in TRAINERS | {TRAINER} and TRAINER in deps)


def test_no_library_module_imports_the_trainer_except_those_that_train():
    assert _imports_trainer() == []


def _is_library(m: str) -> bool:
    return m.startswith("mnn_torch") and not (m == LAB or m.startswith(LAB + "."))


def test_no_library_module_imports_the_lab():
    graph = import_graph()
    bad = sorted(f"{m} -> {d}" for m, deps in graph.items() if _is_library(m)
                 for d in deps if d == LAB or d.startswith(LAB + "."))
    assert bad == []


def test_neither_the_library_nor_the_lab_imports_cli():
    graph = import_graph()
    bad = sorted(f"{m} -> {d}" for m, deps in graph.items() if m.startswith("mnn_torch")
                 for d in deps if d == "mnn_cli" or d.startswith("mnn_cli."))
    assert bad == []


def test_the_walk_sees_the_bench_and_its_uses_of_library_and_lab():
    graph = import_graph()
    assert {"mnn_cli.bench.run", "mnn_cli.bench.tables", "mnn_cli.bench.peers"} <= set(graph)
    assert "mnn_cli.bench.run" in graph["mnn_cli.tools"]
    assert "mnn_torch.paper.tables" in graph["mnn_cli.bench.tables"]  # cli may use the lab
    assert "mnn_torch.runtime.network_ik" in graph["mnn_cli.bench.planar"]  # and the library
    assert not [m for m in graph if m.startswith("mnn_torch.") and ("bench" in m or m.endswith(".peers"))]


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_imports() -> list:
    """'module: what' for every private name one project module takes from another (see the module docstring)."""
    mods = _modules()
    found = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        module_aliases = set()  # local names bound to a project module
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    parts = a.name.split(".")
                    if a.name.split(".")[0] in PACKAGES:
                        for i, p in enumerate(parts):
                            if _private(p) and ".".join(parts[:i]) != package:
                                found.append(f"{name}: import {a.name}")
                        if a.asname:
                            module_aliases.add(a.asname)
            elif isinstance(node, ast.ImportFrom):
                base = _resolve(name, path.name == "__init__.py", node)
                if base.split(".")[0] not in PACKAGES:
                    continue
                for a in node.names:
                    full = f"{base}.{a.name}"
                    if full in mods:
                        module_aliases.add(a.asname or a.name)
                        if _private(a.name) and base != package:  # a private module, from outside its package
                            found.append(f"{name}: from {base} import {a.name}")
                    elif _private(a.name) and base != name:
                        found.append(f"{name}: from {base} import {a.name}")
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.value, ast.Name)
                    and node.value.id in module_aliases):
                found.append(f"{name}: {node.value.id}.{node.attr}")
    return sorted(found)


def test_no_module_imports_another_modules_private_names():
    assert private_imports() == []


def test_the_private_name_walk_sees_what_it_refuses(tmp_path, monkeypatch):
    me = sys.modules[__name__]
    pkg = tmp_path / "mnn_torch"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "_kern.py").write_text("def k(): pass\n")
    (pkg / "sub" / "a.py").write_text("from . import _kern\n_x = 1\ndef f():\n    from mnn_torch.sub.a import _x\n")
    (pkg / "b.py").write_text("from .sub.a import _x\nfrom .sub import _kern\nfrom .sub import a\na._x\n")
    monkeypatch.setattr(me, "ROOT", tmp_path)
    monkeypatch.setattr(me, "PACKAGES", ("mnn_torch",))
    monkeypatch.setattr(me, "FOLDERS", {"mnn_torch": "mnn_torch"})
    # a.py's own _x and its package's _kern are its to use; b.py takes both from outside
    assert private_imports() == ["mnn_torch.b: a._x", "mnn_torch.b: from mnn_torch.sub import _kern",
                                 "mnn_torch.b: from mnn_torch.sub.a import _x"]


# ------------------------------------------------- using a trained network
HEAVY = ("mnn_torch.train", "mnn_torch.data.build", "mnn_torch.paper", "matplotlib", "mujoco", "typer")

USE = """
import json, sys
import mnn_torch
s = mnn_torch.load(sys.argv[1])
out = s.solve(json.loads(sys.argv[2]), refine=True)
assert out.q.shape[0] == 1, out.q.shape
s.export(sys.argv[3] + "/step.npz")
s.export(sys.argv[3] + "/step.onnx")
print(json.dumps(sorted(m for m in sys.modules if any(m == h or m.startswith(h + ".") for h in %r))))
""" % (HEAVY,)


def _trained(cfg_path: Path, out: Path, *overrides: str) -> Path:
    from mnn_torch.config import config_from_dict, load_config_dict
    from mnn_torch.data.build import build_datasets
    from mnn_torch.train.trainer import train

    cfg = config_from_dict(load_config_dict(cfg_path, list(overrides)))
    train_ds, test_ds, _ = build_datasets(cfg, cache_dir=out / "cache", use_cache=False)
    train(cfg, train_ds, test_ds, out / "run", make_plot=False)
    return out / "run" / "best.ckpt"


def _use_in_a_fresh_interpreter(ckpt: Path, x: list, out: Path) -> list:
    res = subprocess.run([sys.executable, "-c", USE, str(ckpt), json.dumps(x), str(out)], cwd=ROOT, capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert res.returncode == 0, res.stderr[-3000:]
    assert (out / "step.npz").is_file() and (out / "step.onnx").is_file()
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_using_a_trained_planar_network_imports_no_trainer_build_lab_or_plotting(tmp_path):
    ckpt = _trained(ROOT / "configs" / "debug.yaml", tmp_path, "data.train_points=20", "data.test_points=10",
                    "train.max_iter=2", "train.checkpoint_every=1")
    assert _use_in_a_fresh_interpreter(ckpt, [[1.0, 1.5]], tmp_path) == []


@pytest.mark.slow
def test_using_a_trained_spatial_network_imports_no_trainer_build_lab_or_plotting(tmp_path):
    import torch

    from mnn_torch.config import config_from_dict, load_config_dict
    from mnn_torch.kinematics import PANDA_HOME, make_arm

    ckpt = _trained(ROOT / "configs" / "debug-spatial.yaml", tmp_path, "data.train_points=20", "data.test_points=10",
                    "train.max_iter=2", "train.checkpoint_every=1")
    arm = make_arm(config_from_dict(load_config_dict(ROOT / "configs" / "debug-spatial.yaml")).arm)
    x = arm.fk(torch.tensor(PANDA_HOME, dtype=torch.float64)[None]).tolist()
    assert _use_in_a_fresh_interpreter(ckpt, x, tmp_path) == []


def test_the_installed_package_list_holds_every_package_folder():
    """pyproject.toml lists the packages by hand (cli/ installs as mnn_cli): every
    folder with an __init__.py is in the list, and nothing else."""
    import re

    text = (ROOT / "pyproject.toml").read_text()
    listed = set(ast.literal_eval(re.search(r"^packages = (\[.*?\])", text, re.M | re.S).group(1)))
    found = {name for name, path in _modules().items() if path.name == "__init__.py"}
    assert listed == found
