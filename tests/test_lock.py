"""Locked joints (mnn_torch.runtime.lock, solve(..., lock=...)): the locked joints come back exactly at
their values, the pose is reached (the full chain's FK, not the locked chain's), the optimality
condition holds over the free joints (their columns of the full Jacobian, the null space by
SVD, phi's gradient by hand), and the solver finds a solution wherever random-start
least squares over the free joints (scipy) finds one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import least_squares, minimize

from mnn_torch.config import load_config
from mnn_torch.data.regions import uniform_postures
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.kinematics.urdf import panda_urdf_path
from mnn_torch.runtime.lock import locked_chain, parse_lock
from mnn_torch.runtime.network_ik import NetworkIK
from mnn_torch.nn.model import StaticMLP

from test_stream import CONFIG, DOMAIN, HOME, _fitted_mlp

pytestmark = pytest.mark.slow  # (the seeded route compiles once per machine)


@pytest.fixture(scope="module")
def pose_ik():
    arm = make_arm(load_config(CONFIG).arm)
    return NetworkIK(_fitted_mlp(arm), arm, home=HOME, domain=DOMAIN)


@pytest.fixture(scope="module")
def position_ik():
    """A box network (untrained: its answer is only the start) on the Panda's position task (r = 4)."""
    torch.manual_seed(0)
    arm = SerialChain(panda_urdf_path(), "panda_link8", task="position")
    return NetworkIK(StaticMLP(arm.x_dim + arm.r, [8], arm.n, activation="tanh").double(), arm, home=HOME)


def _targets(arm, lock: dict, count: int, seed: int):
    """Poses of postures inside the limits with the locked joints at their values, and random seeds."""
    rng = np.random.default_rng(seed)
    q = uniform_postures(arm, rng, count)
    for i, v in lock.items():
        q[:, i] = v
    return arm.fk(torch.as_tensor(q)), torch.as_tensor(uniform_postures(arm, rng, count))


def _free_condition(arm, q: torch.Tensor, seed: torch.Tensor, free: list) -> torch.Tensor:
    """N_f^T grad phi_f at q: the free columns of the full chain's Jacobian, their null space by
    SVD, grad phi_f = a_f (q_f - seed_f)."""
    J = arm.jacobian(q)[:, : arm.m][:, :, free]
    _, _, Vh = torch.linalg.svd(J)
    N = Vh[:, arm.m:].transpose(1, 2)
    a = torch.as_tensor(arm.weights, dtype=q.dtype)[free]
    g = a * (q[:, free] - seed[:, free])
    return torch.einsum("bnr,bn->br", N, g)


def _reference_finds(arm, x: np.ndarray, lock: dict, rng, starts: int = 24) -> bool:
    """Random-start bounded least squares on the pose over the free joints (scipy)."""
    free = [i for i in range(arm.n) if i not in lock]
    lo, hi = (t.numpy() for t in arm.joint_limits())

    def full(v):
        q = np.empty(arm.n)
        q[free] = v
        for i, val in lock.items():
            q[i] = val
        return q

    def err(v):
        return (arm.fk(torch.as_tensor(full(v))[None])[0].numpy() - x)

    for _ in range(starts):
        v0 = rng.uniform(lo[free], hi[free])
        r = least_squares(err, v0, bounds=(lo[free], hi[free]), xtol=1e-15, ftol=1e-15, gtol=1e-15)
        if np.abs(err(r.x)).max() <= 1e-9:
            return True
    return False


@pytest.mark.parametrize("lock", [{"panda_joint3": 0.4}, {0: -0.3, "panda_joint7": 1.1}])
def test_locked_joints_are_exact_the_pose_is_reached_and_phi_is_optimal_over_the_free_joints(position_ik, lock):
    ik = position_ik
    arm = ik.arm
    parsed = parse_lock(arm, lock)
    x, seeds = _targets(arm, parsed, 60, 1)
    r = ik.solve(x, seed=seeds, lock=lock)
    free = [i for i in range(arm.n) if i not in parsed]
    ok = r.status == 0
    pose = ok | (r.status == 2)  # (z_not_attained: the pose, phi's optimum beyond a limit)
    assert pose.all() and ok.float().mean() >= 0.7
    for i, v in parsed.items():
        assert torch.equal(r.q[:, i], torch.full((len(x),), v, dtype=torch.float64))
    assert (arm.fk(r.q) - x).abs().max() <= 1e-10
    lo, hi = arm.joint_limits()
    assert ((r.q >= lo) & (r.q <= hi)).all()
    assert _free_condition(arm, r.q[ok], seeds[ok], free).abs().max() <= 1e-8
    assert torch.equal(r.reachable, ok)
    for b in torch.nonzero(~ok)[:, 0].tolist()[:3]:
        qf = _slsqp_optimum(arm, x[b].numpy(), seeds[b].numpy(), r.q[b].numpy(), parsed)
        assert np.minimum(qf - lo.numpy()[free], hi.numpy()[free] - qf).min() <= 1e-9, b


