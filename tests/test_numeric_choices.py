"""Choices made from floating-point figures do not depend on the CPU.

Exactly singular cases come out of an SVD as an exact 0 on one CPU and as
1e-17 on another; a NaN key or a last-bit tie must not decide anything.
Checked by injecting those values and by perturbing every figure by far
more than rounding."""

import json
import math
import random

import numpy as np
import pytest
import torch

from mnn_torch.kinematics import chain as robot
from mnn_torch.kinematics.base import SINGULAR_RCOND
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.primary import choose_primary_joints, rank_by_keys, rcond_summary
from mnn_torch.kinematics.urdf import panda_urdf_path

# Five revolute joints whose first three axes meet in one point (a spherical
# joint at the base, then two elbow joints): for the position task (m = 3,
# r = 2) J_a of joints (0, 1, 2) is singular in exact arithmetic at every q.
SPHERICAL_BASE = """<?xml version="1.0"?>
<robot name="spherical_base">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/><link name="tip"/>
  <joint name="j0" type="revolute"><parent link="base"/><child link="a"/><origin xyz="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="b"/><child link="c"/><origin xyz="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="c"/><child link="d"/><origin xyz="0 0 0.4"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="j4" type="revolute"><parent link="d"/><child link="e"/><origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <joint name="t" type="fixed"><parent link="e"/><child link="tip"/><origin xyz="0 0 0.2"/></joint>
</robot>
"""


@pytest.fixture(scope="module")
def spherical(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "spherical_base.urdf"
    path.write_text(SPHERICAL_BASE)
    return path


@pytest.mark.parametrize("smallest", [0.0, 1e-300, 1e-17, math.nan, math.inf], ids=["zero", "denormal", "rounding", "nan", "inf"])
def test_a_singular_subset_never_wins_whatever_its_svd_returns(spherical, monkeypatch, smallest):
    """The meeting axes (0, 1, 2): the same choice and the same table whether
    the CPU's SVD gives an exact 0, a tiny value, NaN or inf for them."""
    chain = SerialChain(spherical, "tip", task="position", primary_joints=(2, 3, 4))
    best, rows = choose_primary_joints(chain)
    assert best != (0, 1, 2)
    sing = next(r for r in rows if r["joints"] == (0, 1, 2))
    assert sing["rcond_p05"] == 0.0 and sing["cond_p95"] == math.inf

    real = torch.linalg.svdvals
    calls = {"n": 0}

    def fake(A):
        s = real(A)
        calls["n"] += 1
        if calls["n"] == 1:  # itertools.combinations yields (0, 1, 2) first
            s = s.clone()
            s[..., -1] = smallest
        return s

    monkeypatch.setattr(robot.torch.linalg, "svdvals", fake)
    best2, rows2 = choose_primary_joints(chain)
    assert calls["n"] == len(rows)
    assert best2 == best
    assert [r["joints"] for r in rows2] == [r["joints"] for r in rows]
    sing2 = next(r for r in rows2 if r["joints"] == (0, 1, 2))
    assert all(math.isfinite(sing2[k]) for k in ("rcond_p05", "rcond_median"))
    assert sing2["rcond_p05"] == 0.0 and sing2["cond_median"] == math.inf


def test_the_panda_shoulder_triple_reads_singular_and_the_choice_is_measured(monkeypatch):
    """Panda position task: (0, 1, 2) singular (rcond 0); the winner is the
    subset whose 5th-percentile rcond, recomputed with numpy's SVD, is largest."""
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="position")
    best, rows = choose_primary_joints(chain)
    assert chain.primary_joints == best == (1, 2, 3)
    sing = next(r for r in rows if r["joints"] == (0, 1, 2))
    assert sing["rcond_median"] == 0.0 and sing["cond_median"] == math.inf
    # independent: the same postures through numpy
    gen = torch.Generator().manual_seed(0)
    lo, hi = chain.joint_limits()
    q = chain.home_default() + 0.6 * (2 * torch.rand(1024, chain.n, generator=gen, dtype=torch.float64) - 1)
    q = torch.maximum(torch.minimum(q, hi), lo)
    J = torch.func.vmap(torch.func.jacrev(chain.fk))(q).numpy()
    best_np, best_p05 = None, -1.0
    for r in rows[:6]:
        s = np.linalg.svd(J[..., list(r["joints"])], compute_uv=False)
        p05 = np.quantile(s[:, -1] / s[:, 0], 0.05, method="lower")
        assert p05 == pytest.approx(r["rcond_p05"], rel=1e-9)
        if p05 > best_p05:
            best_np, best_p05 = r["joints"], p05
    assert best_np == best


def test_rank_by_keys_does_not_flip_with_the_last_bits():
    """Rows whose figures differ only by rounding are ordered by the next key,
    then by the joint indices: shuffling the rows or perturbing each figure by
    1e-13 relative gives the same order; NaN ranks last, inf first."""
    rows = [
        {"joints": (0, 1, 2), "a": 0.5, "b": 0.2},
        {"joints": (0, 1, 3), "a": 0.5 * (1 + 1e-14), "b": 0.1},  # a tie on a: b decides
        {"joints": (0, 2, 3), "a": 0.5 * (1 - 1e-14), "b": 0.2},  # a tie on a and b: joints decide
        {"joints": (1, 2, 3), "a": math.nan, "b": 9.0},
        {"joints": (0, 1, 4), "a": 0.25, "b": 0.0},
        {"joints": (0, 2, 4), "a": math.inf, "b": 0.0},
    ]
    want = [(0, 2, 4), (0, 1, 2), (0, 2, 3), (0, 1, 3), (0, 1, 4), (1, 2, 3)]
    assert [r["joints"] for r in rank_by_keys(rows, ("a", "b"))] == want
    rnd = random.Random(0)
    for _ in range(50):
        shuffled = [dict(r, a=r["a"] * (1 + rnd.uniform(-1e-13, 1e-13)), b=r["b"] * (1 + rnd.uniform(-1e-13, 1e-13))) for r in rows]
        rnd.shuffle(shuffled)
        assert [r["joints"] for r in rank_by_keys(shuffled, ("a", "b"))] == want
    # a real difference is not a tie
    rows[2]["a"] = 0.5 * (1 + 1e-6)
    assert [r["joints"] for r in rank_by_keys(rows, ("a", "b"))][1] == (0, 2, 3)


