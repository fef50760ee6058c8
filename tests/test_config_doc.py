"""docs/config.md's key table (cli/config_doc.py): the committed block is what the
generator renders from the config's dataclasses and their comments, so the table
cannot drift from the code; every settable key is in it once, with a default that
loads back as the field's own; and a field without a comment is an error naming it."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import pytest

from mnn_cli import config_doc as D
from mnn_torch.config import Config, apply_overrides, config_to_dict
from mnn_torch.paper.config import ControlConfig, EvalConfig, config_from_dict, eval_config

DOC = Path(__file__).resolve().parents[1] / "docs" / "config.md"


def _block(text: str) -> str:
    i, j = text.index(D.BEGIN) + len(D.BEGIN), text.index(D.END)
    return text[i:j].strip("\n")


def _table_keys(markdown: str) -> list:
    return re.findall(r"^\| `([^`]+)` \|", markdown, flags=re.M)


def _flatten(d: dict, prefix: str = "") -> list:
    """The leaf keys of a nested mapping (a mapping is a section, anything else a value)."""
    out = []
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        out += _flatten(v, key) if isinstance(v, dict) else [key]
    return out


# ------------------------------------------------------------------ the committed doc
def test_committed_table_is_what_the_code_renders():
    assert _block(DOC.read_text(encoding="utf-8")) == D.render().strip("\n"), \
        "docs/config.md's key table differs from the config's comments: run `python -m mnn_cli.config_doc --doc docs/config.md`"
    assert D.main(["--doc", str(DOC), "--check"]) == 0


def test_check_fails_on_a_stale_table_and_the_rewrite_restores_it(tmp_path, capsys):
    p = tmp_path / "config.md"
    good = DOC.read_text(encoding="utf-8")
    p.write_text(good.replace("| `model.hidden` | `[15]` |", "| `model.hidden` | `[16]` |"), encoding="utf-8")
    assert D.main(["--doc", str(p), "--check"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "config.md" in err
    assert D.main(["--doc", str(p)]) == 0
    assert p.read_text(encoding="utf-8") == good
    p.write_text("# no block\n", encoding="utf-8")
    assert D.main(["--doc", str(p), "--check"]) == 2
    assert "keys:begin" in capsys.readouterr().err


# ------------------------------------------------------------------ every key, once
def _settable_keys() -> set:
    """Found without the generator: the flattened defaults of the library's sections and of
    the eval section with every experiment on."""
    core = config_to_dict(Config())
    assert core.pop("eval") == {}
    ev = dataclasses.asdict(EvalConfig(control=ControlConfig()))
    return set(_flatten(core)) | {f"eval.{k}" for k in _flatten(ev)}


def test_every_settable_key_is_in_the_table_once():
    keys = _table_keys(D.render())
    assert len(keys) == len(set(keys)), sorted(k for k in set(keys) if keys.count(k) > 1)
    settable = _settable_keys()
    assert settable - set(keys) == set()
    # beyond the leaves: the eval sections that can be null, and the keys of a case
    extra = set(keys) - settable
    assert extra == {"eval.line", "eval.control", "eval.circle", "eval.track", "eval.control.cases[].name",
                     "eval.control.cases[].start", "eval.control.cases[].end"}


def _get(obj, dotted: str):
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def test_every_default_loads_back_as_the_fields_own():
    """Each row's default, given as --set KEY=DEFAULT, loads to the default config."""
    base = Config()
    full_eval = EvalConfig(control=ControlConfig())
    for r in D.config_rows():
        if "[]" in r.key:
            continue
        cfg = config_from_dict(apply_overrides({}, [f"{r.key}={r.default}"]))
        if r.key.startswith("eval."):
            got, want = eval_config(cfg), (full_eval if r.key.startswith("eval.control.") else EvalConfig())
            key = r.key[len("eval."):]
            if key == "control":
                assert got.control is None, r
            else:
                assert _get(got, key) == _get(want, key), r
        else:
            assert cfg == base, r


def test_every_row_has_a_meaning():
    for r in D.config_rows():
        assert r.meaning.strip() and "\n" not in r.meaning, r


# ------------------------------------------------------------------ the generator
@dataclass
class _Inner:
    # The inner value (m).
    x: float = 0.5


@dataclass
class _Doc:
    # First line of the comment,
    # and its second line.
    a: Optional[list[int]] = field(default_factory=lambda: [15])
    # A flag.
    flag: bool = True
    # Off by default: null.
    off: Optional[str] = None
    inner: _Inner = field(default_factory=_Inner)
    # A section that can be turned off.
    maybe: Optional[_Inner] = field(default_factory=_Inner)


@dataclass
class _Undocumented:
    # Documented.
    a: int = 1
    b: int = 2


@dataclass
class _Detached:
    # A comment that a blank line separates from the field is not its comment.

    c: int = 3


def test_rows_join_the_comment_lines_and_write_defaults_as_yaml():
    rows = D.rows(_Doc)
    assert [r.key for r in rows] == ["a", "flag", "off", "inner.x", "maybe", "maybe.x"]
    assert rows[0] == D.Row("a", "[15]", "First line of the comment, and its second line.")
    assert (rows[1].default, rows[2].default, rows[3].default, rows[4].default) == ("true", "null", "0.5", "{}")
    assert rows[5].meaning == "As `inner.x`."  # the same field of the same class, documented once
    assert D.yaml_value([1e-5, "null", "a b", {"k": None}]) == '[1e-5, "null", "a b", {k: null}]'


def test_a_field_without_a_comment_is_an_error_naming_it():
    with pytest.raises(D.DocError, match=r"_Undocumented\.b \(sec\.b\): no comment"):
        D.rows(_Undocumented, "sec")
    with pytest.raises(D.DocError, match=r"_Detached\.c"):
        D.rows(_Detached)


def test_cells_link_repository_paths_and_escape_markdown():
    cell = D.markdown_cell("see docs/collision.md and mnn_torch/runtime/starts.py; |q| < 1, `a|b`, package://mnn_torch/robots/x")
    assert "[collision.md](collision.md)" in cell and "[mnn_torch/runtime/starts.py](../mnn_torch/runtime/starts.py)" in cell
    assert "\\|q\\| &lt; 1" in cell and "package://mnn_torch/robots/x" in cell
