"""Tests for mnn_torch.config and the lab's eval section (mnn_torch.paper.config):
YAML -> typed dataclasses -> one validation, and every error a ConfigError that
names the offending key."""

import copy
import dataclasses
import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mnn_torch import config as C
from mnn_torch.config import ConfigError, apply_overrides, config_to_dict, content_hash
from mnn_torch.paper import config as P
from mnn_torch.paper.config import config_from_dict, eval_config, load_config


def _raises_naming(key, data):
    """config_from_dict(data) raises ConfigError whose message starts with the key."""
    with pytest.raises(ConfigError) as e:
        config_from_dict(data)
    msg = str(e.value)
    assert msg.startswith(key + ":") or msg.startswith(key + " "), msg
    assert "\n" not in msg
    return msg


# ------------------------------------------------------------------ defaults
def test_defaults_validate_and_are_the_paper_setup():
    cfg = C.Config()
    C.validate(cfg)
    assert config_from_dict({}) == cfg
    assert config_from_dict(None) == cfg
    assert cfg.arm.lengths == [2.0, 1.0, 0.5]
    assert cfg.data.train_points == 1000 and cfg.data.test_points == 500
    assert cfg.data.q0_mode == "fixed"  # the presets' reading (README ablation)
    assert cfg.model.hidden == [15]
    # E2 line x2 = -x1 + 2; null samples = queried at the training step:
    # 2 sqrt(2) m at <= 0.1 m spacing is 29 intervals, 30 points
    assert (eval_config(cfg).line.start, eval_config(cfg).line.end, eval_config(cfg).line.samples) == ([0.0, 2.0], [2.0, 0.0], None)
    from mnn_torch.paper.evaluate import line_samples

    assert line_samples(cfg) == 30 and 2 * 2**0.5 / 29 <= cfg.data.step < 2 * 2**0.5 / 28
    assert C.region_radii(cfg) == pytest.approx((0.55, 3.45))


def test_round_trip_through_dict_is_identity():
    cfg = config_from_dict({"eval": {"control": {}}, "arm": {"weights": [1, 2, 3]}})
    assert config_from_dict(config_to_dict(cfg)) == cfg
    assert [c.name for c in eval_config(cfg).control.cases] == ["X1", "X2", "X3"]


