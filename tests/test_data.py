"""Tests for mnn_torch.data: the E1 training and test sets (paper section 4) and
their file format.

The paper sets are built once per module (``paper_sets``) with the default
config: arm (2, 1, 0.5), 1000 training / 500 test points, q0 = previous point.
Every stored target is re-checked by evaluating the extended model F = (f, g)
(eq. 2) at it, independently of the solver's own residual.
"""

import json
import math

import numpy as np
import pytest
import torch

from mnn_torch import config as C
from mnn_torch.data.store import Dataset, DatasetError, load_dataset, save_dataset
from mnn_torch.data.build import build_datasets, data_hash
from mnn_torch.data.regions import default_home
from mnn_torch.config import config_from_dict
from mnn_torch.kinematics.planar import PlanarArm

ARRAYS = ("inputs", "targets", "q0", "sequence")


@pytest.fixture(scope="module")
def paper_sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper")
    cfg = C.config_from_dict({"data": {"q0_mode": "previous"}})  # the paper's wording (the default is fixed)
    train, test, from_cache = build_datasets(cfg, out_dir=root / "out", cache_dir=root / "cache")
    return {"cfg": cfg, "train": train, "test": test, "from_cache": from_cache, "root": root}


def _small_cfg(**data):
    d = {"train_points": 30, "test_points": 15, "sequence_length": 5}
    d.update(data)
    return C.config_from_dict({"data": d})


@pytest.fixture(scope="module")
def fixed_sets(tmp_path_factory):
    cfg = _small_cfg(q0_mode="fixed")
    train, test, _ = build_datasets(cfg, cache_dir=tmp_path_factory.mktemp("fixed"), use_cache=False)
    return cfg, train, test


def _assert_same_arrays(a: Dataset, b: Dataset):
    for k in ARRAYS:
        x, y = getattr(a, k), getattr(b, k)
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert np.array_equal(x, y), k


def _extended(ds: Dataset):
    arm = PlanarArm(ds.meta["arm"]["lengths"], ds.meta["arm"]["weights"])
    return arm.extended(torch.as_tensor(ds.targets), torch.as_tensor(ds.q0)).numpy()


# ---------------------------------------------------------------- paper sets
def test_paper_build_is_fresh_and_has_paper_sizes(paper_sets):
    assert paper_sets["from_cache"] is False
    train, test = paper_sets["train"], paper_sets["test"]
    assert train.inputs.shape == (1000, 3) and train.targets.shape == (1000, 3)
    assert test.inputs.shape == (500, 3) and test.targets.shape == (500, 3)
    assert train.meta["arm"]["lengths"] == [2.0, 1.0, 0.5]
    assert train.meta["q0_mode"] == "previous"


@pytest.mark.parametrize("split", ["train", "test"])
def test_every_kept_point_solves_the_extended_model(paper_sets, split):
    ds = paper_sets[split]
    # F(target; q0) = (x, z): recomputed from the stored arrays, not taken from the solver
    err = np.abs(_extended(ds) - ds.inputs).max()
    assert err <= 1e-9
    assert ds.meta["max_residual"] <= 1e-9
    assert np.isfinite(ds.targets).all() and np.isfinite(ds.q0).all()


@pytest.mark.parametrize("split", ["train", "test"])
def test_counts_match_meta(paper_sets, split):
    ds = paper_sets[split]
    c = ds.meta["counts"]
    assert c["kept"] == len(ds)
    assert c["requested"] == (1000 if split == "train" else 500)
    dropped = c["dropped_not_converged"] + c["dropped_branch_jump"] + c.get("dropped_shared_with_train", 0)
    assert c["kept"] + dropped == c["requested"]
    assert c["sequences"] >= np.unique(ds.sequence).size
    assert c["sequences"] == math.ceil(c["requested"] / ds.meta["sequence_length"])


def test_paper_sets_drop_no_points(paper_sets):
    # The default region keeps a 0.05 m margin from both singular boundaries, so every target solves.
    for split in ("train", "test"):
        assert paper_sets[split].meta["counts"]["kept"] == paper_sets[split].meta["counts"]["requested"]