def test_rcond_summary_maps_every_bad_value_to_singular():
    s = torch.tensor([[2.0, 1.0], [1.0, 0.0], [1.0, 1e-13], [math.nan, 1.0], [math.inf, 1.0], [0.0, 0.0], [4.0, 1.0]], dtype=torch.float64)
    out = rcond_summary(s)
    rc = np.array([0.5, 0, 0, 0, 0, 0, 0.25])
    assert 1e-13 < SINGULAR_RCOND
    assert out["rcond_median"] == float(np.sort(rc)[(len(rc) - 1) // 2]) == 0.0
    assert out["rcond_p05"] == 0.0 and out["cond_max"] == math.inf and out["cond_p95"] == math.inf
    healthy = rcond_summary(s[[0, 6]])
    assert healthy["rcond_p05"] == 0.25 and healthy["cond_max"] == 4.0 and healthy["cond_median"] == 2.0
    assert all(not math.isnan(v) for v in out.values())


def _scaled_singular(eps):
    """A 3 x 3 matrix with singular values (2, 1, eps), rotated so no entry is 0."""
    gen = torch.Generator().manual_seed(3)
    U, _ = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    V, _ = torch.linalg.qr(torch.randn(3, 3, generator=gen, dtype=torch.float64))
    return U @ torch.diag(torch.tensor([2.0, 1.0, eps], dtype=torch.float64)) @ V.T


@pytest.mark.parametrize("eps", [0.0, 1e-17, 1e-14])
def test_e3_cond_reads_a_matrix_singular_to_rounding_as_singular(eps):
    from mnn_torch.paper.control.experiment import _cond

    assert float(_cond(_scaled_singular(eps))) == math.inf
    nan = torch.full((3, 3), math.nan, dtype=torch.float64)
    assert float(_cond(nan)) == math.inf  # no LinAlgError on a NaN J_F
    healthy = _scaled_singular(0.5)
    assert float(_cond(healthy)) == pytest.approx(np.linalg.cond(healthy.numpy()), rel=1e-12)
    batch = _cond(torch.stack([healthy, _scaled_singular(eps), nan]))
    assert batch[0] == pytest.approx(4.0) and bool(torch.isinf(batch[1:]).all())


@pytest.mark.parametrize("eps", [0.0, 1e-17])
def test_rmrc_refuses_a_jf_singular_to_rounding_whatever_the_pivot(eps, monkeypatch):
    """RMRC has no inverse at a singular J_F: the rate is NaN (the run stops as
    non-finite) for an exact 0 pivot and for a 1e-17 one alike; a regular J_F
    gives J_F^-1 kp (X_d - X), checked against numpy's solve."""
    from mnn_torch.paper.control.controllers import RMRC
    from mnn_torch.kinematics.planar import PlanarArm

    arm = PlanarArm([2.0, 1.0, 0.5])
    ctl = RMRC(arm, kp=3.0, kv=2.0)
    q = torch.tensor([0.3, 1.2, 0.8], dtype=torch.float64)
    ctl.reset(q)
    qd, x_des = torch.zeros(3, dtype=torch.float64), torch.tensor([1.0, 1.5], dtype=torch.float64)
    good = ctl(0.0, q, qd, x_des)
    JF = arm.extended_jacobian(q, q).numpy()
    X = arm.extended(q, q).numpy()
    want = 2.0 * np.linalg.solve(JF, 3.0 * (np.r_[x_des.numpy(), 0.0] - X))
    np.testing.assert_allclose(good.numpy(), want, rtol=1e-12, atol=1e-14)
    monkeypatch.setattr(arm, "extended_jacobian", lambda q, q0: _scaled_singular(eps))
    assert bool(torch.isnan(ctl(0.0, q, qd, x_des)).all())


def test_json_outputs_are_strict_with_null_for_non_finite(tmp_path, capsys):
    """write_json and the CLI's --json write null, never NaN / Infinity, which strict readers refuse."""
    from mnn_cli.common import print_json
    from mnn_torch.io import write_json

    obj = {"a": math.inf, "b": [math.nan, 1.5, -math.inf], "c": np.float64("inf"), "d": np.float32(2.0), "e": (1, "x")}
    strict = lambda text: json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    got = strict(write_json(tmp_path / "o.json", obj).read_text())
    assert got == {"a": None, "b": [None, 1.5, None], "c": None, "d": 2.0, "e": [1, "x"]}
    print_json(obj)
    assert strict(capsys.readouterr().out) == got


def test_stats_p95_of_errors_with_an_inf_is_not_nan():
    from mnn_torch.evaluate import stats as _stats

    v = np.array([1.0, 2.0, 3.0, np.inf])
    s = _stats(v)
    assert s["p95"] == np.inf and s["max"] == np.inf and s["median"] == 2.5
    w = np.arange(1.0, 21.0)
    assert _stats(w)["p95"] == np.percentile(w, 95)  # finite data: the usual linear percentile
