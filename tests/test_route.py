"""The compiled seeded route (mnn_torch.solve.route): the direct answer, the steps, the
restarts and the pose search with a pinned joint in one numba call, against the torch route it
replaces (mnn_torch.runtime.seeded with backend="torch", the reference), on whole-workspace targets from
random seeds, targets within the reach, and seeds on a joint limit (optima beyond the limit).

The network is test_stream's tiny seeded MLP fitted in float64, so both routes evaluate the same
function (the compiled one in float64 by construction).
"""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
import torch

from mnn_torch.data.regions import Reach, uniform_postures
from mnn_torch.runtime.network_ik import NetworkIK
from mnn_torch.runtime.seeded import restart_postures
from mnn_torch.solve import route
from mnn_torch.runtime.stream import SeededStream

from mnn_torch.config import load_config
from mnn_torch.kinematics.arms import make_arm

from test_stream import CONFIG, DOMAIN, HOME, _fitted_mlp

pytest.importorskip("numba")

pytestmark = pytest.mark.slow  # (the route kernel compiles once per machine, about 40 s)


@pytest.fixture(scope="module")
def arm():
    return make_arm(load_config(CONFIG).arm)


@pytest.fixture(scope="module")
def ik(arm):
    return NetworkIK(_fitted_mlp(arm), arm, home=HOME, domain=DOMAIN)


def _targets(arm, count: int, seed: int):
    """Whole-workspace targets (postures uniform inside the limits, then FK) and random seeds;
    then targets within 5 cm / 10 degrees of random seeds; then seeds with joints on a limit
    and targets near their poses (some optimum beyond the limit). Returns x, seeds, z."""
    rng = np.random.default_rng(seed)
    far_q, far_seed = uniform_postures(arm, rng, count), uniform_postures(arm, rng, count)
    near_seed = uniform_postures(arm, rng, count)
    near_x = Reach(0.05, math.radians(10)).sample(rng, arm.fk(torch.as_tensor(near_seed)).numpy())
    lo, hi = (t.numpy() for t in arm.joint_limits())
    lim_seed = uniform_postures(arm, rng, count)
    j = rng.integers(0, arm.n, count)
    lim_seed[np.arange(count), j] = np.where(rng.uniform(size=count) < 0.5, lo[j], hi[j])
    lim_x = Reach(0.05, math.radians(10)).sample(rng, arm.fk(torch.as_tensor(lim_seed)).numpy())
    x = np.concatenate([arm.fk(torch.as_tensor(far_q)).numpy(), near_x, lim_x])
    seeds = np.concatenate([far_seed, near_seed, lim_seed])
    z = np.where(rng.uniform(size=(3 * count, arm.r)) < 0.7, 0.0, rng.uniform(-0.01, 0.01, (3 * count, arm.r)))
    return x, seeds, z


@pytest.fixture(scope="module")
def both(arm, ik):
    x, seeds, z = _targets(arm, 80, 0)
    compiled = ik.solve(x, z=z, seed=seeds, refine=True)
    reference = ik.solve(x, z=z, seed=seeds, refine=True, backend="torch")
    return x, seeds, z, compiled, reference


def test_the_compiled_route_applies_to_a_seeded_mlp_on_a_urdf_chain(arm, ik):
    assert route.why_unsupported(ik.model, arm) is None
    assert "StaticMLP" in route.why_unsupported(torch.nn.Linear(2, 2), arm)


