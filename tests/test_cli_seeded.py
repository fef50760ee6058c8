"""`mnn solve --seed` / `--seeds FILE`: seeded solving through the command line, end to end on
a tiny seeded Panda pose network trained by `mnn train` itself.

The targets are flange poses of postures drawn inside the joint limits, computed by pinocchio
(independent of mnn_torch's kinematics), and the seeds those postures moved by 0.05 rad. The
checks are independent of the solver: the returned q reaches the target (pinocchio's FK), the
reported displacement and largest joint move are |q - seed| and max_i |q_i - seed_i| of the
printed q and seed, the seed written back is the seed given; bad seeds are one error line
naming the row, never a traceback.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import torch

from cli_call import call
from conftest import ROOT, cache_dir

URDF = ROOT / "mnn_torch" / "robots" / "panda.urdf"
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
ROUTES = {"direct", "steps", "restart", "none", "proposal"}
OFFSET = 0.05  # rad: seed = the target's posture + OFFSET (kept inside the limits)
B = 5  # targets

CONFIG = """\
name: ws-tiny
arm: {urdf: package://mnn_torch/robots/panda.urdf, tip_link: panda_link8, task: pose}
data:
  region: {kind: seeded, reach_m: 0.1, reach_deg: 20}
  home: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
  train_points: 2000
  test_points: 200
  sequence_length: 1
  paths: random
  z_range: [-0.01, 0.01]
  z_zero_fraction: 0.8
model: {kind: mlp, hidden: [32, 32], activation: silu, init_range: null}
train: {optimizer: adam, lr: 0.003, lr_schedule: cosine, lr_end: 1.0e-5, batch_points: 256, epochs_per_iteration: 1, loss: task, task_null_weight: 0.25, max_iter: 20, patience: 1000, dtype: float32, checkpoint_every: 4}
eval:
  line: null
  # a short loop: 0.2 m across, the flange turned by 30 degrees, in 1.2 s at 2 ms ticks
  track: {center: [0.45, 0.0, 0.45], semi_axes: [0.05, 0.1], tilt_deg: 30, period: 1.2, hold: 0.1, dt: 0.002}
"""


pytestmark = pytest.mark.usefixtures("mnn_cache")


# ------------------------------------------------------------ helpers
class Panda:
    """pinocchio's Panda: joint limits and the flange (panda_link8) pose in panda_link0's frame."""

    def __init__(self):
        self.model = pin.buildModelFromUrdf(str(URDF))
        self.data = self.model.createData()
        self.idx = [self.model.joints[self.model.getJointId(n)].idx_q for n in JOINTS]
        self.lo = np.array([self.model.lowerPositionLimit[i] for i in self.idx])
        self.hi = np.array([self.model.upperPositionLimit[i] for i in self.idx])
        self.tip, self.base = self.model.getFrameId("panda_link8"), self.model.getFrameId("panda_link0")

    def pose(self, q) -> tuple:
        """(p (3,), R (3, 3)) of the flange at the 7 joint values q."""
        qp = pin.neutral(self.model)
        qp[self.idx] = q
        pin.forwardKinematics(self.model, self.data, qp)
        pin.updateFramePlacements(self.model, self.data)
        rel = self.data.oMf[self.base].inverse() * self.data.oMf[self.tip]
        return rel.translation.copy(), rel.rotation.copy()

    def target_row(self, q) -> list:
        """x, y, z, qw, qx, qy, qz of the flange at q."""
        p, R = self.pose(q)
        quat = pin.Quaternion(R)
        quat.normalize()
        return [*p.tolist(), quat.w, quat.x, quat.y, quat.z]

    def reaches(self, q, row, tol: float = 1e-9) -> bool:
        """Does q put the flange at the target row (position and rotation to tol)?"""
        p, R = self.pose(q)
        w, x, y, z = row[3:]
        R_t = pin.Quaternion(w, x, y, z).toRotationMatrix()
        return bool(np.linalg.norm(p - np.asarray(row[:3])) <= tol and np.linalg.norm(R - R_t) <= tol)


def one_error(code, out, err, *fragments):
    """A refusal: exit code 2, exactly one non-empty stderr line naming the fragments, no traceback."""
    assert "Traceback" not in out + err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for f in fragments:
        assert f in lines[0], lines[0]
    assert code == 2, (code, err)
    return lines[0]


def check_results(panda, rows, seeds, q, seed, displacement, max_joint_move, status) -> None:
    """The properties every seeded result must have, checked from the printed values alone."""
    np.testing.assert_array_equal(seed, seeds)  # the seed written back is the seed given
    np.testing.assert_allclose(displacement, np.linalg.norm(q - seed, axis=1), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(max_joint_move, np.abs(q - seed).max(axis=1), rtol=1e-12, atol=1e-15)
    assert list(status) == ["reachable"] * len(rows), status  # seeds 0.05 rad from a solution: all in reach
    for i in range(len(rows)):
        assert panda.reaches(q[i], rows[i]), i
        assert np.all((q[i] >= panda.lo) & (q[i] <= panda.hi)), i


# ------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def panda():
    return Panda()


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory) -> Path:
    """The tiny seeded pose network, trained through `mnn train`."""
    folder = tmp_path_factory.mktemp("ws-tiny")
    config = folder / "ws-tiny.yaml"
    config.write_text(CONFIG)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MNN_CACHE", str(cache_dir(tmp_path_factory)))
        code, out, err = call(["train", config, "--out", folder / "run", "--json"])
    assert code == 0, err
    assert json.loads(out)["iterations"] == 20
    return folder / "run" / "best.ckpt"


@pytest.fixture(scope="module")
def problem(panda):
    """(targets (B, 7) x, y, z, qw, qx, qy, qz; seeds (B, 7)): flange poses of postures drawn
    uniformly inside the limits (0.1 rad margin) and those postures + OFFSET rad."""
    gen = np.random.default_rng(20030)
    q = gen.uniform(panda.lo + 0.1, panda.hi - 0.1, size=(B, 7))
    seeds = q + OFFSET
    assert np.all((seeds >= panda.lo) & (seeds <= panda.hi))
    return np.array([panda.target_row(qq) for qq in q]), seeds


def _csv(path: Path, rows: np.ndarray, header=None) -> Path:
    lines = ([",".join(header)] if header else []) + [",".join(repr(float(v)) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


# ------------------------------------------------------------ eval
def test_eval_of_the_seeded_network_reports_finite_errors_skips_the_circle_and_tracks_the_loop(ckpt, tmp_path):
    code, out, err = call(["eval", ckpt, "--out", tmp_path / "ev", "--animate", "--json"])
    assert code == 0, err
    rep = json.loads(out)
    assert math.isfinite(rep["sse"]) and math.isfinite(rep["sset"])
    assert "circle" in rep["skipped"] and "animate" not in rep["skipped"]
    track = rep["tracking"]["track"]
    assert track["path"]["span_m"] == pytest.approx(0.2, abs=1e-6) and track["path"]["turn_deg"] == 30.0
    for plant in ("ideal", "mujoco"):
        runs = track[plant]
        assert set(runs) == {"neural", "exact", "dls", "plant"}
        for name in ("neural", "exact", "dls"):
            m = runs[name]
            assert not m["unstable"] and not m["joint_limit_crossed"], (plant, name, m["reason"])
            # the distance to the curve is never more than to the own desired point
            assert m["max_dev_m"] <= m["max_track_err_m"] + 1e-12
            assert m["t_stop_s"] == pytest.approx(1.3)
        # the law on the exact answers: sub-millimetre on the ideal plant, MuJoCo adds the coupling
        assert runs["exact"]["newton_failed"] == 0 and runs["exact"]["max_dev_m"] < (1e-3 if plant == "ideal" else 2e-2)
        # one tick's command stays near the measured posture (no branch jump)
        assert runs["neural"]["max_command_step_rad"] < 0.01 and runs["dls"]["max_command_step_rad"] is None
    for plant in ("ideal", "mujoco"):
        for name in (f"fig_track_{plant}.png", f"filmstrip_track_{plant}.png"):
            assert str(tmp_path / "ev" / name) in rep["plots"] and (tmp_path / "ev" / name).stat().st_size > 10_000
        gif = tmp_path / "ev" / f"anim_track_{plant}.gif"
        assert str(gif) in rep["animations"] and gif.read_bytes()[:6] == b"GIF89a"


# ------------------------------------------------------------ one target
def test_one_target_with_a_seed_is_reached_and_reports_seed_displacement_and_route(ckpt, panda, problem):
    targets, seeds = problem
    row, seed = targets[0], seeds[0]
    args = ["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--seed", *seed, "--refine"]
    code, out, err = call([*args, "--json"])
    assert code == 0, err
    rep = json.loads(out)
    assert rep["status"] == "reachable" and rep["refined"] is True
    assert rep["seed"] == seed.tolist() and rep["q0"] == seed.tolist()
    q = np.array([rep["q"]])
    check_results(panda, [row], seed[None], q, np.array([rep["seed"]]), [rep["displacement"]],
                  [rep["max_joint_move"]], [rep["status"]])
    assert rep["route"] in ROUTES - {"none"} and rep["steps"] >= 1 and rep["restarts"] >= 0
    code, table, err = call(args)  # the table carries the same figures
    assert code == 0, err
    for fragment in ("seed (rad", "displacement |q - seed|", "largest joint move", "route", rep["route"], "restarts"):
        assert fragment in table, fragment


def test_the_seed_is_typed_like_z_and_a_wrong_count_names_the_expected_count(ckpt, problem):
    targets, seeds = problem
    row, seed = targets[1], seeds[1]
    base = ["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--json"]
    spaced = call([*base, "--seed", *seed])
    repeated = call([*base, *[a for v in seed for a in ("--seed", v)]])
    assert spaced[0] == 0 and spaced[1] == repeated[1], spaced[2]
    assert json.loads(spaced[1])["seed"] == seed.tolist()
    one_error(*call([*base, "--seed", *seed[:6]]), "needs 7 --seed values", "got 6")
    one_error(*call([*base, "--seed", *seed, 0.1]), "needs 7 --seed values", "got 8")
    outside = seed.copy()
    outside[3] = 0.5  # joint 4's upper limit is -0.0698
    one_error(*call([*base, "--seed", *outside]), "--seed is outside the joint limits", "q4 = 0.5")
    one_error(*call([*base, "--seed", *seed[:6], "nan"]), "--seed", "must be finite")


def test_a_far_target_is_reached_from_the_seed_by_steps_and_z_outside_the_range_is_one_warning(ckpt, panda, problem):
    targets, seeds = problem
    row = targets[0]
    base = ["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--refine", "--json"]
    code, out, err = call([*base, "--seed", *HOME])  # the home posture is far from this target
    assert code == 0 and err == "", err
    rep = json.loads(out)
    assert rep["status"] == "reachable" and rep["route"] in ("steps", "restart") and rep["steps"] > 1
    assert rep["in_domain"] is False and panda.reaches(np.array(rep["q"]), row)
    assert rep["displacement"] == pytest.approx(float(np.linalg.norm(np.subtract(rep["q"], HOME))), rel=1e-12)
    code, out, err = call([*base, "--seed", *seeds[0], "--z", "0.05"])  # trained z range [-0.01, 0.01]
    assert code == 0 and json.loads(out)["status"] == "reachable"
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: ") and "Traceback" not in err, err
    assert "within 0.1 m and 20 deg of the seed's pose, z in [-0.01, 0.01]" in lines[0]


def test_without_a_seed_the_displacement_is_measured_from_the_home_posture(ckpt, problem):
    row = problem[0][2]
    code, out, err = call(["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--json"])
    assert "Traceback" not in err
    rep = json.loads(out)
    assert rep["seed"] is None and rep["q0"] == HOME
    q = np.array(rep["q"])
    assert rep["displacement"] == pytest.approx(float(np.linalg.norm(q - HOME)), rel=1e-12)
    assert rep["max_joint_move"] == pytest.approx(float(np.abs(q - HOME).max()), rel=1e-12)


# ------------------------------------------------------------ files of targets and seeds
def _read_out(dst: Path):
    """(q, seed, displacement, max_joint_move, status, route, steps, restarts) from an --out file."""
    if dst.suffix == ".npz":
        with np.load(dst, allow_pickle=False) as f:
            np.testing.assert_array_equal(f["index"], np.arange(B))
            return (f["q"], f["seed"], f["displacement"], f["max_joint_move"], list(f["status"]), list(f["route"]),
                    f["steps"], f["restarts"])
    if dst.suffix == ".csv":
        lines = dst.read_text().splitlines()
        head = lines[0].split(",")
        body = [dict(zip(head, line.split(","))) for line in lines[1:]]
        assert [int(b["index"]) for b in body] == list(range(B))
        col = lambda name: np.array([float(b[name]) for b in body])  # noqa: E731
        return (np.stack([col(f"q{j}") for j in range(1, 8)], 1), np.stack([col(f"seed_{j}") for j in range(1, 8)], 1),
                col("displacement"), col("max_joint_move"), [b["status"] for b in body], [b["route"] for b in body],
                col("steps"), col("restarts"))
    doc = json.loads(dst.read_text())
    res = doc["results"]
    assert doc["summary"]["targets"] == B and [r["index"] for r in res] == list(range(B))
    get = lambda name: [r[name] for r in res]  # noqa: E731
    return (np.array(get("q")), np.array(get("seed")), np.array(get("displacement")), np.array(get("max_joint_move")),
            get("status"), get("route"), np.array(get("steps")), np.array(get("restarts")))


@pytest.mark.parametrize("targets_ext, seeds_ext, out_ext", [(".npy", ".npy", ".npz"), (".csv", ".csv", ".csv"),
                                                             (".npy", ".csv", ".json")])
def test_a_seeds_file_gives_row_i_the_seed_of_target_row_i_in_every_format(ckpt, panda, problem, tmp_path,
                                                                            targets_ext, seeds_ext, out_ext):
    targets, seeds = problem
    src, seeds_file, dst = tmp_path / f"t{targets_ext}", tmp_path / f"s{seeds_ext}", tmp_path / f"r{out_ext}"
    if targets_ext == ".npy":
        np.save(src, targets)
    else:
        _csv(src, targets, ["x", "y", "z", "qw", "qx", "qy", "qz"])
    if seeds_ext == ".npy":
        np.save(seeds_file, seeds)
    else:  # a header row is skipped as in the targets file (the .json case: no header)
        _csv(seeds_file, seeds, [f"q{j}" for j in range(1, 8)] if out_ext == ".csv" else None)
    code, out, err = call(["solve", ckpt, "--input", src, "--seeds", seeds_file, "--out", dst, "--refine", "--json"])
    assert code == 0 and "Traceback" not in err, err
    summary = json.loads(out)
    assert summary["seeds"] == str(seeds_file) and summary["targets"] == B
    q, seed, disp, move, status, route, steps, restarts = _read_out(dst)
    check_results(panda, targets, seeds, q, seed, disp, move, status)
    assert set(route) <= ROUTES and all(r != "none" for r, s in zip(route, status) if s == "reachable")
    assert np.all(np.asarray(steps) >= 0) and np.all(np.asarray(restarts) >= 0)
    assert sum(summary["route"].values()) == B
    assert summary["displacement_max"] == pytest.approx(float(np.max(disp)), rel=1e-12)


def test_the_batch_json_without_out_carries_seed_displacement_and_route_per_row(ckpt, panda, problem, tmp_path):
    targets, seeds = problem
    np.save(tmp_path / "t.npy", targets[:2])
    np.save(tmp_path / "s.npy", seeds[:2])
    code, out, err = call(["solve", ckpt, "--input", tmp_path / "t.npy", "--seeds", tmp_path / "s.npy", "--json"])
    assert code == 0, err
    res = json.loads(out)["results"]
    assert [r["seed"] for r in res] == seeds[:2].tolist()
    for r in res:
        assert r["displacement"] == pytest.approx(float(np.linalg.norm(np.subtract(r["q"], r["seed"]))), rel=1e-12)
        assert {"max_joint_move", "route", "steps", "restarts"} <= set(r)
    code, out, err = call(["solve", ckpt, "--input", tmp_path / "t.npy", "--json"])  # no seeds: from home
    assert code == 0, err
    for r in json.loads(out)["results"]:
        assert r["seed"] is None
        assert r["displacement"] == pytest.approx(float(np.linalg.norm(np.subtract(r["q"], HOME))), rel=1e-12)


# ------------------------------------------------------------ refusals
def _bad_seeds(seeds: np.ndarray, case: str):
    """(seeds array or CSV text, the fragments the error line must name) of one refusal."""
    s = seeds.copy()
    if case == "fewer-rows":
        return s[:-1], ["4 seed rows for 5 targets", "target row 4 has no seed"]
    if case == "more-rows":
        return np.vstack([s, s[:1]]), ["6 seed rows for 5 targets", "seed row 5 has no target"]
    if case == "outside-limits":
        s[2, 3] = 0.5
        return s, ["seed row 2 is outside the joint limits", "q4 = 0.5"]
    if case == "too-few-columns":
        return s[:, :6], ["seed row 0 has 6 values", "needs 7"]
    if case == "too-many-columns":
        return np.hstack([s, s[:, :1]]), ["seed row 0 has 8 values", "needs 7"]
    if case == "nan":
        s[3, 1] = np.nan
        return s, ["seed row 3 is not finite"]
    if case == "inf":
        s[1, 6] = np.inf
        return s, ["seed row 1 is not finite"]
    raise AssertionError(case)


@pytest.mark.parametrize("ext", [".npy", ".csv"])
@pytest.mark.parametrize("case", ["fewer-rows", "more-rows", "outside-limits", "too-few-columns", "too-many-columns", "nan", "inf"])
def test_a_bad_seeds_file_is_one_error_line_naming_the_row(ckpt, problem, tmp_path, case, ext):
    targets, seeds = problem
    np.save(tmp_path / "t.npy", targets)
    bad, fragments = _bad_seeds(seeds, case)
    seeds_file = tmp_path / f"s{ext}"
    if ext == ".npy":
        np.save(seeds_file, bad)
    else:
        _csv(seeds_file, bad)
    dst = tmp_path / "r.npz"
    line = one_error(*call(["solve", ckpt, "--input", tmp_path / "t.npy", "--seeds", seeds_file, "--out", dst, "--refine"]),
                     str(seeds_file), *fragments)
    assert "row" in line
    assert not dst.exists()


def test_a_ragged_seeds_csv_names_its_line(ckpt, problem, tmp_path):
    targets, seeds = problem
    np.save(tmp_path / "t.npy", targets)
    text = [",".join(repr(float(v)) for v in r) for r in seeds]
    text[2] = ",".join(text[2].split(",")[:6])
    (tmp_path / "s.csv").write_text("\n".join(text) + "\n")
    one_error(*call(["solve", ckpt, "--input", tmp_path / "t.npy", "--seeds", tmp_path / "s.csv"]),
              "line 3 has 6 columns", "first data row has 7")


def test_seed_and_seeds_options_that_do_not_go_together_are_usage_errors(ckpt, problem, tmp_path):
    targets, seeds = problem
    np.save(tmp_path / "t.npy", targets)
    np.save(tmp_path / "s.npy", seeds)
    row = targets[0]
    one_target = ["solve", ckpt, "--p", *row[:3], "--quat", *row[3:]]
    one_error(*call([*one_target, "--seed", *seeds[0], "--seeds", tmp_path / "s.npy"]), "not both")
    one_error(*call([*one_target, "--seeds", tmp_path / "s.npy"]), "--seeds FILE goes with --input")
    one_error(*call(["solve", ckpt, "--input", tmp_path / "t.npy", "--seed", *seeds[0]]), "--seed is for one target")
    one_error(*call(["solve", ckpt, "--input", tmp_path / "t.npy", "--seeds", tmp_path / "none.npy"]),
              "none.npy: --seeds file not found")


def test_solutions_come_in_every_result_format_and_each_reaches_the_target(ckpt, panda, problem, tmp_path):
    targets, seeds = problem
    np.save(tmp_path / "t.npy", targets[:3])
    np.save(tmp_path / "s.npy", seeds[:3])
    got = {}
    for ext in (".npz", ".csv", ".json"):
        dst = tmp_path / f"r{ext}"
        code, out, err = call(["solve", ckpt, "--input", tmp_path / "t.npy", "--seeds", tmp_path / "s.npy", "--out", dst,
                               "--refine", "--solutions", 4, "--json"])
        assert code == 0 and "Traceback" not in err, err
        if ext == ".npz":
            a = np.load(dst)
            got[ext] = [[(a["solutions"][i, k], a["solution_phi"][i, k], str(a["solution_optimum"][i, k]))
                         for k in range(int(a["solution_count"][i]))] for i in range(3)]
        elif ext == ".json":
            got[ext] = [[(np.array(s["q"]), s["phi"], s["optimum"]) for s in r["solutions"]] for r in json.loads(dst.read_text())["results"]]
        else:
            import csv

            rows = list(csv.DictReader(dst.open()))
            got[ext] = [[(np.array([float(r[f"s{k + 1}_q{j}"]) for j in range(1, 8)]), float(r[f"s{k + 1}_phi"]), r[f"s{k + 1}_optimum"])
                         for k in range(int(r["solution_count"]))] for r in rows]
    assert sum(len(v) for v in got[".npz"]) >= 3
    for i in range(3):
        assert len(got[".csv"][i]) == len(got[".json"][i]) == len(got[".npz"][i]) <= 4
        for (q, phi, kind), (qc, phic, kc), (qj, phij, kj) in zip(got[".npz"][i], got[".csv"][i], got[".json"][i]):
            np.testing.assert_array_equal(q, qc)
            np.testing.assert_array_equal(q, qj)
            assert phi == phic == phij and kind == kc == kj and kind in ("minimum", "undecided")
            assert panda.reaches(q, targets[i]) and np.all((q >= panda.lo) & (q <= panda.hi))
            assert phi == pytest.approx(0.5 * float(np.sum((q - seeds[i]) ** 2)), rel=1e-12)
        phis = [s[1] for s in got[".npz"][i]]
        assert phis == sorted(phis)


def test_solutions_without_refine_or_a_seed_are_one_usage_error(ckpt, problem):
    targets, seeds = problem
    row = [str(v) for v in targets[0]]
    code, out, err = call(["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--seed", *map(str, seeds[0]), "--solutions", 3])
    one_error(code, out, err, "--solutions", "--refine")
    code, out, err = call(["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--refine", "--solutions", -2])
    one_error(code, out, err, "--solutions")


def test_one_target_with_solutions_prints_them_in_json_and_the_table(ckpt, panda, problem):
    targets, seeds = problem
    row, seed = targets[1], seeds[1]
    args = ["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--seed", *seed, "--refine", "--solutions", 3]
    code, out, err = call([*args, "--json"])
    assert code == 0, err
    sols = json.loads(out)["solutions"]
    assert 1 <= len(sols) <= 3 and [s["phi"] for s in sols] == sorted(s["phi"] for s in sols)
    for s in sols:
        q = np.array(s["q"])
        assert panda.reaches(q, row) and np.all((q >= panda.lo) & (q <= panda.hi))
        assert s["phi"] == pytest.approx(0.5 * float(np.sum((q - seed) ** 2)), rel=1e-12)
    code, table, err = call(args)
    assert code == 0, err
    assert all(f"solution {k + 1}" in table for k in range(len(sols)))


# ------------------------------------------------------------ paths
@pytest.fixture(scope="module")
def path_rows(panda):
    """(rows (T, 7) flange poses along a straight joint-space path 0.01 rad per point, its start)."""
    q0 = np.array(HOME)
    q = q0 + np.linspace(0.0, 1.0, 60)[:, None] * np.array([0.4, 0.3, -0.2, 0.3, 0.2, -0.3, 0.4])
    return np.array([panda.target_row(qq) for qq in q]), q0


@pytest.mark.parametrize("ext", [".npz", ".csv", ".json"])
def test_a_path_file_becomes_the_trajectory_the_api_gives_in_every_format(ckpt, panda, path_rows, tmp_path, ext):
    from mnn_torch.runtime.network_ik import load_network_ik

    rows, q0 = path_rows
    src = _csv(tmp_path / "path.csv", rows, header=["x", "y", "z", "qw", "qx", "qy", "qz"])
    out = tmp_path / f"traj{ext}"
    code, stdout, err = call(["solve", ckpt, "--path", src, "--seed", *q0, "--out", out, "--json"])
    summary = json.loads(stdout)
    assert "Traceback" not in err
    assert code == (1 if summary["breaks"] else 0), err
    ik = load_network_ik(ckpt)
    from mnn_cli.targets import read_targets

    x, z = read_targets(src, ik.arm.r, ik.arm)
    api = ik.solve_path(x, z, seed=q0)
    if ext == ".npz":
        got = np.load(out)
        q, status = got["q"], list(got["status"])
        assert got["break_index"].tolist() == [b.index for b in api.breaks]
    elif ext == ".csv":
        import csv

        recs = list(csv.DictReader(out.open()))
        q = np.array([[float(r[f"q{j + 1}"]) for j in range(7)] for r in recs])
        status = [r["status"] for r in recs]
        assert [int(r["index"]) for r in recs if r["break"]] == [b.index for b in api.breaks]
    else:
        doc = json.loads(out.read_text())
        q, status = np.array([p["q"] for p in doc["points"]]), [p["status"] for p in doc["points"]]
    np.testing.assert_array_equal(q, api.q.numpy())
    assert status == api.status_names()
    assert summary["points"] == len(rows) and math.isclose(summary["motion"], api.motion, rel_tol=1e-12)
    steps = np.abs(np.diff(q, axis=0)).max(1)
    assert math.isclose(summary["largest_step"], float(steps.max()), rel_tol=1e-12)
    for t, s in enumerate(status):
        if s in ("reachable", "z_not_attained"):
            assert panda.reaches(q[t], rows[t]), t


def test_a_bad_path_file_or_option_is_one_error_line(ckpt, path_rows, tmp_path):
    rows, q0 = path_rows
    bad = rows.copy()
    bad[7, 2] = math.nan
    src = _csv(tmp_path / "bad.csv", bad)
    one_error(*call(["solve", ckpt, "--path", src, "--seed", *q0]), "row 7")
    good = _csv(tmp_path / "good.csv", rows)
    one_error(*call(["solve", ckpt, "--path", good, "--input", good]), "--path")
    one_error(*call(["solve", ckpt, "--p", 0.3, 0.0, 0.5, "--quat", 1, 0, 0, 0, "--max-joint-step", 0.1]), "--max-joint-step")
    one_error(*call(["solve", ckpt, "--path", good, "--max-joint-step", -1]), "--max-joint-step")
    one_error(*call(["solve", ckpt, "--path", tmp_path / "missing.csv"]), "missing.csv")
    one_error(*call(["solve", ckpt, "--path", good, "--seed", *(q0 + 10)]), "joint limits")


# ------------------------------------------------------------ locked joints
def test_a_locked_joint_comes_back_at_its_value_and_the_pose_is_reached(ckpt, panda, tmp_path):
    q = np.array(HOME) + np.array([0.2, -0.1, 0.3, 0.2, -0.2, 0.1, 0.3])
    row = panda.target_row(q)
    code, out, err = call(["solve", ckpt, "--p", *row[:3], "--quat", *row[3:], "--seed", *HOME,
                           "--lock", f"panda_joint3={float(q[2])!r}", "--json"])
    assert code == 0, err
    rec = json.loads(out)
    assert rec["q"][2] == q[2] and rec["status"] == "reachable"
    assert panda.reaches(np.array(rec["q"]), row)
    assert rec["lock"] == {"panda_joint3": q[2]}
    step = np.array([0.02, -0.02, 0.0, 0.02, 0.02, -0.02, 0.02])  # (joint 3 kept at its value)
    rows_q = np.array([q + k * step for k in range(3)])
    rows = np.array([panda.target_row(qq) for qq in rows_q])
    src = _csv(tmp_path / "t.csv", rows)
    out_file = tmp_path / "o.npz"
    code, _, err = call(["solve", ckpt, "--input", src, "--seeds", _csv(tmp_path / "s.csv", rows_q + 0.01),
                         "--lock", f"2={float(q[2])!r}", "--out", out_file])
    assert code == 0, err
    got = np.load(out_file)
    assert np.all(got["q"][:, 2] == q[2])
    assert list(got["status"]) == ["reachable"] * 3
    for i in range(3):
        assert panda.reaches(got["q"][i], rows[i])


@pytest.mark.parametrize("lock, words", [("panda_joint3", "NAME=VALUE"), ("elbow=0.1", "unknown joint"),
                                         ("panda_joint1=9", "outside its limits"), ("0=0.1 1=0.2", "fewer than")])
def test_a_bad_lock_is_one_error_line(ckpt, lock, words):
    args = [a for entry in lock.split() for a in ("--lock", entry)]
    one_error(*call(["solve", ckpt, "--p", 0.4, 0.0, 0.5, "--quat", 0, 1, 0, 0, *args]), words)


# ------------------------------------------------------------ learned starts
@pytest.fixture(scope="module")
def starts_ckpt(ckpt, tmp_path_factory) -> Path:
    """The tiny seeded network with a small starts network, through `mnn starts`."""
    out = tmp_path_factory.mktemp("starts") / "with-starts.ckpt"
    code, text, err = call(["starts", ckpt, "--out", out, "--steps", 300, "--points", 8000, "--hidden", "64,64",
                            "--heads", 4, "--json"])
    assert code == 0, err
    rep = json.loads(text)
    assert rep["out"] == str(out) and rep["steps"] == 300 and rep["heads"] == 4 and out.exists()
    return out


def test_far_targets_are_solved_from_the_learned_starts_and_reach_the_target(starts_ckpt, ckpt, panda):
    gen = np.random.default_rng(5)
    rows = [panda.target_row(gen.uniform(panda.lo, panda.hi)) for _ in range(6)]
    routes = []
    for row in rows:  # whole-workspace poses from the home seed
        code, out, err = call(["solve", starts_ckpt, "--p", *row[:3], "--quat", *row[3:], "--seed", *HOME, "--refine",
                               "--json"])
        if code == 1:  # the pose alone (z_not_attained) is a runtime failure of one target, said in one line
            assert "z = 0 measured from the seed was not attained" in err and len(err.strip().splitlines()) == 1, err
            continue
        assert code == 0, err
        rep = json.loads(out)
        assert rep["route"] in ROUTES and rep["status"] == "reachable"
        q = np.array(rep["q"])
        assert panda.reaches(q, row) and np.all((q >= panda.lo) & (q <= panda.hi))
        routes.append(rep["route"])
    assert len(routes) >= 3 and "proposal" in routes
    # the file written carries the starts network beside the seeded one, which it leaves as it was
    from mnn_torch.runtime.network_ik import load_network_ik

    plain, with_starts = load_network_ik(ckpt), load_network_ik(starts_ckpt)
    assert plain.starts is None and with_starts.starts is not None and with_starts.starts.heads == 4
    for a, b in zip(plain.model.state_dict().values(), with_starts.model.state_dict().values()):
        assert torch.equal(a, b)


def test_mnn_starts_refuses_what_it_cannot_do_with_one_line(starts_ckpt, ckpt, tmp_path):
    one_error(*call(["starts", ckpt, "--out", starts_ckpt, "--steps", 1]), "exists", "--force")
    one_error(*call(["starts", ckpt, "--out", tmp_path / "a.ckpt", "--hidden", "64,x"]), "--hidden")
    one_error(*call(["starts", ckpt, "--out", tmp_path / "a.ckpt", "--heads", 0]), "--heads", ">= 1")
    one_error(*call(["starts", ckpt, "--out", tmp_path / "a.ckpt", "--time", "-1"]), "--time")
    one_error(*call(["starts", ckpt, "--out", tmp_path / "a.txt"]), "--out", ".ckpt")
    junk = tmp_path / "junk.ckpt"
    junk.write_text("not a checkpoint")
    code, out, err = call(["starts", junk, "--out", tmp_path / "b.ckpt"])
    assert code != 0 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "a.ckpt").exists() and not (tmp_path / "b.ckpt").exists()


def test_a_preset_with_starts_trains_them_into_best_ckpt(tmp_path, tmp_path_factory):
    config = tmp_path / "ws-tiny.yaml"
    config.write_text(CONFIG)
    sets = ["model.starts.time_s=2", "model.starts.points=2000", "model.starts.hidden=[16]", "model.starts.heads=2",
            "train.max_iter=2"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MNN_CACHE", str(cache_dir(tmp_path_factory)))
        code, out, err = call(["train", config, "--out", tmp_path / "run", "--json", *[a for s in sets for a in ("--set", s)]])
    assert code == 0, err
    rep = json.loads(out)
    assert rep["starts"]["heads"] == 2 and rep["starts"]["steps"] >= 1 and rep["starts"]["out"].endswith("best.ckpt")
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["starts"] == rep["starts"]
    from mnn_torch.runtime.network_ik import load_network_ik

    ik = load_network_ik(tmp_path / "run" / "best.ckpt")
    assert ik.starts is not None and ik.starts.heads == 2 and list(ik.starts.hidden) == [16]
    # a box preset refuses the key with one line naming it
    one_error(*call(["train", "configs/panda-pose.yaml", "--out", tmp_path / "box", "--set", "model.starts.time_s=5"]),
              "model.starts.time_s", "seeded")


# ------------------------------------------------------------ collisions
CELL = ROOT / "mnn_torch" / "robots" / "panda-cell.yaml"


def test_a_scene_gives_every_answer_its_clearance_and_coal_agrees(ckpt, problem, tmp_path):
    from test_collision import _coal_distances

    from mnn_torch.collision import CollisionModel, load_scene
    from mnn_torch.kinematics.chain import SerialChain

    targets, seeds = problem
    np.savetxt(tmp_path / "t.csv", targets, delimiter=",")
    np.savetxt(tmp_path / "s.csv", seeds, delimiter=",")
    code, out, err = call(["solve", ckpt, "--input", tmp_path / "t.csv", "--seeds", tmp_path / "s.csv", "--refine",
                           "--scene", CELL, "--self-collision", "--out", tmp_path / "r.json", "--json"])
    assert code == 0, err
    res = json.loads((tmp_path / "r.json").read_text())["results"]
    check = CollisionModel(SerialChain(str(URDF), "panda_link8", task="pose"), scene=load_scene(CELL))
    q = np.array([r["q"] for r in res])
    ref = _coal_distances(check, q, from_urdf=True).min(-1)
    for r, d in zip(res, ref):
        assert (r["clearance"] >= 0) == (d > 0)
        assert d <= 0 or abs(r["clearance"] - d) < 1e-9  # (apart: both exact)
        assert r["status"] != "reachable" or d > 0
        assert (r["contact"] == "") == (r["clearance"] >= 0)
    code, out, err = call(["solve", ckpt, "--p", *targets[0][:3], "--quat", *targets[0][3:], "--seed", *seeds[0],
                           "--refine", "--scene", CELL, "--json"])
    rep = json.loads(out)
    assert "clearance_m" in rep and "contact" in rep and (code == 0) == (rep["status"] == "reachable")


@pytest.mark.parametrize("body, words", [
    ("obstacles:\n  - cone: {radius: 1}\n", ["obstacles[0]", "needs one shape key"]),
    ("obstacles:\n  - box: {size: [1, 0, 1]}\n", ["obstacles[0]", "positive"]),
    ("obstacles: [\n", ["not valid YAML"]),
])
def test_a_bad_scene_is_one_error_line(ckpt, tmp_path, body, words):
    (tmp_path / "bad.yaml").write_text(body)
    one_error(*call(["solve", ckpt, "--p", 0.4, 0.0, 0.5, "--quat", 0, 1, 0, 0, "--scene", tmp_path / "bad.yaml"]), *words)


def test_collision_options_that_do_not_go_are_one_error_line(ckpt, tmp_path):
    target = ["solve", ckpt, "--p", 0.4, 0.0, 0.5, "--quat", 0, 1, 0, 0]
    one_error(*call([*target, "--scene", tmp_path / "none.yaml"]), "scene file not found")
    one_error(*call([*target, "--scene", CELL, "--margin", -0.1]), "--margin", ">= 0")
    one_error(*call([*target, "--margin", 0.01]), "--scene", "--self-collision")


def test_collision_pairs_prints_the_ignore_list_of_its_sample():
    import yaml

    code, out, err = call(["collision-pairs", "configs/panda-workspace.yaml", "--samples", 3000, "--json"])
    assert code == 0, err
    rep = json.loads(out)
    assert rep["samples"] == 3000 and sum(rep["counts"].values()) > 0
    assert all(rep["counts"][f"{a}|{b}"] == 0 for a, b in rep["never"])
    code, text, err = call(["collision-pairs", "configs/panda-workspace.yaml", "--samples", 3000])
    assert code == 0, err
    listed = yaml.safe_load("\n".join(line for line in text.splitlines() if not line.startswith("#")))["ignore_pairs"]
    assert listed == rep["never"] + rep["always"]
    one_error(*call(["collision-pairs", "configs/paper.yaml"]), "URDF arms")


@pytest.mark.parametrize("ext", [".json", ".csv"])
def test_a_path_with_a_scene_marks_each_point_as_the_api_does(ckpt, path_rows, tmp_path, ext):
    from mnn_torch.runtime.network_ik import load_network_ik

    rows, q0 = path_rows
    src = _csv(tmp_path / "path.csv", rows, header=["x", "y", "z", "qw", "qx", "qy", "qz"])
    (tmp_path / "ball.yaml").write_text(f"obstacles:\n  - sphere: {{radius: 0.03, xyz: {rows[30][:3].tolist()}}}\n")
    out = tmp_path / f"traj{ext}"
    code, stdout, err = call(["solve", ckpt, "--path", src, "--seed", *q0, "--scene", tmp_path / "ball.yaml", "--out", out])
    assert "Traceback" not in err
    from mnn_cli.targets import read_targets

    ik = load_network_ik(ckpt)
    x, z = read_targets(src, ik.arm.r, ik.arm)
    api = ik.solve_path(x, z, seed=q0, scene=tmp_path / "ball.yaml")
    if ext == ".json":
        pts = json.loads(out.read_text())["points"]
        got, contact, status = [p["clearance"] for p in pts], [p["contact"] for p in pts], [p["status"] for p in pts]
    else:
        import csv

        recs = list(csv.DictReader(out.open()))
        got, contact, status = [float(r["clearance"]) for r in recs], [r["contact"] for r in recs], [r["status"] for r in recs]
    assert got == api.clearance.tolist() and contact == api.contact and status == api.status_names()
    assert any(c for c in contact) and "in_collision" in status  # the ball on the flange at point 30
