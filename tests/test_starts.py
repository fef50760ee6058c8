"""Learned starts (mnn_torch.runtime.starts): the network that proposes where Newton starts, its numpy
forward pass against the torch one, its training, the proposal route of the compiled kernel
against the torch route it must equal, the honesty of its answers, and the checkpoint it
travels in.

The seeded network is test_route's (test_stream's tiny MLP fitted in float64); the starts
network is a small one trained here for a few hundred steps, which proposes well enough that
most far targets are solved from it (the comparison then covers the new route).
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from mnn_torch.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from mnn_torch.data.regions import uniform_postures
from mnn_torch.runtime.network_ik import NetworkIK
from mnn_torch.runtime.seeded import ROUTES
from mnn_torch.runtime.starts import (StartsSettings, _Numpy, add_starts, proposal_error, propose, starts_from_state,
                              starts_state, train_starts)

import test_route
from test_stream import DOMAIN, HOME

pytest.importorskip("numba")

pytestmark = pytest.mark.slow  # (the route kernel compiles once per machine)

arm, ik = test_route.arm, test_route.ik

SMALL = dict(heads=4, hidden=[64, 64], points=20000, time_s=600.0, max_steps=600)


@pytest.fixture(scope="module")
def starts(arm):
    s = StartsSettings(**SMALL)
    return train_starts(arm, s), s


@pytest.fixture(scope="module")
def with_starts(arm, ik, starts):
    """The seeded network with the starts network in float64: the compiled route runs it in float64,
    so both routes see the same postures to rounding (a float32 network's differ by its rounding)."""
    return NetworkIK(ik.model, arm, home=HOME, domain=DOMAIN, starts=copy.deepcopy(starts[0]).double())


@pytest.fixture(scope="module")
def far(arm):
    """Whole-workspace targets (postures uniform inside the limits, then FK), random seeds, z mostly 0."""
    rng = np.random.default_rng(7)
    x = arm.fk(torch.as_tensor(uniform_postures(arm, rng, 60))).numpy()
    seeds = uniform_postures(arm, rng, 60)
    z = np.where(rng.uniform(size=(60, arm.r)) < 0.8, 0.0, rng.uniform(-0.01, 0.01, (60, arm.r)))
    return x, seeds, z


def test_the_numpy_forward_pass_is_the_networks_candidates(arm, starts):
    model = starts[0]
    x = arm.fk(torch.as_tensor(uniform_postures(arm, np.random.default_rng(1), 50)))
    ref = model.candidates(x.float())[0].detach().double()
    assert float((torch.from_numpy(_Numpy(model).candidates(x.numpy())) - ref).abs().max()) <= 1e-5
    # propose: the same postures, clamped into the limits, whichever runtime runs it (numpy for a few rows)
    lo, hi = arm.joint_limits(torch.float64, "cpu")
    both = torch.cat([propose(model, arm, x[:3]), propose(model, arm, x)[3:]])
    assert float((both - torch.minimum(torch.maximum(ref, lo), hi)).abs().max()) <= 1e-5
    assert float((propose(model, arm, x[:3]) - propose(model, arm, x)[:3]).abs().max()) <= 1e-5


def test_training_brings_the_best_proposal_nearer_the_target(arm, starts):
    model, s = starts
    x = arm.fk(torch.as_tensor(uniform_postures(arm, np.random.default_rng(2), 400)))
    untrained = train_starts(arm, StartsSettings(**{**SMALL, "max_steps": 1}))
    err, before = proposal_error(arm, model, x), proposal_error(arm, untrained, x)
    assert float(err.median()) < 0.6 * float(before.median())
    # proposal_error is the best head's position error, by hand: fk of each proposal
    cand = propose(model, arm, x[:5])
    by_hand = [min(float(torch.linalg.vector_norm(arm.fk(c[None])[0, :3] - x[i, :3])) for c in cand[i]) for i in range(5)]
    assert np.allclose(err[:5].numpy(), by_hand, atol=1e-12)
    assert s.report["steps"] == SMALL["max_steps"] and s.report["points"] == SMALL["points"]


def test_the_settings_refuse_what_cannot_train():
    for bad in (dict(heads=0), dict(points=1), dict(time_s=-1.0), dict(time_s=math.inf), dict(hidden=[]),
                dict(hidden=[0]), dict(max_steps=True)):
        with pytest.raises(ValueError, match=next(iter(bad)).split("_")[0]):
            StartsSettings(**bad).check()


@pytest.mark.parametrize("place", ["before_steps", "after_steps"])
def test_the_compiled_proposal_route_gives_the_torch_routes_answers(with_starts, far, place):
    x, seeds, z = far
    a = with_starts.solve(x, z=z, seed=seeds, refine=True, proposals=place)
    b = with_starts.solve(x, z=z, seed=seeds, refine=True, proposals=place, backend="torch")
    for field in ("status", "route", "steps", "restarts", "proposals"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field
    assert float((a.iterations == b.iterations).double().mean()) >= 0.98
    assert float((a.q - b.q).abs().max()) <= 1e-8
    names = a.route_names()
    assert names.count("proposal") >= len(x) // 2  # (the new route is what is compared)
    if place == "after_steps":
        assert "steps" in names


def test_proposal_answers_say_what_holds_checked_with_the_arms_own_residual(arm, with_starts, far):
    x, seeds, z = far
    a = with_starts.solve(x, z=z, seed=seeds, refine=True)
    xt, st, zt = (torch.as_tensor(v) for v in (x, seeds, z))
    F = arm.extended_residual(a.q, st, xt, zt)
    prop = a.route == ROUTES.index("proposal")
    reach, pose = prop & (a.status == 0), prop & (a.status == 2)
    assert bool(reach.any())
    assert bool((torch.linalg.vector_norm(F[reach], dim=-1) <= 1e-10).all() and arm.within_limits(a.q[reach]).all())
    assert bool((torch.linalg.vector_norm(F[pose, :arm.m], dim=-1) <= 1e-10).all())
    assert bool((torch.linalg.vector_norm(F[pose], dim=-1) > 1e-10).all())
    # a row solved from a proposal made at least one start; a row solved otherwise beyond the reach made
    # them all twice (the optimum directly, then the pose first)
    assert bool((a.proposals[prop] >= 1).all())
    far_rest = ~prop & ~a.within_reach
    assert bool((a.proposals[far_rest] == 2 * with_starts.starts.heads).all())


def test_a_proposal_route_answer_is_the_newton_solve_from_the_chosen_start(arm, with_starts, far):
    """Independent of the route's bookkeeping: damped Newton on F(q; seed) = (x, z) from the first
    proposal in the route's order, where the route says that start won, recomputed by solve_extended."""
    from mnn_torch.solve.newton import solve_extended

    x, seeds, z = far
    a = with_starts.solve(x, z=z, seed=seeds, refine=True)
    xt, st, zt = (torch.as_tensor(v) for v in (x, seeds, z))
    P = propose(with_starts.starts, arm, xt)
    rows = torch.nonzero((a.route == ROUTES.index("proposal")) & (a.status == 0) & (a.proposals == 1))[:, 0][:10]
    assert len(rows)
    # the first start in the route's order: least pose key plus 0.5 |start - seed|^2
    fk = arm.fk(P[rows].reshape(-1, arm.n)).reshape(len(rows), P.shape[1], -1)
    w_r = 1.0 / with_starts.reach.reach_rad
    key = ((xt[rows, None, :3] - fk[..., :3]) / with_starts.reach.reach_m).square().sum(-1) \
        + ((xt[rows, None, 3:9] - fk[..., 3:9]) * w_r).square().sum(-1) + 0.5 * (P[rows] - st[rows, None]).square().sum(-1)
    start = P[rows, key.argmin(1)]
    fin = solve_extended(arm, xt[rows], start, q0=st[rows], z=zt[rows], tol=1e-10, max_iter=100, stall_patience=8)
    assert bool(fin.converged.all())
    assert float((fin.q - a.q[rows]).abs().max()) <= 1e-8


def test_proposals_that_are_not_finite_are_never_tried(arm, with_starts, far):
    x, seeds, z = far
    table_only = with_starts.solve(x, z=z, seed=seeds, refine=True, learned_starts=False)
    assert table_only.proposals is not None and int(table_only.proposals.sum()) == 0
    K, n = with_starts.starts.heads, arm.n

    def broken(heads) -> NetworkIK:  # those heads' postures NaN (their output biases), in both runtimes
        net = copy.deepcopy(with_starts.starts)
        with torch.no_grad():
            for k in heads:
                net.layers[-1].bias[k * n:(k + 1) * n] = math.nan
        return NetworkIK(with_starts.model, arm, home=HOME, domain=DOMAIN, starts=net)

    none = broken(range(K)).solve(x, z=z, seed=seeds, refine=True)
    assert torch.equal(none.q, table_only.q) and torch.equal(none.route, table_only.route)
    assert int(none.proposals.sum()) == 0
    half = broken(range(1, K, 2))
    a = half.solve(x, z=z, seed=seeds, refine=True)
    b = half.solve(x, z=z, seed=seeds, refine=True, backend="torch")
    assert torch.equal(a.route, b.route) and torch.equal(a.proposals, b.proposals)
    assert float((a.q - b.q).abs().max()) <= 1e-8
    assert int(a.proposals.max()) <= 2 * (K // 2) and "proposal" in a.route_names()


def test_the_solutions_start_from_the_proposals_too_in_both_routes(arm, with_starts, far):
    x, seeds, z = far
    rows = slice(0, 20)
    zero = np.zeros_like(z[rows])
    a = with_starts.solve(x[rows], z=zero, seed=seeds[rows], refine=True, solutions=6)
    b = with_starts.solve(x[rows], z=zero, seed=seeds[rows], refine=True, solutions=6, backend="torch")
    assert torch.equal(a.solutions.count, b.solutions.count)
    assert float((a.solutions.q - b.solutions.q).nan_to_num(0.0).abs().max()) <= 1e-8
    without = with_starts.solve(x[rows], z=zero, seed=seeds[rows], refine=True, solutions=6, learned_starts=False)
    assert int(a.solutions.count.sum()) >= int(without.solutions.count.sum()) - 2


def test_a_checkpoint_carries_the_starts_network_and_refuses_a_corrupt_one(arm, starts, tmp_path):
    model, s = starts
    ck = tmp_path / "seeded.ckpt"
    state = starts_state(model, s)
    info = {"config": {}, "starts": {k: state[k] for k in ("model_config", "trained")}}
    save_checkpoint(ck, Checkpoint(info=info, model={"w": torch.zeros(2)}, optimizer=None, rng=None, starts=state["state"]))
    back = load_checkpoint(ck)
    again = starts_from_state(back.info["starts"], back.starts, arm)
    x = arm.fk(torch.as_tensor(uniform_postures(arm, np.random.default_rng(4), 20)))
    assert torch.equal(propose(again, arm, x), propose(model, arm, x))
    # tensors under "starts" without its description in info: refused, as any corrupt field
    save_checkpoint(ck, Checkpoint(info={"config": {}}, model={"w": torch.zeros(2)}, optimizer=None, rng=None,
                                   starts=state["state"]))
    with pytest.raises(CheckpointError, match="corrupt contents: starts"):
        load_checkpoint(ck)
    # a starts network for another arm is refused with the shapes named
    with pytest.raises(ValueError, match="maps"):
        starts_from_state({"model_config": {**state["model_config"], "n_out": arm.n + 1}}, state["state"], arm)


def test_mnn_starts_refuses_a_checkpoint_that_is_not_seeded(arm, tmp_path):
    from mnn_torch.config import config_to_dict, load_config
    from mnn_torch.nn.model import StaticMLP

    cfg = load_config("configs/panda-pose.yaml")
    net = StaticMLP(arm.x_dim + arm.r, [8], arm.n, init_range=None, activation="silu")
    info = {"config": config_to_dict(cfg), "model_config": net.config(), "dataset": {"train": {"region": {"kind": "box"}}}}
    ck = tmp_path / "box.ckpt"
    save_checkpoint(ck, Checkpoint(info=info, model=net.state_dict(), optimizer=None, rng=None))
    with pytest.raises(ValueError, match="not a seeded network"):
        add_starts(str(ck), str(tmp_path / "out.ckpt"), StartsSettings(**{**SMALL, "max_steps": 1}))
    assert not (tmp_path / "out.ckpt").exists()
    with pytest.raises(FileExistsError, match="--force"):
        add_starts(str(ck), str(ck), StartsSettings(**{**SMALL, "max_steps": 1}))


def test_a_route_tries_only_the_first_proposals_in_its_order(with_starts, far, monkeypatch):
    import mnn_torch.runtime.seeded as sd

    x, seeds, z = far
    monkeypatch.setattr(sd, "ROUTE_PROPOSALS", 2)
    a = with_starts.solve(x, z=z, seed=seeds, refine=True)
    b = with_starts.solve(x, z=z, seed=seeds, refine=True, backend="torch")
    assert torch.equal(a.route, b.route) and torch.equal(a.proposals, b.proposals) and torch.equal(a.status, b.status)
    assert float((a.q - b.q).abs().max()) <= 1e-8
    assert int(a.proposals.max()) == 4  # two starts, each twice (F directly, then the pose first)
    full = with_starts.solve(x, z=z, seed=seeds, refine=True, proposals="before_steps")
    # the rows the first two solve are solved the same way with all four
    first = (a.route == ROUTES.index("proposal")) & (a.proposals <= 2) & (a.status == 0)
    assert bool(first.any()) and torch.equal(a.q[first], full.q[first])


def test_the_cached_numpy_limits_are_the_arms_and_cannot_be_changed(arm):
    lo, hi = arm.joint_limits_np()
    tlo, thi = arm.joint_limits(torch.float64, "cpu")
    assert np.array_equal(lo, tlo.numpy()) and np.array_equal(hi, thi.numpy())
    assert arm.joint_limits_np()[0] is lo  # computed once
    with pytest.raises(ValueError):
        lo[0] = 0.0