def test_test_set_shares_no_point_with_train(paper_sets):
    a, b = paper_sets["train"].inputs.tolist(), paper_sets["test"].inputs.tolist()
    # brute force, one pair at a time (no numpy broadcasting, no chunks)
    best = min(math.dist(p, q) for p in b for q in a)
    best_x = min(math.dist(p[:2], q[:2]) for p in b for q in a)
    assert paper_sets["test"].meta["min_distance_to_train"] == pytest.approx(best, rel=1e-12)
    # not even a shared task-space position: no test point repeats a training one
    assert best >= best_x > 1e-9


def test_a_test_point_shared_with_train_is_removed_and_counted():
    from mnn_torch.data.store import Dataset
    from mnn_torch.data.build import _check_disjoint

    rng = np.random.default_rng(0)
    train = Dataset(rng.uniform(size=(30, 3)), rng.uniform(size=(30, 3)), np.zeros((30, 3)), np.arange(30) // 10, {})
    test_in = rng.uniform(size=(12, 3))
    shared = [2, 5, 11]
    test_in[shared] = train.inputs[[7, 0, 29]]
    test = Dataset(test_in.copy(), rng.uniform(size=(12, 3)), np.zeros((12, 3)), np.arange(12) // 4,
                   {"counts": {"kept": 12}})
    keep = [i for i in range(12) if i not in shared]
    _check_disjoint(train, test)
    np.testing.assert_array_equal(test.inputs, test_in[keep])
    assert test.meta["counts"] == {"kept": 9, "dropped_shared_with_train": 3}
    brute = min(math.dist(p, q) for p in test_in[keep].tolist() for q in train.inputs.tolist())
    assert test.meta["min_distance_to_train"] == pytest.approx(brute, rel=1e-12)


@pytest.mark.parametrize("split", ["train", "test"])
def test_inputs_lie_in_the_first_quadrant_region(paper_sets, split):
    ds = paper_sets[split]
    x = ds.inputs[:, :2]
    # arm (2, 1, 0.5): annulus [0.5, 3.5], shrunk by the default margin 0.05
    rad = np.hypot(x[:, 0], x[:, 1])
    assert rad.min() >= 0.55 - 1e-12 and rad.max() <= 3.45 + 1e-12
    assert x.min() >= -1e-12
    z = ds.inputs[:, 2]
    assert z.min() >= -0.1 and z.max() <= 0.1
    # the region is covered, not just touched: points in all four angle quarters and radius thirds
    ang = np.degrees(np.arctan2(x[:, 1], x[:, 0]))
    assert np.histogram(ang, bins=4, range=(0, 90))[0].min() > 0
    assert np.histogram(rad, bins=3, range=(0.55, 3.45))[0].min() > 0


@pytest.mark.parametrize("split", ["train", "test"])
def test_sequences_are_contiguous_with_constant_z(paper_sets, split):
    ds = paper_sets[split]
    seq = ds.sequence
    assert seq.dtype == np.int64
    assert (np.diff(seq) >= 0).all()  # each id forms one block, in order
    slices = ds.sequence_slices()
    assert len(slices) == np.unique(seq).size
    assert sum(s.stop - s.start for s in slices) == len(ds)
    for s in slices:
        assert (seq[s] == seq[s.start]).all()
        assert (ds.inputs[s, 2:] == ds.inputs[s.start, 2:]).all()
        assert s.stop - s.start <= ds.meta["sequence_length"]


def test_random_path_points_are_one_step_apart(paper_sets):
    step = paper_sets["cfg"].data.step
    ds = paper_sets["test"]  # the test set is all random walks
    for s in ds.sequence_slices():
        d = np.linalg.norm(np.diff(ds.inputs[s, :2], axis=0), axis=1)
        assert (np.isclose(d, step, rtol=0, atol=1e-9) | (d == 0)).all()


def test_training_path_points_are_about_a_step_apart(paper_sets):
    ds = paper_sets["train"]
    # mixed paths: a raster of 500 points (spacing ~ sqrt(area / 500)) and random walks (spacing = step)
    area = 0.5 * (math.pi / 2) * (3.45**2 - 0.55**2)
    h = math.sqrt(area / 500)
    step = paper_sets["cfg"].data.step
    for s in ds.sequence_slices():
        d = np.linalg.norm(np.diff(ds.inputs[s, :2], axis=0), axis=1)
        assert d.max() <= max(step, h) * 1.05
        assert d.min() >= 0.5 * min(step, h) or (d.min() == 0)


@pytest.mark.parametrize("split", ["train", "test"])
def test_q0_is_previous_kept_target_in_previous_mode(paper_sets, split):
    ds = paper_sets[split]
    home = np.array(default_home(3))
    assert ds.meta["home"] == home.tolist()
    for s in ds.sequence_slices():
        assert np.array_equal(ds.q0[s.start], home)
        assert np.array_equal(ds.q0[s.start + 1 : s.stop], ds.targets[s.start : s.stop - 1])


def test_q0_is_home_in_fixed_mode(fixed_sets):
    cfg, train, test = fixed_sets
    home = np.array(default_home(3))
    for ds in (train, test):
        assert ds.meta["q0_mode"] == "fixed"
        assert len(ds) > 0
        assert (ds.q0 == home).all()
        assert np.abs(_extended(ds) - ds.inputs).max() <= 1e-9


def test_kept_solutions_stay_on_one_branch(paper_sets):
    step = paper_sets["cfg"].data.max_joint_step
    for split in ("train", "test"):
        ds = paper_sets[split]
        for s in ds.sequence_slices():
            assert np.abs(np.diff(ds.targets[s], axis=0)).max(initial=0.0) <= step


# ------------------------------------------------------- determinism and cache
@pytest.mark.slow
def test_rebuilding_without_cache_is_bit_identical(paper_sets, tmp_path):
    train, test, from_cache = build_datasets(paper_sets["cfg"], cache_dir=tmp_path, use_cache=False)
    assert from_cache is False
    _assert_same_arrays(train, paper_sets["train"])
    _assert_same_arrays(test, paper_sets["test"])
    strip = lambda m: {k: v for k, v in m.items() if k != "solve_s"}  # noqa: E731
    assert strip(train.meta) == strip(paper_sets["train"].meta)
    assert not (tmp_path / "datasets").exists()  # use_cache=False writes no cache entry


def test_second_build_comes_from_cache_with_identical_arrays(paper_sets, tmp_path):
    root = paper_sets["root"]
    train, test, from_cache = build_datasets(paper_sets["cfg"], out_dir=tmp_path, cache_dir=root / "cache")
    assert from_cache is True
    _assert_same_arrays(train, paper_sets["train"])
    _assert_same_arrays(test, paper_sets["test"])
    # the files written to out_dir hold the same data
    for split in ("train", "test"):
        _assert_same_arrays(load_dataset(tmp_path / f"{split}.npz"), paper_sets[split])
        _assert_same_arrays(load_dataset(root / "out" / f"{split}.npz"), paper_sets[split])


@pytest.mark.parametrize(
    "override",
    ["data.seed=1", "data.train_points=999", "data.q0_mode=previous", "data.region.margin=0.1",
     "arm.lengths=[2, 1, 0.6]", "arm.weights=[1, 2, 1]", "data.tol=1.0e-11"],
)
def test_changing_a_data_key_changes_the_cache_key(override):
    base = C.Config()
    changed = C.config_from_dict(C.apply_overrides({}, [override]))
    assert data_hash(changed) != data_hash(base)


@pytest.mark.parametrize("override", ["train.max_iter=5", "model.hidden=[20]", "name=other"])
def test_non_data_keys_do_not_change_the_cache_key(override):
    assert data_hash(C.config_from_dict(C.apply_overrides({}, [override]))) == data_hash(C.Config())


def test_changed_config_is_not_served_from_cache_and_damaged_entry_is_rebuilt(tmp_path):
    cfg = _small_cfg()
    a_train, _, fc = build_datasets(cfg, cache_dir=tmp_path)
    assert fc is False
    _, _, fc = build_datasets(_small_cfg(seed=7), cache_dir=tmp_path)
    assert fc is False
    # damage the first entry: it is rebuilt, to the same arrays
    entry = tmp_path / "datasets" / data_hash(cfg) / "train.npz"
    entry.write_bytes(entry.read_bytes()[:100])
    b_train, _, fc = build_datasets(cfg, cache_dir=tmp_path)
    assert fc is False
    _assert_same_arrays(a_train, b_train)
    _, _, fc = build_datasets(cfg, cache_dir=tmp_path)
    assert fc is True


# ---------------------------------------------------------------- file format
def test_files_load_without_pickle_with_documented_dtypes(paper_sets):
    path = paper_sets["root"] / "out" / "train.npz"
    with np.load(path, allow_pickle=False) as f:
        assert set(f.files) == {"inputs", "targets", "q0", "sequence", "meta"}
        for k in ("inputs", "targets", "q0"):
            assert f[k].dtype == np.float64 and f[k].shape == (1000, 3)
        assert f["sequence"].dtype == np.int64 and f["sequence"].shape == (1000,)
        assert f["meta"].shape == () and f["meta"].dtype.kind == "U"
        meta = json.loads(str(f["meta"]))
    assert meta["format_version"] == 1 and meta["data_hash"] == data_hash(paper_sets["cfg"])


def test_load_missing_file_raises_dataset_error(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        load_dataset(tmp_path / "nope.npz")


def test_load_truncated_file_raises_dataset_error(paper_sets, tmp_path):
    blob = (paper_sets["root"] / "out" / "train.npz").read_bytes()
    for cut in (10, len(blob) // 2, len(blob) - 10):
        p = tmp_path / f"cut{cut}.npz"
        p.write_bytes(blob[:cut])
        with pytest.raises(DatasetError):
            load_dataset(p)


@pytest.mark.parametrize("content", [b"inputs,targets\n1,2\n", b"", b"\x00\xff" * 50])
def test_load_non_npz_file_raises_dataset_error(tmp_path, content):
    p = tmp_path / "bad.npz"
    p.write_bytes(content)
    with pytest.raises(DatasetError):
        load_dataset(p)


def test_load_directory_or_plain_npy_raises_dataset_error(tmp_path):
    with pytest.raises(DatasetError):
        load_dataset(tmp_path)
    p = tmp_path / "a.npy"
    np.save(p, np.zeros(3))
    with pytest.raises(DatasetError):
        load_dataset(p)


def _write_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_load_rejects_foreign_or_inconsistent_npz(paper_sets, tmp_path):
    ds = paper_sets["test"]
    good = dict(inputs=ds.inputs, targets=ds.targets, q0=ds.q0, sequence=ds.sequence, meta=np.array(json.dumps(ds.meta)))
    cases = {
        "missing": {k: v for k, v in good.items() if k != "q0"},
        "version": {**good, "meta": np.array(json.dumps({**ds.meta, "format_version": 99}))},
        "badjson": {**good, "meta": np.array("{not json")},
        "shape": {**good, "targets": ds.targets[:-1]},
        "width": {**good, "inputs": ds.inputs[:, :2]},
        "nan": {**good, "targets": np.where(np.arange(len(ds))[:, None] == 3, np.nan, ds.targets)},
        "pickled": {**good, "meta": np.array([ds.meta], dtype=object)},
    }
    for name, arrays in cases.items():
        with pytest.raises(DatasetError):
            load_dataset(_write_npz(tmp_path / f"{name}.npz", **arrays))
    # the unmodified arrays do load
    _assert_same_arrays(load_dataset(_write_npz(tmp_path / "good.npz", **good)), ds)


def test_save_load_round_trip_is_exact(paper_sets, tmp_path):
    ds = paper_sets["train"]
    save_dataset(ds, tmp_path / "sub" / "t.npz")
    back = load_dataset(tmp_path / "sub" / "t.npz")
    _assert_same_arrays(back, ds)
    assert back.meta == ds.meta
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["t.npz"]  # no temp file left behind


@pytest.mark.parametrize("single", [False, True])
def test_padded_unpad_round_trip(paper_sets, single):
    ds = paper_sets["test"]
    u, y, mask = ds.padded(single_sequence=single)
    B = 1 if single else len(ds.sequence_slices())
    assert u.shape[0] == B and y.shape[0] == B and mask.shape == u.shape[:2]
    assert u.dtype == torch.float64
    assert mask.sum().item() == len(ds)
    assert torch.isfinite(u).all() and torch.isfinite(y).all()
    assert np.array_equal(ds.unpad(u, single_sequence=single), ds.inputs)
    assert np.array_equal(ds.unpad(y, single_sequence=single), ds.targets)
    # valid steps come first in each row, then padding
    m = mask.numpy()
    assert (np.diff(m, axis=1) <= 0).all()


def test_padded_rows_hold_one_sequence_each_in_order(paper_sets):
    ds = paper_sets["train"]
    u, y, mask = ds.padded(dtype=torch.float32)
    assert u.dtype == torch.float32
    for b, s in enumerate(ds.sequence_slices()):
        k = s.stop - s.start
        assert mask[b, :k].eq(1).all() and mask[b, k:].eq(0).all()
        np.testing.assert_array_equal(u[b, :k].numpy(), ds.inputs[s].astype(np.float32))


def _foreign(kind):
    meta = {"format_version": 1, "arm": {"lengths": [1.0, 1.0, 1.0]}}
    a = dict(inputs=np.zeros((2, 3)), targets=np.zeros((2, 3)), q0=np.zeros((2, 3)),
             sequence=np.zeros(2, np.int64), meta=np.array(json.dumps(meta)))
    if kind == "0d_inputs":
        a["inputs"] = np.array(1.0)
    elif kind == "string_inputs":
        a["inputs"] = np.array([["a", "b", "c"]] * 2)
    elif kind == "arm_not_a_mapping":
        a["meta"] = np.array(json.dumps({**meta, "arm": [1, 1, 1]}))
    elif kind == "lengths_not_a_list":
        a["meta"] = np.array(json.dumps({**meta, "arm": {"lengths": 3}}))
    elif kind == "fractional_sequence_ids":
        a["sequence"] = np.array([0.5, 1.7])
    elif kind == "string_sequence_ids":
        a["sequence"] = np.array(["a", "b"])
    return a


@pytest.mark.parametrize("kind", ["0d_inputs", "string_inputs", "arm_not_a_mapping", "lengths_not_a_list",
                                  "fractional_sequence_ids", "string_sequence_ids"])
def test_load_npz_with_wrong_array_kinds_raises_dataset_error(tmp_path, kind):
    p = _write_npz(tmp_path / f"{kind}.npz", **_foreign(kind))
    with pytest.raises(DatasetError):
        load_dataset(p)


def test_outside_test_set_lies_in_the_documented_band_beyond_the_training_sector():
    from mnn_torch.data.regions import OutsideBand, Sector

    cfg = config_from_dict({"data": {"train_points": 60, "test_points": 60, "sequence_length": 10, "test_region": "outside"}})
    _, te, _ = build_datasets(cfg, use_cache=False)
    assert te.meta["test_region"] == "outside" and len(te) > 0
    x = te.inputs[:, :2]
    r, ang = np.hypot(x[:, 0], x[:, 1]), np.degrees(np.arctan2(x[:, 1], x[:, 0]))
    # the band by hand: angles [-10, 100] deg, radii [0.55 - 0.025, 3.45 + 0.025] m, not in [0, 90] x [0.55, 3.45]
    in_wide = (ang >= -10 - 1e-9) & (ang <= 100 + 1e-9) & (r >= 0.525 - 1e-12) & (r <= 3.475 + 1e-12)
    in_train = (ang >= 0) & (ang <= 90) & (r >= 0.55) & (r <= 3.45)
    assert in_wide.all() and not in_train.any()
    assert (r >= 0.5).all() and (r <= 3.5).all()  # within the arm's reach
    band = OutsideBand.from_config(cfg)
    assert band.outer == Sector(0.525, 3.475, math.radians(-10), math.radians(100))
    # both sides of the quadrant are used
    assert (ang < 0).any() and (ang > 90).any()


def test_test_region_is_validated_and_inside_keeps_the_old_cache_key():
    from mnn_torch.config import ConfigError
    from mnn_torch.data.build import data_hash

    with pytest.raises(ConfigError, match="data.test_region"):
        config_from_dict({"data": {"test_region": "beyond"}})
    with pytest.raises(ConfigError, match="data.test_region"):
        config_from_dict({"data": {"test_region": "outside", "region": {"angle_min_deg": 0, "angle_max_deg": 350}}})
    inside, outside = config_from_dict({}), config_from_dict({"data": {"test_region": "outside"}})
    assert data_hash(inside) != data_hash(outside)
    # the key of the default is computed without the new field (checkpoints made before it still evaluate)
    from mnn_torch.config import config_to_dict, content_hash
    from mnn_torch.data.store import FORMAT_VERSION

    full = config_to_dict(inside)
    # the config as it was before test_region, arm.masses and the URDF-arm keys existed
    old_arm = {k: full["arm"][k] for k in ("lengths", "weights")}
    old = {k: v for k, v in full["data"].items() if k not in ("test_region", "angle_step_deg")}
    old["region"] = {k: v for k, v in old["region"].items()
                     if k not in ("center", "half_size", "max_angle_deg", "reach_m", "reach_deg")}
    assert data_hash(inside) == content_hash({"v": FORMAT_VERSION, "arm": old_arm, "data": old})