def _slsqp_optimum(arm, x, seed, start, lock: dict) -> np.ndarray:
    """min phi_f = 1/2 |q_f - seed_f|^2 subject to fk(q) = x inside the limits (SLSQP from start)."""
    free = [i for i in range(arm.n) if i not in lock]
    lo, hi = (t.numpy() for t in arm.joint_limits())

    def full(v):
        q = start.copy()
        q[free] = v
        return q

    res = minimize(lambda v: 0.5 * ((v - seed[free]) ** 2).sum(), start[free], method="SLSQP",
                   bounds=list(zip(lo[free], hi[free])), options={"ftol": 1e-14, "maxiter": 500},
                   constraints=[{"type": "eq", "fun": lambda v: arm.fk(torch.as_tensor(full(v))[None])[0].numpy() - x}])
    return res.x


def test_a_locked_chain_is_the_full_chain_with_those_joints_held(position_ik):
    arm = position_ik.arm
    lock = parse_lock(arm, {"panda_joint2": -0.5, 5: 2.0})
    chain = locked_chain(arm, lock)
    free = [i for i in range(arm.n) if i not in lock]
    q = torch.as_tensor(uniform_postures(arm, np.random.default_rng(2), 50))
    for i, v in lock.items():
        q[:, i] = v
    assert chain.joint_names == tuple(arm.joint_names[i] for i in free)
    assert (chain.fk(q[:, free]) - arm.fk(q)).abs().max() <= 1e-14
    assert (chain.jacobian(q[:, free]) - arm.jacobian(q)[:, :, free]).abs().max() <= 1e-13


def test_without_redundancy_the_pose_alone_is_solved_wherever_least_squares_finds_it(pose_ik):
    ik = pose_ik
    arm = ik.arm
    lock = {"panda_joint3": 0.4}
    parsed = parse_lock(arm, lock)
    x, seeds = _targets(arm, parsed, 100, 3)
    r = ik.solve(x, seed=seeds, refine=True, lock=lock)
    assert locked_chain(arm, parsed).r == 0
    ok = r.status == 0
    assert torch.equal(r.q[:, 2], torch.full((len(x),), 0.4, dtype=torch.float64))
    assert (arm.fk(r.q[ok]) - x[ok]).abs().max() <= 1e-10
    rng = np.random.default_rng(4)
    missed = [b for b in torch.nonzero(~ok)[:, 0].tolist() if _reference_finds(arm, x[b].numpy(), parsed, rng)]
    assert len(missed) <= 0.01 * len(x)
    assert ok.float().mean() >= 0.95  # (every target has a solution: its posture)


def test_the_solutions_of_a_locked_pose_are_distinct_exact_and_in_order(pose_ik):
    ik = pose_ik
    arm = ik.arm
    lock = {6: 0.3}
    x, seeds = _targets(arm, parse_lock(arm, lock), 6, 5)
    r = ik.solve(x, seed=seeds, refine=True, lock=lock, solutions=8)
    S = r.solutions
    assert int(S.count.sum()) >= len(x)
    for b in range(len(x)):
        c = int(S.count[b])
        q = S.q[b, :c]
        assert torch.equal(q[:, 6], torch.full((c,), 0.3, dtype=torch.float64))
        assert (arm.fk(q) - x[b]).abs().max() <= 1e-10
        d = 0.5 * ((q[:, :6] - seeds[b, :6]) ** 2).sum(-1)
        assert torch.allclose(S.phi[b, :c], d, rtol=1e-12, atol=0)
        assert (S.phi[b, :c].diff() >= 0).all()
        for i in range(c):
            for j in range(i):
                assert (q[i] - q[j]).abs().max() > 1e-6


@pytest.mark.parametrize("lock, words", [({"elbow": 0.1}, "unknown joint"), ({0: 9.0}, "outside its limits"),
                                         ({0: math.nan}, "not finite"), ({0: 0.1, "panda_joint1": 0.2}, "twice"),
                                         ({0: 0.0, 1: 0.0}, "fewer than"), ({7: 0.0}, "not in 0..6")])
def test_a_bad_lock_is_one_error_naming_the_joint(pose_ik, lock, words):
    x, seeds = _targets(pose_ik.arm, {}, 2, 6)
    with pytest.raises(ValueError, match=words):
        pose_ik.solve(x, seed=seeds, refine=True, lock=lock)


def test_a_lock_keeps_z_at_zero(position_ik):
    x, seeds = _targets(position_ik.arm, {}, 2, 7)
    with pytest.raises(ValueError, match="z is 0"):
        position_ik.solve(x, z=np.full((2, 4), 0.01), seed=seeds, lock={0: 0.1})