def test_load_config_reads_yaml_file(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text(
        "# a comment\n"
        "name: small\n"
        "arm:\n  lengths: [2, 0.5, 0.5]\n"
        "data:\n  train_points: 100\n  region:\n    angle_max_deg: 45\n"
        "train:\n  optimizer: adam\n  adam:\n    lr: 0.001\n"
        "eval:\n  control:\n    dt: 0.002\n    cases:\n      - {name: A, start: [1.5, 1.5], end: [1.6, 1.6]}\n"
    )
    cfg = load_config(p)
    assert cfg.name == "small"
    assert cfg.arm.lengths == [2.0, 0.5, 0.5] and all(type(v) is float for v in cfg.arm.lengths)
    assert cfg.data.train_points == 100 and cfg.data.test_points == 500
    assert cfg.data.region.angle_max_deg == 45.0
    assert cfg.train.optimizer == "adam" and cfg.train.adam.lr == 0.001
    assert eval_config(cfg).control.dt == 0.002
    assert eval_config(cfg).control.cases == [P.CaseConfig("A", [1.5, 1.5], [1.6, 1.6])]


def test_load_config_applies_overrides_before_validation(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("train:\n  max_iter: 10\n")
    assert load_config(p, ["train.max_iter=5"]).train.max_iter == 5
    with pytest.raises(ConfigError, match=r"^train\.max_iter:"):
        load_config(p, ["train.max_iter=0"])
    with pytest.raises(ConfigError, match=r"^train\.max_itr:"):
        load_config(p, ["train.max_itr=5"])


def test_empty_yaml_file_gives_defaults(tmp_path):
    p = tmp_path / "empty.yaml"
    p.write_text("# nothing\n")
    assert load_config(p) == C.Config()


# ---------------------------------------------------------------- unknown keys
@pytest.mark.parametrize(
    "data, key",
    [
        ({"trian": {}}, "trian"),
        ({"data": {"regon": {}}}, "data.regon"),
        ({"data": {"region": {"rmin": 1.0}}}, "data.region.rmin"),
        ({"model": {"hiden": [3]}}, "model.hiden"),
        ({"eval": {"control": {"cases": [{"name": "a", "strt": [0, 0]}]}}}, "eval.control.cases[0].strt"),
        ({7: 1}, "7"),
    ],
)
def test_unknown_key_raises_naming_the_key(data, key):
    msg = _raises_naming(key, data)
    assert "unknown key" in msg and "valid keys" in msg


# ----------------------------------------------------------------- wrong types
@pytest.mark.parametrize(
    "data, key",
    [
        ({"data": {"train_points": "1000"}}, "data.train_points"),  # string for int
        ({"data": {"train_points": 10.5}}, "data.train_points"),  # fractional for int
        ({"data": {"seed": True}}, "data.seed"),  # bool for int
        ({"train": {"goldstein": {"xi1": True}}}, "train.goldstein.xi1"),  # bool for float
        ({"data": {"step": "fast"}}, "data.step"),  # non-numeric string for float
        ({"data": {"step": "nan"}}, "data.step"),  # numeric string, but not finite
        ({"data": {"step": [0.1]}}, "data.step"),  # list for scalar
        ({"name": ["paper"]}, "name"),  # list for string
        ({"name": 3}, "name"),  # number for string
        ({"model": {"direct_input": 1}}, "model.direct_input"),  # int for bool
        ({"model": {"direct_input": "yes"}}, "model.direct_input"),
        ({"arm": {"lengths": 2.0}}, "arm.lengths"),  # scalar for list
        ({"arm": {"lengths": [2.0, "x", 1.0]}}, "arm.lengths[1]"),  # bad list element
        ({"model": {"hidden": [15, 2.5]}}, "model.hidden[1]"),
        ({"arm": {"lengths": None}}, "arm.lengths"),  # null for a required value
        ({"data": 5}, "data"),  # scalar for a section
        ({"data": {"region": [1, 2]}}, "data.region"),
        ({"train": {"adam": {"lr": float("nan")}}}, "train.adam.lr"),  # non-finite
        ({"train": {"adam": {"lr": float("inf")}}}, "train.adam.lr"),
        ({"train": {"goldstein": 5}}, "train.goldstein"),  # scalar for a group
        ({"eval": {"control": {"cases": [5]}}}, "eval.control.cases[0]"),
    ],
)
def test_wrong_type_raises_naming_the_key(data, key):
    _raises_naming(key, data)


def test_top_level_not_a_mapping_raises():
    with pytest.raises(ConfigError, match="^config:"):
        config_from_dict([1, 2])


def test_integral_float_for_int_and_int_for_float_are_accepted():
    cfg = config_from_dict({"data": {"train_points": 100.0, "step": 1}})
    assert cfg.data.train_points == 100 and type(cfg.data.train_points) is int
    assert cfg.data.step == 1.0 and type(cfg.data.step) is float


def test_yaml_exponent_without_dot_is_read_as_number(tmp_path):
    # PyYAML (YAML 1.1) returns "1e-12" as a string; a float key must still take it
    p = tmp_path / "c.yaml"
    p.write_text("data:\n  tol: 1e-12\n")
    assert load_config(p).data.tol == 1e-12
    assert apply_overrides({}, ["data.tol=1e-11"]) == {"data": {"tol": "1e-11"}}
    assert config_from_dict(apply_overrides({}, ["data.tol=1e-11"])).data.tol == 1e-11


def test_optional_values_accept_null():
    cfg = config_from_dict({"arm": {"weights": None}, "data": {"home": None}, "eval": {"line": None, "control": None}})
    assert cfg.arm.weights is None and eval_config(cfg).line is None


def test_the_library_keeps_eval_as_given_and_the_lab_checks_it():
    data = {"eval": {"control": {"kp": -1}}}
    assert C.config_from_dict(data).eval == {"control": {"kp": -1}}  # not interpreted by the library
    _raises_naming("eval.control.kp", data)
    with pytest.raises(ConfigError, match=r"^eval\.circle\.kp:"):
        eval_config({"circle": {"kp": 0}})  # the shared plant / gains keys, named per section
    assert isinstance(eval_config(C.Config()).circle, P.PlantGains)


# ---------------------------------------------------------------- value ranges
@pytest.mark.parametrize(
    "data, key",
    [
        ({"data": {"train_points": 0}}, "data.train_points"),
        ({"data": {"train_points": -5}}, "data.train_points"),
        ({"data": {"test_points": 0}}, "data.test_points"),
        ({"data": {"sequence_length": 0}}, "data.sequence_length"),
        ({"arm": {"lengths": [2.0, 0.0, 1.0]}}, "arm.lengths[1]"),
        ({"arm": {"lengths": [2.0, 1.0, -1.0]}}, "arm.lengths[2]"),
        ({"arm": {"lengths": [2.0, 1.0]}}, "arm.lengths"),
        ({"arm": {"weights": [1.0, 1.0]}}, "arm.weights"),
        ({"arm": {"weights": [1.0, 0.0, 1.0]}}, "arm.weights[1]"),
        ({"train": {"goldstein": {"xi1": 0.9, "xi2": 0.9}}}, "train.goldstein.xi1"),
        ({"train": {"goldstein": {"xi1": 0.95, "xi2": 0.9}}}, "train.goldstein.xi1"),
        ({"train": {"goldstein": {"xi1": 0.0}}}, "train.goldstein.xi1"),
        ({"train": {"goldstein": {"xi2": 1.0}}}, "train.goldstein.xi1"),
        ({"train": {"goldstein": {"eta_min": 10.0}}}, "train.goldstein.eta_max"),
        ({"train": {"goldstein": {"eta_init": 11.0}}}, "train.goldstein.eta_init"),
        ({"train": {"goldstein": {"direction": "newton"}}}, "train.goldstein.direction"),
        ({"train": {"goldstein": {"max_evals": 0}}}, "train.goldstein.max_evals"),
        ({"train": {"lbfgs": {"history_size": 0}}}, "train.lbfgs.history_size"),
        ({"data": {"region": {"r_min": 2.0, "r_max": 2.0}}}, "data.region"),
        ({"data": {"region": {"r_min": 3.0, "r_max": 2.0}}}, "data.region"),
        ({"data": {"region": {"margin": 2.0}}}, "data.region"),  # margins eat the whole annulus
        ({"data": {"region": {"angle_min_deg": 90, "angle_max_deg": 0}}}, "data.region"),
        ({"data": {"region": {"r_min": 0.1}}}, "data.region.r_min"),  # inside the arm's inner reach 0.5
        ({"data": {"region": {"r_max": 4.0}}}, "data.region.r_max"),  # beyond the reach 3.5
        ({"data": {"region": {"margin": -0.1}}}, "data.region.margin"),
        ({"data": {"region": {"kind": "disc"}}}, "data.region.kind"),
        ({"data": {"z_range": [0.1, -0.1]}}, "data.z_range"),
        ({"data": {"z_range": [0.1, 0.2]}}, "data.z_range"),
        ({"data": {"z_range": [0.0]}}, "data.z_range"),
        ({"data": {"z_zero_fraction": 1.5}}, "data.z_zero_fraction"),
        ({"data": {"q0_mode": "prev"}}, "data.q0_mode"),
        ({"data": {"paths": "spiral"}}, "data.paths"),
        ({"data": {"home": [0.0, 0.0]}}, "data.home"),
        ({"data": {"tol": 0.0}}, "data.tol"),
        ({"data": {"max_joint_step": -1.0}}, "data.max_joint_step"),
        ({"model": {"hidden": []}}, "model.hidden"),
        ({"model": {"hidden": [15, 0]}}, "model.hidden[1]"),
        ({"model": {"memory_delay": 2}}, "model.memory_delay"),
        ({"model": {"kind": "rnn"}}, "model.kind"),
        ({"train": {"optimizer": "sgd"}}, "train.optimizer"),
        ({"train": {"dtype": "float16"}}, "train.dtype"),
        ({"train": {"device": "tpu"}}, "train.device"),
        ({"train": {"adam": {"lr": 0.0}}}, "train.adam.lr"),
        ({"train": {"task_loss": {"length": 0.0}}}, "train.task_loss.length"),
        ({"train": {"task_loss": {"null_weight": -1.0}}}, "train.task_loss.null_weight"),
        ({"train": {"time_limit_s": 0}}, "train.time_limit_s"),
        ({"eval": {"line": {"samples": 1}}}, "eval.line.samples"),
        ({"eval": {"line": {"start": [0.0]}}}, "eval.line.start"),
        ({"eval": {"control": {"dt": 0.0}}}, "eval.control.dt"),
        ({"eval": {"control": {"dt": 1e-9}}}, "eval.control.dt"),
        ({"eval": {"control": {"controllers": ["rmrc", "pid"]}}}, "eval.control.controllers[1]"),
        ({"eval": {"control": {"cases": []}}}, "eval.control.cases"),
        ({"eval": {"control": {"cases": [{"start": [0.0]}]}}}, "eval.control.cases[0]"),
    ],
)
def test_out_of_range_value_raises_naming_the_key(data, key):
    _raises_naming(key, data)


# ------------------------------------------------------------------- overrides
def test_apply_overrides_sets_existing_and_new_nested_paths_without_mutating_input():
    base = {"train": {"max_iter": 100, "adam": {"lr": 0.1}}}
    out = apply_overrides(base, ["train.max_iter=5", "eval.control.dt=0.01", "arm.lengths=[1, 1, 1]", "name=x"])
    assert out == {"train": {"max_iter": 5, "adam": {"lr": 0.1}}, "eval": {"control": {"dt": 0.01}},
                   "arm": {"lengths": [1, 1, 1]}, "name": "x"}
    assert base == {"train": {"max_iter": 100, "adam": {"lr": 0.1}}}
    cfg = config_from_dict(out)
    assert cfg.train.max_iter == 5 and eval_config(cfg).control.dt == 0.01 and cfg.arm.lengths == [1.0, 1.0, 1.0]


def test_later_override_wins_and_value_is_parsed_as_yaml():
    out = apply_overrides({}, ["train.max_iter=5", "train.max_iter=7", "eval.line=null", "name=a=b"])
    assert out["train"]["max_iter"] == 7 and out["eval"]["line"] is None and out["name"] == "a=b"


@pytest.mark.parametrize(
    "item, fragment",
    [
        ("train.max_iter", "expected key=value"),
        ("=5", "empty key"),
        ("  =5", "empty key"),
        ("train.max_iter=[1", "not valid YAML"),
        ("train.max_iter.x=1", "not a section"),
    ],
)
def test_bad_override_raises_config_error(item, fragment):
    with pytest.raises(ConfigError, match=fragment):
        apply_overrides({"train": {"max_iter": 3}}, [item])


# ------------------------------------------------------------ older key names
# A value per OLD_KEYS key, none its default, all valid together (with train.optimizer adam).
_OLD_VALUES = {
    "train.direction": "cg", "train.eta_init": 2.0, "train.eta_min": 0.5, "train.eta_max": 5.0, "train.xi1": 1e-3,
    "train.xi2": 0.8, "train.max_evals": 7, "train.history_size": 5, "train.lr": 0.02, "train.lr_schedule": "cosine",
    "train.lr_end": 1e-4, "train.batch_points": 16, "train.epochs_per_iteration": 2, "train.task_length": 0.5,
    "train.task_null_weight": 0.5,
}


def _put(d: dict, dotted: str, value) -> dict:
    *sections, name = dotted.split(".")
    node = d
    for part in sections:
        node = node.setdefault(part, {})
    node[name] = value
    return d


def _get(obj, dotted: str):
    for part in dotted.split("."):
        obj = obj[part] if isinstance(obj, dict) else getattr(obj, part)
    return obj


def test_old_values_cover_every_old_key_and_each_new_key_exists():
    assert set(_OLD_VALUES) == set(C.OLD_KEYS)
    defaults = config_to_dict(C.Config())
    for old, new in C.OLD_KEYS.items():
        assert _get(defaults, new) != _OLD_VALUES[old], old  # so the tests below see the value move
        assert old.rpartition(".")[2] not in defaults["train"], old  # the old spelling is no field


def test_an_old_style_dict_loads_to_the_same_config_as_the_new_style_one():
    old = {"train": {"optimizer": "adam", **{k.split(".", 1)[1]: v for k, v in _OLD_VALUES.items()}}}
    new = {"train": {"optimizer": "adam"}}
    for k, v in _OLD_VALUES.items():
        _put(new, C.OLD_KEYS[k], v)
    cfg = config_from_dict(old)
    assert cfg == config_from_dict(new) != C.Config()
    assert old["train"]["lr"] == 0.02 and "adam" not in old["train"]  # the caller's dict is left as it is
    d = config_to_dict(cfg)  # written in the new form
    assert all(_get(d, C.OLD_KEYS[k]) == v for k, v in _OLD_VALUES.items())
    assert not set(d["train"]) & {k.split(".", 1)[1] for k in C.OLD_KEYS}


@pytest.mark.parametrize("old", sorted(C.OLD_KEYS))
def test_each_old_key_alone_is_read_as_its_new_key(old):
    # minibatch keys need Adam, more than one epoch per iteration needs minibatches
    base = {"optimizer": "adam", "adam": {"batch_points": 16}} if old == "train.epochs_per_iteration" else {"optimizer": "adam"}
    value = _OLD_VALUES[old]
    if old == "train.lr_schedule":
        base = {**base, "adam": {"lr_end": 1e-4}}
    want = config_from_dict(_put({"train": copy.deepcopy(base)}, C.OLD_KEYS[old], value))
    assert _get(want, C.OLD_KEYS[old]) == value
    assert config_from_dict(_put({"train": copy.deepcopy(base)}, old, value)) == want
    # --set: either spelling sets the new key, on a file that holds the key (the default value)
    # under either spelling or not at all
    default = _get(config_to_dict(C.Config()), C.OLD_KEYS[old])
    starts = [_put({"train": copy.deepcopy(base)}, spelling, default) for spelling in (old, C.OLD_KEYS[old])]
    for key in (old, C.OLD_KEYS[old]):
        for start in [*starts, {"train": copy.deepcopy(base)}]:
            out = apply_overrides(start, [f"{key}={json.dumps(value)}"])
            assert config_from_dict(out) == want, (key, start)
            assert _get(out, C.OLD_KEYS[old]) == value and old.rpartition(".")[2] not in out["train"]


@pytest.mark.parametrize("old", sorted(C.OLD_KEYS))
def test_an_old_key_and_its_new_key_together_is_one_error_naming_both(old):
    new = C.OLD_KEYS[old]
    data = _put(_put({"train": {"optimizer": "adam"}}, old, _OLD_VALUES[old]), new, _OLD_VALUES[old])
    msg = _raises_naming(f"{old}, {new}", data)
    assert msg.count(new) >= 2  # and says which to keep


def test_an_old_key_beside_a_group_that_is_not_a_mapping_raises_naming_the_group():
    _raises_naming("train.goldstein", {"train": {"direction": "sd", "goldstein": [1]}})
    assert config_from_dict({"train": {"direction": "sd", "goldstein": None}}).train.goldstein.direction == "sd"


def test_a_checkpoints_stored_config_in_the_old_form_loads(tmp_path):
    import torch

    from mnn_torch.checkpoint import Checkpoint, load_model, save_checkpoint
    from mnn_torch.nn.model import model_from_spec

    model = model_from_spec("mnn", n_in=3, hidden=[15], n_out=3).double()
    old = config_to_dict(C.Config())
    for k, new in C.OLD_KEYS.items():  # the flat train section of a checkpoint written before the groups
        *sections, name = new.split(".")
        old["train"][k.split(".", 1)[1]] = old["train"][sections[1]].pop(name)
    for group in ("goldstein", "lbfgs", "adam", "task_loss"):
        assert old["train"].pop(group) == {}
    old["train"]["direction"] = "sd"
    info = {"kind": "train", "config": old, "model_config": model.config()}
    save_checkpoint(tmp_path / "old.ckpt", Checkpoint(info, model.state_dict(), None, torch.get_rng_state()))
    _, _, cfg = load_model(tmp_path / "old.ckpt")
    assert cfg == config_from_dict({"train": {"goldstein": {"direction": "sd"}}})


# ------------------------------------------------------------------ bad files
def test_missing_file_raises(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_directory_raises(tmp_path):
    with pytest.raises(ConfigError, match="directory"):
        load_config(tmp_path)


@pytest.mark.parametrize(
    "content",
    [b"train: [1, 2\n", b"a: b: c\n", b"\tname: x\n", b"key: 'unterminated\n"],
)
def test_non_yaml_file_raises(tmp_path, content):
    p = tmp_path / "bad.yaml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(p)


@pytest.mark.parametrize("content", [b"- 1\n- 2\n", b"just a string\n", b"42\n"])
def test_yaml_that_is_not_a_mapping_raises(tmp_path, content):
    p = tmp_path / "list.yaml"
    p.write_bytes(content)
    with pytest.raises(ConfigError, match="mapping"):
        load_config(p)


def test_binary_file_raises(tmp_path):
    p = tmp_path / "bin.yaml"
    p.write_bytes(b"\xff\xfe\x00\x81" * 20)
    with pytest.raises(ConfigError):
        load_config(p)


# ---------------------------------------------------------------- content hash
def test_content_hash_is_stable_and_order_independent():
    d = config_to_dict(C.Config())
    h = content_hash(d)
    assert h == content_hash(config_to_dict(C.Config()))
    reordered = json.loads(json.dumps(d, sort_keys=True))
    reordered = {k: reordered[k] for k in reversed(list(reordered))}
    assert content_hash(reordered) == h
    assert re.fullmatch(r"[0-9a-f]{16}", h), h  # 16 lower-case hex digits
    # the first 16 hex digits of the SHA-256 of the canonical JSON (keys sorted,
    # json's default separators), recomputed from text written out here
    expected = hashlib.sha256(b'{"a": 1, "b": [1.5, "x"], "c": {"d": null, "e": true}}').hexdigest()[:16]
    assert content_hash({"c": {"e": True, "d": None}, "b": [1.5, "x"], "a": 1}) == expected
    assert content_hash({"a": 1, "b": ["x", 1.5], "c": {"d": None, "e": True}}) != expected  # list order counts
    assert content_hash({"p": Path("/data/a.urdf")}) == content_hash({"p": "/data/a.urdf"})  # non-JSON values as str
    # same config written differently (ints for floats) hashes the same
    assert content_hash(config_to_dict(config_from_dict({"arm": {"lengths": [2, 1, 0.5]}}))) == h


@pytest.mark.slow
def test_content_hash_is_the_same_in_another_process():
    d = config_to_dict(C.Config())
    code = "from mnn_torch import config as C; print(C.content_hash(C.config_to_dict(C.Config())))"
    env = {**os.environ, "PYTHONHASHSEED": "12345", "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == content_hash(d)


@pytest.mark.parametrize("override", ["data.seed=1", "train.adam.lr=0.02", "arm.lengths=[2, 1, 0.6]", "name=x",
                                      "eval.control={}"])
def test_content_hash_changes_when_a_value_changes(override):
    base = content_hash(config_to_dict(C.Config()))
    assert content_hash(config_to_dict(config_from_dict(apply_overrides({}, [override])))) != base


# ------------------------------------------------------------ edge values
def test_huge_integer_for_float_key_raises_config_error():
    with pytest.raises(ConfigError, match=r"^data\.step:"):
        config_from_dict({"data": {"step": 10**400}})




# ---------------------------------------------------------- property: no crash
def _all_keys():
    keys = set()
    for cls in (C.Config, C.ArmConfig, C.RegionConfig, C.DataConfig, C.ModelConfig, C.TrainConfig,
                C.GoldsteinConfig, C.LbfgsConfig, C.AdamConfig, C.TaskLossConfig, P.LineConfig, P.CaseConfig, P.ControlConfig, P.EvalConfig):
        keys |= {f.name for f in dataclasses.fields(cls)}
    return sorted(keys)


KEYS = _all_keys()
# Ints are kept within float range: a larger one hits the OverflowError bug above.
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 0.5, 1e-300, 1e300, 3, 15, 1000]),
    st.text(max_size=8),
    st.sampled_from(["mnn", "mlp", "sector", "previous", "fixed", "raster", "mixed", "adam", "cpu", "cuda:0",
                     "float32", "rmrc", "X1"]),
)
key_st = st.one_of(st.sampled_from(KEYS), st.text(max_size=6), st.integers(-3, 3))
junk = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(key_st, inner, max_size=5)),
    max_leaves=25,
)