def test_the_compiled_route_gives_the_torch_routes_answers(both):
    x, seeds, z, a, b = both
    for field in ("status", "route", "steps", "restarts", "within_reach"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field
    # the same Newton iterations from the same starts (a step decision may sit within rounding of its
    # threshold on a rare row: those few may differ)
    assert float((a.iterations == b.iterations).double().mean()) >= 0.98
    assert float((a.q - b.q).abs().max()) <= 1e-8
    assert float((a.residual - b.residual).abs().max()) <= 1e-12
    assert torch.equal(a.in_domain, b.in_domain)


def test_the_comparison_covers_every_route_and_the_pose_searches(both):
    x, seeds, z, a, b = both
    routes = set(a.route_names())
    assert {"direct", "steps", "restart"} <= routes
    # a target within the reach whose optimum lies beyond a limit: the pose with the joint pinned,
    # from the direct attempt (route direct, z_not_attained), and one that then reaches the optimum
    assert bool(((a.route == 0) & (a.status == 2)).any())
    assert bool(((a.route == 2) & (a.status == 2)).any())


def test_every_compiled_status_says_what_holds_checked_with_the_arms_own_residual(arm, both):
    x, seeds, z, a, _ = both
    xt, st, zt = (torch.as_tensor(v) for v in (x, seeds, z))
    F = arm.extended_residual(a.q, st, xt, zt)
    within = arm.within_limits(a.q)
    reach = a.status == 0
    assert bool((torch.linalg.vector_norm(F[reach], dim=-1) <= 1e-10).all() and within[reach].all())
    pose = a.status == 2
    assert bool((torch.linalg.vector_norm(F[pose, :arm.m], dim=-1) <= 1e-10).all() and within[pose].all())
    assert bool((torch.linalg.vector_norm(F[pose], dim=-1) > 1e-10).all())
    # the result's residual figures are the arm's at the answers
    assert float((a.residual - torch.linalg.vector_norm(F, dim=-1)).abs().max()) <= 1e-12
    assert float((a.nearest - arm.fk(a.q)).abs().max()) <= 1e-12


def test_a_compiled_answer_does_not_depend_on_the_batch_or_its_order(arm, ik, both):
    x, seeds, z, a, _ = both
    rows = np.random.default_rng(3).permutation(len(x))[:40]
    again = ik.solve(x[rows], z=z[rows], seed=seeds[rows], refine=True)
    # bit for bit: every row is the compiled call's, one row at a time
    assert torch.equal(again.q, a.q[rows])
    one = ik.solve(x[rows[0]], z=z[rows[0]], seed=seeds[rows[0]], refine=True)
    assert torch.equal(one.q[0], a.q[rows[0]])


def test_the_compiled_route_is_rebuilt_when_the_network_changes(arm, ik, both):
    x, seeds, z, a, _ = both
    model = _fitted_mlp(arm)
    other = NetworkIK(model, arm, home=HOME, domain=DOMAIN)
    near = slice(80, 100)  # targets within the reach: the direct answer is the network's
    before = other.solve(x[near], seed=seeds[near], refine=False).q
    table = lambda: (restart_postures(arm), arm.fk(restart_postures(arm)))  # noqa: E731
    first = route.compiled_route(model, arm, table)
    assert route.compiled_route(model, arm, table) is first
    with torch.no_grad():
        model.layers[-1].bias.add_(0.01)
    second = route.compiled_route(model, arm, table)
    assert second is not first
    model.layers[0].weight.data = model.layers[0].weight.data * 1.01  # new data, no in-place change
    assert route.compiled_route(model, arm, table) is not second
    after_torch = other.solve(x[near], seed=seeds[near], refine=False).q
    assert float((after_torch - before).abs().max()) > 1e-6
    c = other.solve(x[near], seed=seeds[near], refine=True)
    t = other.solve(x[near], seed=seeds[near], refine=True, backend="torch")
    assert float((c.q - t.q).abs().max()) <= 1e-8 and torch.equal(c.status, t.status)


def test_restarts_zero_leaves_the_far_targets_to_the_steps_alone(arm, ik, both):
    x, seeds, z, a, b = both
    far = slice(0, 80)
    c = ik.solve(x[far], z=z[far], seed=seeds[far], refine=True, restarts=0)
    t = ik.solve(x[far], z=z[far], seed=seeds[far], refine=True, restarts=0, backend="torch")
    assert torch.equal(c.status, t.status) and torch.equal(c.route, t.route)
    assert int((c.route == 2).sum()) == 0 and int(c.restarts.sum()) == 0
    # a reachable answer is the one optimum both reach; a pose solution (z_not_attained) is some
    # point of the pose's self-motion manifold near where the steps ended; a not_converged q is
    # the last attempt
    reach, pose = c.status == 0, c.status == 2
    if bool(reach.any()):
        assert float((c.q - t.q)[reach].abs().max()) <= 1e-8
    assert bool(pose.any()) and float(c.position_error[pose].max()) <= 1e-10


def test_solve_called_from_threads_at_once_answers_as_alone(ik, both):
    x, seeds, z, a, _ = both
    got, errors = [None] * 4, []
    start = threading.Barrier(4)

    def work(k):
        try:
            start.wait()
            got[k] = torch.cat([ik.solve(x[i:i + 20], z=z[i:i + 20], seed=seeds[i:i + 20], refine=True).q
                                for i in range(0, len(x), 20)])
        except Exception as e:  # (reported below: a thread's exception would be lost)
            errors.append(repr(e))

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    for q in got:  # (every row is the compiled call's, one row at a time: the same bits)
        assert torch.equal(q, a.q)


def test_a_stream_shared_by_threads_answers_each_call_as_alone(arm, ik):
    stream = SeededStream(ik)
    x, seeds, z = (v[80:160] for v in _targets(arm, 80, 5))
    alone = [stream(x[i], z[i], seed=seeds[i])[0] for i in range(len(x))]
    got = [[None] * len(x) for _ in range(4)]
    start = threading.Barrier(4)

    def work(k):
        start.wait()
        for rep in range(3):
            for i in range(len(x)):
                got[k][i] = stream(x[i], z[i], seed=seeds[i])[0]

    threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(4):
        for i in range(len(x)):
            assert np.array_equal(got[k][i], alone[i])


def test_the_result_layout_names_the_kernels_columns_and_handoffs():
    from mnn_torch.solve import _route_kernel as rk

    assert [route.RouteRows.FIELDS.index(k) for k in ("status", "route", "iterations", "steps", "restarts", "within")] == \
        [rk.I_STATUS, rk.I_ROUTE, rk.I_ITERATIONS, rk.I_STEPS, rk.I_RESTARTS, rk.I_WITHIN]
    assert rk.I_HANDOFF == len(route.RouteRows.FIELDS) and rk.INFO_SIZE == rk.I_HANDOFF + 1 and rk.DONE == 0
    import inspect

    from mnn_torch.solve.pose import pose_near

    defaults = {k: p.default for k, p in inspect.signature(pose_near).parameters.items()}
    assert (rk.POSE_MAX_ITER, rk.POSE_MAX_STEP) == (defaults["max_iter"], defaults["max_step"])
    from mnn_torch.solve.newton import STATUS
    from mnn_torch.runtime.seeded import ROUTES

    assert (rk.REACHABLE, rk.Z_NOT_ATTAINED, rk.NOT_CONVERGED) == tuple(STATUS.index(k) for k in
                                                                     ("reachable", "z_not_attained", "not_converged"))
    assert (rk.DIRECT, rk.STEPS, rk.RESTART, rk.NONE) == tuple(ROUTES.index(k) for k in ("direct", "steps", "restart", "none"))


def test_a_row_the_kernel_hands_back_is_solved_by_the_whole_torch_route(arm, ik, both, monkeypatch):
    x, seeds, z, _, b = both
    rows = [0, 85, 170]  # a far target, one within the reach, one from a seed on a limit
    slow = route.RouteRows.slow
    monkeypatch.setattr(route.RouteRows, "slow", lambda self: np.isin(np.arange(len(self.arrays["q"])), rows) | slow(self))
    c = ik.solve(x, z=z, seed=seeds, refine=True)
    for field in ("status", "route", "steps", "restarts", "iterations", "within_reach"):
        assert torch.equal(getattr(c, field)[rows], getattr(b, field)[rows]), field
    # (the torch route's batched kernels round a batch of 3 and one of 240 apart in the last bits)
    assert float((c.q[rows] - b.q[rows]).abs().max()) <= 1e-12
    assert float((c.residual[rows] - b.residual[rows]).abs().max()) <= 1e-12


# ---------------------------------------------------------------- every solution
@pytest.fixture(scope="module")
def sets(arm, ik, both):
    x, seeds, z, _, _ = both
    rows = np.r_[0:30, 80:90, 160:170]  # far targets, targets within the reach, seeds on a limit
    compiled = ik.solve(x[rows], z=z[rows], seed=seeds[rows], refine=True, solutions=6)
    reference = ik.solve(x[rows], z=z[rows], seed=seeds[rows], refine=True, solutions=6, backend="torch")
    return x[rows], seeds[rows], z[rows], compiled, reference


def test_the_compiled_solutions_are_the_torch_references(sets):
    x, seeds, z, a, b = sets
    sa, sb = a.solutions, b.solutions
    assert torch.equal(sa.count, sb.count) and torch.equal(sa.optimum, sb.optimum)
    assert int(sa.count.sum()) >= len(x)  # (solutions were found: the comparison compares something)
    assert torch.equal(torch.isnan(sa.q), torch.isnan(sb.q))
    assert float((sa.q - sb.q).nan_to_num(0.0).abs().max()) <= 1e-8
    assert float((sa.phi - sb.phi).nan_to_num(0.0).abs().max()) <= 1e-10


def test_every_solution_solves_f_inside_the_limits_is_distinct_and_they_come_in_order_of_phi(arm, sets):
    x, seeds, z, a, _ = sets
    sol = a.solutions
    lo, hi = (t.numpy() for t in arm.joint_limits())
    for i in range(len(x)):
        c = int(sol.count[i])
        q = sol.q[i, :c]
        assert bool(torch.isnan(sol.q[i, c:]).all()) and bool(torch.isnan(sol.phi[i, c:]).all())
        if not c:
            continue
        xi, si, zi = (torch.as_tensor(v).expand(c, -1) for v in (x[i], seeds[i], z[i]))
        F = arm.extended_residual(q, si, xi, zi)
        assert float(torch.linalg.vector_norm(F, dim=-1).max()) <= 1e-10
        assert np.all((q.numpy() >= lo) & (q.numpy() <= hi))
        phi = 0.5 * ((q - si) ** 2).sum(-1)  # the displacement criterion, by hand
        assert float((phi - sol.phi[i, :c]).abs().max()) <= 1e-12
        assert bool((phi[1:] >= phi[:-1] - 1e-12).all())
        d = (q[:, None] - q[None]).abs().amax(-1) + torch.eye(c) * 1e9
        assert float(d.min()) > 1e-6
        if (z[i] == 0).all():  # a stationary point of phi classified, never a maximum kept
            assert set(sol.optimum[i, :c].tolist()) <= {0, 1}


def test_a_solution_called_a_minimum_is_one_by_slsqp_on_phi_along_the_pose(arm, sets):
    from scipy.optimize import minimize

    x, seeds, z, a, _ = sets
    sol = a.solutions
    lo, hi = (t.numpy() for t in arm.joint_limits())
    checked = 0
    for i in range(len(x)):
        if not (z[i] == 0).all():
            continue
        xi = torch.as_tensor(x[i])
        for k in range(int(sol.count[i])):
            if int(sol.optimum[i, k]) != 1 or checked >= 12:
                continue
            q = sol.q[i, k].numpy()
            # SLSQP on phi with the pose as its constraint, from 0.02 rad beside the minimum: back to it
            start = np.clip(q + 0.02 * np.random.default_rng(k).standard_normal(arm.n), lo, hi)
            opt = minimize(lambda v: 0.5 * np.sum((v - seeds[i]) ** 2), start, jac=lambda v: v - seeds[i],
                           constraints=[{"type": "eq", "fun": lambda v: arm.task_error(torch.as_tensor(v), xi).numpy()}],
                           bounds=list(zip(lo, hi)), method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
            assert opt.success
            # (SLSQP meets the pose to about 1e-8, so its phi may sit a hair below)
            assert opt.fun >= float(sol.phi[i, k]) * (1 - 1e-7) and np.abs(opt.x - q).max() <= 1e-4
            checked += 1
    assert checked >= 6


def test_the_routes_answer_is_among_the_solutions_unless_it_is_no_minimum(arm, sets):
    from mnn_torch.solve.pose import optimum_kind

    x, seeds, z, a, _ = sets
    sol = a.solutions
    checked = 0
    for i in range(len(x)):
        if int(a.status[i]) != 0 or int(sol.count[i]) >= 6:
            continue
        d = (sol.q[i, :int(sol.count[i])] - a.q[i]).abs().amax(-1)
        if not bool((d <= 1e-6).any()):  # left out: only a stationary point shown to be no minimum
            assert (z[i] == 0).all()
            kind = optimum_kind(arm, a.q[i:i + 1], torch.as_tensor(seeds[i:i + 1]), torch.as_tensor(x[i:i + 1]))
            assert int(kind[0]) == -1
        checked += 1
    assert checked >= 10


def test_solutions_need_refine_and_a_count(ik):
    x = ik.arm.fk(ik.home[None]).numpy()
    with pytest.raises(ValueError, match="refine"):
        ik.solve(x, seed=ik.home.numpy(), solutions=3)
    with pytest.raises(ValueError, match="solutions must be an int"):
        ik.solve(x, seed=ik.home.numpy(), refine=True, solutions=-1)


# ---------------------------------------------------------------- other arms
def _other_arm(name: str, tmp_path):
    from mnn_torch.kinematics.chain import SerialChain

    from conftest import ROOT
    from test_fast import _chain_urdf

    data = ROOT / "tests" / "data"
    return {"mixed-pose": lambda: SerialChain(data / "mixed_axes.urdf", "tool", task="pose"),
            "mixed-position": lambda: SerialChain(data / "mixed_axes.urdf", "tool", task="position"),
            "nine-joint-pose": lambda: SerialChain(_chain_urdf(tmp_path / "arm9.urdf", 9), "l9", task="pose")}[name]()


def _fitted_for(arm) -> NetworkIK:
    """A [16] seeded MLP fitted (float64) to the constrained optima near seeds uniform inside the limits."""
    from mnn_torch.nn.model import StaticMLP
    from mnn_torch.nn.seeded import seeded_inputs, seeded_width
    from mnn_torch.solve.newton import solve_extended

    rng = np.random.default_rng(0)
    seeds = torch.as_tensor(uniform_postures(arm, rng, 300))
    x = torch.as_tensor(Reach(0.05, math.radians(10)).sample(rng, arm.fk(seeds).numpy()))
    sol = solve_extended(arm, x, seeds, q0=seeds)
    ok = sol.converged
    u, base = seeded_inputs(arm, x[ok], torch.zeros(int(ok.sum()), arm.r, dtype=torch.float64), seeds[ok])
    y = sol.q[sol.converged] - base
    torch.manual_seed(0)
    model = StaticMLP(seeded_width(arm.n), [16], arm.n, init_range=None, activation="silu").double()
    model.set_normalization(u.mean(0), u.std(0).clamp_min(1e-3), y.mean(0), y.std(0).clamp_min(1e-6))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(200):
        opt.zero_grad()
        ((model(u)[0] - y) / model.out_std).square().mean().backward()
        opt.step()
    domain = {"region": {"kind": "seeded", "reach_m": 0.1, **({"reach_deg": 20.0} if arm.task == "pose" else {})},
              "z_range": [-0.01, 0.01]}
    return NetworkIK(model.eval(), arm, home=[float(v) for v in arm.home_default()], domain=domain)


@pytest.mark.parametrize("name", ["mixed-pose", "mixed-position", "nine-joint-pose"])
def test_the_compiled_route_and_solutions_equal_the_torch_ones_on_other_arms(name, tmp_path):
    arm = _other_arm(name, tmp_path)  # (mixed-pose: r = 1; the others r = 4 and 3, Baillieul's null space)
    ik = _fitted_for(arm)
    assert route.why_unsupported(ik.model, arm) is None
    rng = np.random.default_rng(1)
    far = arm.fk(torch.as_tensor(uniform_postures(arm, rng, 20))).numpy()
    near_seed = uniform_postures(arm, rng, 20)
    near = Reach(0.05, math.radians(10)).sample(rng, arm.fk(torch.as_tensor(near_seed)).numpy())
    x = np.concatenate([far, near])
    seeds = np.concatenate([uniform_postures(arm, rng, 20), near_seed])
    a = ik.solve(x, seed=seeds, refine=True, solutions=4)
    b = ik.solve(x, seed=seeds, refine=True, solutions=4, backend="torch")
    for field in ("status", "route", "steps", "restarts"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field
    reach = a.status == 0
    assert bool(reach.any()) and float((a.q - b.q)[reach].abs().max()) <= 1e-8
    assert torch.equal(a.solutions.count, b.solutions.count) and torch.equal(a.solutions.optimum, b.solutions.optimum)
    assert float((a.solutions.q - b.solutions.q).nan_to_num(0.0).abs().max()) <= 1e-8
    F = arm.extended_residual(a.q[reach], torch.as_tensor(seeds)[reach], torch.as_tensor(x)[reach],
                              torch.zeros(int(reach.sum()), arm.r, dtype=torch.float64))
    assert float(torch.linalg.vector_norm(F, dim=-1).max()) <= 1e-10
