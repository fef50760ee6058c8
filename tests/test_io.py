"""One file-writing path: mnn_torch.io.atomic_write, and no
other place in mnn_torch/ or cli/ that writes a file by hand."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

import mnn_torch.io as io_mod
from mnn_torch.checkpoint import atomic_write as reexported
from mnn_torch.io import atomic_write, write_json, write_text

ROOT = Path(__file__).resolve().parents[1]
#: Writers that take a path (or open one) instead of a file object from atomic_write.
DIRECT = {"write_text", "write_bytes", "savefig", "savez", "savez_compressed", "save"}
#: The one deliberate exception: the per-iteration metrics rows are appended
#: (a row cut short by kill -9 is dropped on resume); the header and any
#: rewrite go through atomic_write.
ALLOWED_OPEN = {("mnn_torch/train/trainer.py", "a")}


def _direct_writes() -> list:
    found = []
    for path in sorted([*(ROOT / "mnn_torch").rglob("*.py"), *(ROOT / "cli").rglob("*.py")]):
        rel = path.relative_to(ROOT).as_posix()
        if rel == "mnn_torch/io.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if name == "open":
                mode = node.args[1].value if len(node.args) > 1 and isinstance(node.args[1], ast.Constant) else "r"
                for kw in node.keywords:
                    if kw.arg == "mode" and isinstance(kw.value, ast.Constant):
                        mode = kw.value.value
                if any(c in mode for c in "wax+") and (rel, mode.strip("b")) not in ALLOWED_OPEN:
                    found.append(f"{rel}:{node.lineno} open(..., {mode!r})")
            elif isinstance(fn, ast.Attribute) and name in DIRECT:
                # Path.write_text/.write_bytes always; the array, figure and
                # model writers unless handed the file object of atomic_write's
                # callback (a plain name f / fh).
                if name in {"write_text", "write_bytes"}:
                    found.append(f"{rel}:{node.lineno} .{name}(...)")
                    continue
                base = ast.unparse(fn.value)
                if name == "save" and base not in {"torch", "np", "numpy", "onnx", "torch.jit"}:
                    continue  # NumpyStep.save(path) and the like write through atomic_write
                where = 1 if (name == "save" and base in {"torch", "torch.jit", "onnx"}) else 0
                target = node.args[where] if len(node.args) > where else None
                if not (isinstance(target, ast.Name) and target.id in {"f", "fh"}):
                    found.append(f"{rel}:{node.lineno} {base}.{name}(...)")
    return found


def test_no_module_writes_a_file_except_through_atomic_write():
    assert _direct_writes() == []


def test_the_scan_finds_a_direct_write(tmp_path, monkeypatch):
    fake = tmp_path / "mnn_torch"
    fake.mkdir()
    (tmp_path / "cli").mkdir()
    (fake / "bad.py").write_text("from pathlib import Path\nPath('x').write_text('y')\nopen('z', 'w')\nimport numpy as np\nnp.savez('a.npz')\nimport torch\ntorch.save({}, 'p')\n")
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    assert len(_direct_writes()) == 4


def test_checkpoint_reexports_the_one_atomic_write():
    assert reexported is atomic_write


def test_json_and_text_writes_are_whole_and_leave_no_temp(tmp_path):
    write_json(tmp_path / "a.json", {"b": 1, "a": [1.5]})
    assert json.loads((tmp_path / "a.json").read_text()) == {"a": [1.5], "b": 1}
    write_text(tmp_path / "sub" / "t.md", "héllo\n")
    assert (tmp_path / "sub" / "t.md").read_text(encoding="utf-8") == "héllo\n"
    assert list(tmp_path.glob(io_mod.TEMP_GLOB)) == []


def test_an_error_inside_the_write_keeps_the_old_file_and_removes_the_temp(tmp_path):
    target = tmp_path / "r.json"
    write_json(target, {"old": True})

    def broken(f):
        f.write("{partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken, mode="w")
    assert json.loads(target.read_text()) == {"old": True}
    assert list(tmp_path.glob(io_mod.TEMP_GLOB)) == []


def test_input_file_names_a_missing_file_and_a_folder(tmp_path):
    f = tmp_path / "a.ckpt"
    f.write_bytes(b"x")
    assert io_mod.input_file(str(f), "checkpoint") == f
    with pytest.raises(KeyError, match=r"a\.ckpt: checkpoint file not found"):
        io_mod.input_file(tmp_path / "b" / "a.ckpt", "checkpoint", KeyError)
    with pytest.raises(ValueError, match=r": is a directory, expected a config file$"):
        io_mod.input_file(tmp_path, "config")
    with pytest.raises(ValueError, match=r": is a directory, expected a YAML config file$"):
        io_mod.input_file(tmp_path, "config", expected="a YAML config file")


def test_first_line_is_the_one_line_of_an_error():
    from mnn_cli.common import message
    from mnn_torch.train.distributed import first_line as dist_first_line

    assert io_mod.first_line(ValueError("  one\ntwo ")) == "one"
    assert io_mod.first_line(KeyError()) == "KeyError"
    assert dist_first_line is io_mod.first_line
    assert message(RuntimeError("a\nb")) == "a"
