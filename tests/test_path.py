"""Paths (mnn_torch.runtime.path, NetworkIK.solve_path): each point the seeded route from the answer
before it, checked against the torch route point by point, against an independent FK, and the
breaks against the joint steps recomputed from the answers.

The network is test_stream's tiny seeded MLP fitted in float64; the paths are smooth joint-space
splines inside the limits (0.15 rad margin) turned into poses, as a user's would be.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mnn_cli.bench.paths import random_paths
from mnn_torch.data.regions import Reach
from mnn_torch.runtime.network_ik import NetworkIK
from mnn_torch.solve.newton import STATUS
from mnn_torch.runtime.path import BACKTRACK, CENTRE, STEP_LEVER, point_seeds

import test_route
from test_stream import DOMAIN, HOME

pytest.importorskip("numba")

pytestmark = pytest.mark.slow  # (the route kernels compile once per machine)

#: the route tests' arm and network (fixtures)
arm, ik = test_route.arm, test_route.ik


def joint_path(arm, rng) -> np.ndarray:
    """A cubic spline through 3 random knots inside the limits (0.15 rad margin), no joint moving
    more than 0.02 rad between points (the bench's paths)."""
    return random_paths(arm, rng, 1)[0]


@pytest.fixture(scope="module")
def paths(arm, ik):
    """(joint path, its poses, the solved path) for 8 random paths."""
    rng = np.random.default_rng(36)
    out = []
    for _ in range(8):
        P = joint_path(arm, rng)
        X = arm.fk(torch.as_tensor(P))
        out.append((P, X, ik.solve_path(X, seed=P[0])))
    return out


def _seeds(arm, X, res) -> np.ndarray:
    """Every point's seed, recomputed: the answer before it moved toward the middle of each
    joint's range by the point's centring, which is CENTRE x the step (max(|dp| / STEP_LEVER,
    angle), from Reach.distance) times 1 or one of BACKTRACK's factors (a walk again), at most 0.5."""
    dp, ang = Reach.distance(X[:-1], X[1:])
    c1 = np.concatenate([[0.0], CENTRE * torch.maximum(dp / STEP_LEVER, ang).numpy()])[:, None]
    factors = {1.0} | {f for row in BACKTRACK for f in row[1:]}
    got = res.centre.numpy()
    assert got.shape == res.q.shape
    assert np.all(np.any([np.abs(got - np.minimum(f * c1, 0.5)) <= 1e-15 for f in factors], axis=0))
    before = np.concatenate([res.seed.numpy()[None], res.q.numpy()[:-1]])
    return point_seeds(arm, before, got)


def test_each_point_is_the_torch_routes_answer_from_its_seed(arm, ik, paths):
    compared = total = 0
    for P, X, res in paths[:3]:
        S = _seeds(arm, X, res)
        broken = {b.index for b in res.breaks}
        for t in range(0, len(X), 7):
            if t in broken:
                continue
            total += 1
            ref = ik.solve(X[t:t + 1], seed=S[t:t + 1], refine=True, backend="torch", restarts=0 if t else None)
            if int(ref.route[0]) != 0 or float((ref.q[0] - torch.as_tensor(S[t])).abs().max()) > res.max_joint_step:
                continue  # (a direct answer beyond the bound: the path tries the steps instead)
            compared += 1
            assert int(res.status[t]) == int(ref.status[0]), t
            assert int(res.route[t]) == 0, t
            assert torch.allclose(res.q[t], ref.q[0], atol=1e-8, rtol=0), t
    assert total and compared >= 0.5 * total and compared >= 50


def test_every_point_reaches_its_pose_inside_the_limits_checked_with_fk(arm, paths):
    lo, hi = arm.joint_limits()
    checked = 0
    for P, X, res in paths:
        ok = torch.tensor([s in ("reachable", "z_not_attained") for s in res.status_names()])
        fx = arm.fk(res.q)
        assert (fx[ok] - X[ok]).abs().max() <= 1e-9
        assert ((res.q >= lo) & (res.q <= hi)).all()
        reach = res.status == STATUS.index("reachable")
        assert (res.residual[reach] <= 1e-9).all()
        F = arm.extended_residual(res.q, torch.as_tensor(_seeds(arm, X, res)), X, torch.zeros(len(X), arm.r))
        assert torch.allclose(F.norm(dim=-1), res.residual, atol=1e-12, rtol=0)
        checked += int(ok.sum())
    assert checked >= 0.95 * sum(len(X) for _, X, _ in paths)


def test_the_breaks_are_the_points_that_move_more_than_the_bound_or_are_not_reached(paths):
    for P, X, res in paths:
        q = res.q.numpy()
        step = np.abs(np.diff(q, axis=0)).max(1)
        assert np.allclose(res.step.numpy()[1:], step, atol=0, rtol=0)
        over = {t + 1 for t in np.flatnonzero(step > res.max_joint_step)}
        lost = {t for t in range(1, len(q)) if res.status_names()[t] == "not_converged"}
        assert {b.index for b in res.breaks} == over | lost
        assert res.continuous == (not res.breaks)
        motion = np.linalg.norm(q[0] - res.seed.numpy()) + np.linalg.norm(np.diff(q, axis=0), axis=1).sum()
        assert math.isclose(res.motion, motion, rel_tol=1e-12)
    assert any(res.continuous for _, _, res in paths)


def test_the_default_bound_follows_the_paths_spacing(arm, paths):
    for P, X, res in paths:
        dp, ang = Reach.distance(X[:-1], X[1:])
        s = float(torch.maximum(dp / STEP_LEVER, ang).max())
        assert math.isclose(res.max_joint_step, min(max(0.1, 2 * s), 0.75), rel_tol=1e-12)


def test_an_unreachable_point_is_a_break_named_so_and_the_walk_holds_its_posture_then_goes_on(arm, ik, paths):
    P, X, res = next(p for p in paths if p[2].continuous)
    Xb = X.clone()
    Xb[40, :3] = torch.tensor([3.0, 0.0, 0.5])  # 3 m from the base: out of reach
    got = ik.solve_path(Xb, seed=P[0], max_joint_step=res.max_joint_step)
    assert [(b.index, b.reason) for b in got.breaks][:1] == [(40, "unreachable")]
    assert got.status_names()[40] == "not_converged"
    assert torch.equal(got.q[40], got.q[39])
    assert torch.equal(got.q[:40], res.q[:40])
    after = got.status_names()[42:]
    assert after.count("not_converged") == 0


def test_the_alternatives_walk_the_whole_path_within_the_bound_least_motion_first(arm, ik):
    rng = np.random.default_rng(7)
    seen = 0
    for _ in range(10):
        P = joint_path(arm, rng)
        X = arm.fk(torch.as_tensor(P))
        res = ik.solve_path(X, seed=P[0], max_joint_step=0.06)
        motions = []
        for alt in res.alternatives:
            q = alt.q.numpy()
            assert np.abs(np.diff(q, axis=0)).max() <= 0.06
            assert (arm.fk(alt.q) - X).abs().max() <= 1e-9
            m = np.linalg.norm(q[0] - P[0]) + np.linalg.norm(np.diff(q, axis=0), axis=1).sum()
            assert math.isclose(alt.motion, m, rel_tol=1e-12)
            assert (alt.q - res.q).abs().max() > 1e-6
            motions.append(m)
        assert motions == sorted(motions)
        seen += len(motions)
    assert seen > 0


def test_bad_path_input_is_one_error_naming_it(arm, ik, paths):
    P, X, _ = paths[0]
    bad = X.clone()
    bad[5, 1] = math.nan
    with pytest.raises(ValueError, match="x row 5"):
        ik.solve_path(bad, seed=P[0])
    with pytest.raises(ValueError, match="one posture"):
        ik.solve_path(X, seed=np.stack([P[0], P[0]]))
    with pytest.raises(ValueError, match="max_joint_step"):
        ik.solve_path(X, seed=P[0], max_joint_step=0.0)
    lo = arm.joint_limits()[0].numpy()
    with pytest.raises(ValueError, match="outside the joint limits"):
        ik.solve_path(X, seed=lo - 0.1)
    box = NetworkIK(ik.model, arm, home=HOME, domain={**DOMAIN, "region": {"kind": "box"}})
    assert not box.seeded
    with pytest.raises(ValueError, match="seeded network"):
        box.solve_path(X, seed=P[0])