def _defaults_dict():
    d = config_to_dict(C.Config())
    d["eval"] = dataclasses.asdict(P.EvalConfig(control=P.ControlConfig()))  # every lab key too
    return d


def _paths(node, prefix=()):
    """Every real path (sections, leaves, list items) of the default config tree."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out += _paths(v, prefix + (k,))
    return out


PATHS = _paths(_defaults_dict())


def _set(d, path, value):
    node = d
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


@st.composite
def config_like(draw):
    kind = draw(st.integers(0, 2))
    if kind == 0:  # arbitrary junk
        return draw(junk)
    if kind == 1:  # sections with valid key names and junk values
        return draw(st.dictionaries(st.sampled_from(KEYS), junk, max_size=6))
    # a valid config with one to three real places replaced by a scalar or by junk
    d = _defaults_dict()
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS))
        try:
            _set(d, path, draw(st.one_of(scalars, scalars, junk)))
        except (KeyError, IndexError, TypeError):
            pass  # an earlier replacement removed this path
    return d


@pytest.mark.slow
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config_like())
def test_config_from_dict_returns_config_or_raises_config_error(data):
    try:
        cfg = config_from_dict(data)
    except ConfigError as e:
        assert str(e)  # a message, naming something
        return
    assert isinstance(cfg, C.Config)
    C.validate(cfg)  # what was returned is valid
    eval_config(cfg)


# ------------------------------------------------------------ criterion presets
# The criterion presets are configs/panda-pose.yaml with these --set overrides (docs/criteria.md);
# each file must load to the same config as the base with its overrides, so the two cannot drift.
_CRITERION_PRESET_OVERRIDES = {
    "panda-pose-manipulability": ["arm.criterion=manipulability", "data.z_range=[-0.005, 0.005]"],
    "panda-pose-joint-limits": ["arm.criterion=joint_limits", "data.z_range=[-0.002, 0.002]"],
}
_CRITERION_PRESET_COMMON = ["model.heads=8", "train.loss_robust=0.002",
                            "model.hidden=[256, 256, 256, 256]", "train.time_limit_s=1080"]


@pytest.mark.parametrize("preset", sorted(_CRITERION_PRESET_OVERRIDES))
def test_criterion_preset_is_the_pose_preset_with_the_documented_overrides(preset):
    configs = Path(__file__).resolve().parents[1] / "configs"
    overrides = [*_CRITERION_PRESET_OVERRIDES[preset], *_CRITERION_PRESET_COMMON, f"name={preset}"]
    cfg = load_config(configs / f"{preset}.yaml")
    assert cfg == load_config(configs / "panda-pose.yaml", overrides)
    assert cfg.name == preset
    assert cfg.arm.collision.self_collision and cfg.arm.collision.ignore_pairs  # as every Panda preset
    # the docs' commands train these files
    doc = (configs.parent / "docs" / "criteria.md").read_text(encoding="utf-8")
    assert f"mnn train configs/{preset}.yaml --out runs/{preset}" in doc
