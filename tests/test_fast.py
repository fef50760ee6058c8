"""The compiled Newton loop (mnn_torch.solve.fast, numba) against the torch
reference loop of solve_extended (``backend="torch"``).

Both run the same algorithm on the same rows in float64, in a different order
of operations, so they agree to rounding: the same rows converge, to the same
solution within 1e-12 rad, and the same iteration counts on (all but 1% of)
converged rows: a row whose last residual lands within rounding of the
tolerance may take a step more or less, and a row that never converges, say
one stuck on a joint limit, wanders chaotically and may stop a few iterations
apart. Covered: the Panda in
pose (cofactor basis, r = 1) and position (Baillieul, r = 4); the mixed-axes
URDF (tilted axes, a fixed joint mid-chain, a continuous joint, a tool
offset); a generated 9-joint chain in pose (Baillieul, r = 3); plain Newton
and damped steps; the stall and limit rules; a singular start handed back to
the torch path; threads; shapes; and the choice of backend.
"""

import math
from pathlib import Path

import numpy as np

import pytest
import torch

from mnn_torch.solve import fast as fastsolve
from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.kinematics.urdf import PANDA_HOME, panda_urdf_path
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.solve.newton import solve_extended

pytest.importorskip("numba")  # the `fast` extra: make install installs it, so this runs in CI

F64 = torch.float64
DATA = Path(__file__).parent / "data"


def _chain_urdf(path: Path, n: int) -> Path:
    """An n-joint serial arm with tilted axes and offsets (deterministic), limits +-2.6 rad."""
    links = "".join(f'<link name="l{i}"/>' for i in range(n + 1))
    joints = []
    for i in range(n):
        ax = ["0 0 1", "0 1 0.2", "1 0 0.3", "0.2 1 0", "0 0.3 1"][i % 5]
        joints.append(
            f'<joint name="j{i}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
            f'<origin xyz="{0.02 * (i % 3)} {0.01 * (i % 2)} {0.12 + 0.01 * i}" rpy="{0.1 * (i % 4)} 0.05 {-0.07 * i}"/>'
            f'<axis xyz="{ax}"/><limit lower="-2.6" upper="2.6" effort="1" velocity="1"/></joint>')
    path.write_text(f'<?xml version="1.0"?><robot name="arm{n}">{links}{"".join(joints)}</robot>')
    return path


def _targets(chain, count, seed, noise, spread=0.8, home=None):
    """Targets fk(q_t), z = g(q_t) (each exactly solvable, some near or beyond a limit after
    clamping), warm starts q_t + noise, q0 = home."""
    gen = torch.Generator().manual_seed(seed)
    home = chain.home_default() if home is None else torch.tensor(home, dtype=F64)
    lo, hi = chain.joint_limits()
    q_t = torch.maximum(torch.minimum(home + spread * (2 * torch.rand(count, chain.n, generator=gen, dtype=F64) - 1), hi), lo)
    q0 = home.expand(count, chain.n).clone()
    x = chain.fk(q_t)
    z = chain.constraint(q_t, q0)
    q_init = q_t + noise * torch.randn(count, chain.n, generator=gen, dtype=F64)
    return x, q_init, q0, z


def _assert_agree(chain, fast, ref, it_exact=0.95):
    assert torch.equal(fast.converged, ref.converged)
    conv = ref.converged
    assert float(conv.double().mean()) > 0.5  # not a test of failures only
    assert (fast.q - ref.q)[conv].abs().max() < 1e-12
    # iterations: a row whose residual lands within rounding of the tolerance may take a step more
    # or less (seen: 3 of 4959 pose test targets), so all but 1% of converged rows agree exactly
    assert float((fast.iterations == ref.iterations)[conv].double().mean()) >= 0.99
    assert float((fast.iterations == ref.iterations).double().mean()) >= it_exact
    assert (fast.residual[conv] <= 1e-10).all()
    assert torch.equal(fast.within_limits, ref.within_limits)
    # F is the residual vector whose norm is the residual, at the returned q
    assert torch.allclose(torch.linalg.vector_norm(fast.F, dim=-1), fast.residual, rtol=1e-12, atol=0)
    # fk is the task code the returned q reaches
    assert (fast.fk - chain.fk(fast.q)).abs().max() < 1e-14 and (ref.fk - chain.fk(ref.q)).abs().max() == 0


CASES = {
    "panda-pose": lambda tmp: SerialChain(panda_urdf_path(), "panda_link8", task="pose"),
    "panda-position": lambda tmp: SerialChain(panda_urdf_path(), "panda_link8", task="position"),
    "mixed-pose": lambda tmp: SerialChain(DATA / "mixed_axes.urdf", "tool", task="pose"),
    "mixed-position": lambda tmp: SerialChain(DATA / "mixed_axes.urdf", "tool", task="position"),
    "nine-joint-pose": lambda tmp: SerialChain(_chain_urdf(tmp / "arm9.urdf", 9), "l9", task="pose"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("newton,noise", [(True, 0.02), (False, 0.3)])
def test_compiled_loop_equals_the_torch_loop(case, newton, noise, tmp_path):
    chain = CASES[case](tmp_path)
    home = PANDA_HOME if case.startswith("panda") else None
    x, q_init, q0, z = _targets(chain, 400, seed=5, noise=noise, home=home)
    ref = solve_extended(chain, x, q_init, q0=q0, z=z, newton=newton, backend="torch")
    fast = solve_extended(chain, x, q_init, q0=q0, z=z, newton=newton, backend="numba")
    _assert_agree(chain, fast, ref)


@pytest.mark.slow
def test_the_nine_joint_chain_has_a_baillieul_pose_basis(tmp_path):
    chain = CASES["nine-joint-pose"](tmp_path)
    assert chain.r == 3 and chain.primary_joints is not None  # the r > 1 pose branch is the one tested


@pytest.mark.parametrize("task", ["pose", "position"])
def test_compiled_loop_applies_the_stall_and_limit_rules_like_the_torch_loop(task):
    # Half the targets are out of reach (pushed 0.3 m away) or need a joint beyond its limit
    # (wide spread, clamped): the rows that stop early must be the same rows, stopped the same way.
    chain = SerialChain(panda_urdf_path(), "panda_link8", task=task)
    x, q_init, q0, z = _targets(chain, 300, seed=9, noise=0.05, spread=1.6, home=PANDA_HOME)
    x = x.clone()
    x[::2, :3] += 0.3
    for patience in (None, 3):
        ref = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True, stall_patience=patience, backend="torch")
        fast = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True, stall_patience=patience, backend="numba")
        assert torch.equal(fast.converged, ref.converged)
        assert float((~ref.converged).double().mean()) > 0.3  # many rows do fail
        assert (fast.q - ref.q)[ref.converged].abs().max() < 1e-12
        assert float((fast.iterations == ref.iterations)[ref.converged].double().mean()) >= 0.99
        assert float((fast.iterations == ref.iterations).double().mean()) > 0.9
        assert float((fast.at_limit == ref.at_limit).double().mean()) > 0.97
        lo, hi = chain.joint_limits()
        assert ((fast.q >= lo) & (fast.q <= hi)).all()  # clamped in the compiled loop too
        # fk(q) also where the last step was rejected (the compiled loop's scratch then holds the
        # rejected point's forward pass, so it runs q's again)
        assert (fast.fk - chain.fk(fast.q)).abs().max() < 1e-14
    # the stall rule stops the hopeless rows much sooner in both loops
    slow = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True, backend="numba")
    quick = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True, stall_patience=3, backend="numba")
    assert quick.iterations.sum() < slow.iterations.sum()


def test_a_singular_start_is_handed_to_the_torch_loop():
    # The stretched 4-joint arm at q = 0: rank J = 2 < m = 3 exactly, so N = 0 and J_F needs the
    # slow exact formula the torch loop has. The compiled loop says so for that row only, and
    # solve_extended answers it with the torch loop: every row equals the reference.
    chain = SerialChain(DATA / "stretched_4dof.urdf", "tip")
    q0 = torch.tensor([0.1, 0.2, -0.3, 0.4], dtype=F64)
    q_init = torch.stack([torch.zeros(4, dtype=F64), torch.full((4,), 0.3, dtype=F64)])
    x = chain.fk(torch.tensor([[0.2, -0.3, 0.4, 0.1], [0.5, 0.1, -0.2, 0.3]], dtype=F64))
    z = torch.zeros(2, 1, dtype=F64)
    lo, hi = chain.joint_limits()
    opts = dict(tol=1e-10, max_iter=100, max_step=0.5, damping=1e-9, clamp=True, limit_patience=8, newton=False,
                stall_patience=None)
    slow = fastsolve.solve_rows(chain, torch.clamp(q_init, lo, hi), q0.expand(2, 4), x, z, **opts)[5]
    assert slow.tolist() == [True, False]
    fast = solve_extended(chain, x, q_init, q0=q0, z=z, backend="numba")
    ref = solve_extended(chain, x, q_init, q0=q0, z=z, backend="torch")
    assert torch.equal(fast.q[0], ref.q[0]) and fast.iterations[0] == ref.iterations[0]
    assert torch.equal(fast.fk[0], chain.fk(ref.q[0]))
    assert torch.equal(fast.converged, ref.converged) and bool(ref.converged.all())
    assert (fast.q - ref.q).abs().max() < 1e-12


def test_compiled_loop_is_the_same_bits_on_one_thread_and_two():
    import numba

    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    x, q_init, q0, z = _targets(chain, 1500, seed=2, noise=0.05, home=PANDA_HOME)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True, backend="numba")
        assert numba.get_num_threads() == 1
        torch.set_num_threads(2)
        two = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True, backend="numba")
    finally:
        torch.set_num_threads(before)
    assert torch.equal(one.q, two.q) and torch.equal(one.F, two.F) and torch.equal(one.iterations, two.iterations)


def test_compiled_loop_keeps_batch_shapes_and_broadcasts_like_the_torch_loop():
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    x, q_init, q0, z = _targets(chain, 6, seed=4, noise=0.02, home=PANDA_HOME)
    home = torch.tensor(PANDA_HOME, dtype=F64)
    for backend in ("numba", "torch"):
        sol = solve_extended(chain, x.reshape(2, 3, 9), home, q0=home, backend=backend)  # z = 0, one start
        assert sol.q.shape == (2, 3, 7) and sol.residual.shape == (2, 3) and sol.F.shape == (2, 3, 7)
    fast = solve_extended(chain, x.reshape(2, 3, 9), home, q0=home, backend="numba")
    ref = solve_extended(chain, x.reshape(2, 3, 9), home, q0=home, backend="torch")
    assert torch.equal(fast.converged, ref.converged) and (fast.q - ref.q).abs().max() < 1e-12


def test_backend_choice_and_its_errors():
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    x, q_init, q0, z = _targets(chain, 4, seed=1, noise=0.01, home=PANDA_HOME)
    with pytest.raises(ValueError, match="backend must be one of auto, torch, numba"):
        solve_extended(chain, x, q_init, backend="cuda")
    arm = PlanarArm([2.0, 1.0, 0.5])
    with pytest.raises(ValueError, match="URDF chains only"):
        solve_extended(arm, torch.tensor([[1.5, 1.0]], dtype=F64), torch.zeros(1, 3, dtype=F64), backend="numba")
    with pytest.raises(ValueError, match="float64 only"):
        solve_extended(chain, x.float(), q_init.float(), tol=1e-5, backend="numba")
    assert fastsolve.why_unsupported(chain, x) is None
    assert "float64" in fastsolve.why_unsupported(chain, x.float())
    # auto: float32 and the planar arm run the torch loop (no error), float64 chains the compiled one
    s32 = solve_extended(chain, x.float(), q_init.float(), q0=q0.float(), z=z.float(), tol=1e-4)
    assert s32.q.dtype == torch.float32 and bool(s32.converged.all())
    auto = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True)
    fast = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True, backend="numba")
    assert torch.equal(auto.q, fast.q)


@pytest.mark.parametrize("case", list(CASES))
def test_kernel_residual_and_jacobian_equal_the_chains(case, tmp_path):
    # One row at a time through the compiled residual and J_F, against SerialChain's batched
    # extended_residual and extended_jacobian (themselves checked against pinocchio and autograd
    # in test_chain.py), at random postures anywhere in the joint ranges.
    from mnn_torch.solve import _kernel as k

    chain = CASES[case](tmp_path)
    C = fastsolve.chain_constants(chain)
    gen = torch.Generator().manual_seed(8)
    lo, hi = chain.joint_limits()
    lo, hi = torch.clamp(lo, min=-3.0), torch.clamp(hi, max=3.0)
    q = lo + (hi - lo) * torch.rand(50, chain.n, generator=gen, dtype=F64)
    q0 = lo + (hi - lo) * torch.rand(50, chain.n, generator=gen, dtype=F64)
    x = chain.fk(lo + (hi - lo) * torch.rand(50, chain.n, generator=gen, dtype=F64))
    z = 0.1 * torch.randn(50, chain.r, generator=gen, dtype=F64)
    r_ref = chain.extended_residual(q, q0, x, z)
    J_ref = chain.extended_jacobian(q, q0)
    S = k._scratch(chain.n, chain.m)
    Rd, rv = np.empty((3, 3)), np.empty(chain.n)
    for i in range(50):
        if chain.task == "pose":
            k.rotation_from_code(x[i].numpy(), Rd)
        singular = k.residual(q[i].numpy(), q0[i].numpy(), x[i].numpy(), z[i].numpy(), Rd, chain.task == "pose",
                               chain.m, C, S, rv)
        assert not singular
        assert np.abs(rv - r_ref[i].numpy()).max() < 1e-13 * (1 + np.abs(r_ref[i].numpy()).max())  # g reaches 100 here
        assert k.jacobian(chain.task == "pose", chain.m, C, S)
        JF = S[17]
        assert np.abs(JF - J_ref[i].numpy()).max() < 1e-11 * (1 + np.abs(J_ref[i].numpy()).max())


def test_kernel_rotation_log_equals_so3_log_in_all_three_regimes():
    # small angles (the series), middle angles, and angles near pi (the axis from the symmetric part)
    from mnn_torch.solve import _kernel as k
    from mnn_torch.kinematics.rotations import quat_to_rotation
    from mnn_torch.kinematics.rotations import so3_log

    gen = torch.Generator().manual_seed(3)
    axes = torch.nn.functional.normalize(torch.randn(60, 3, generator=gen, dtype=F64), dim=-1)
    angles = torch.cat([torch.full((20,), 1e-4, dtype=F64), torch.linspace(0.1, 2.0, 20, dtype=F64),
                        torch.linspace(2.2, math.pi - 1e-9, 20, dtype=F64)])
    quat = torch.cat([torch.cos(angles / 2)[:, None], torch.sin(angles / 2)[:, None] * axes], -1)
    E = quat_to_rotation(quat)
    ref = so3_log(E)
    w = np.empty(3)
    for i in range(60):
        k.so3_log(np.ascontiguousarray(E[i].numpy()), w)
        assert np.abs(w - ref[i].numpy()).max() < 1e-12
        assert abs(np.linalg.norm(w) - float(angles[i])) < 1e-7


def test_without_numba_auto_runs_the_torch_loop_and_numba_says_why(monkeypatch):
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    x, q_init, q0, z = _targets(chain, 8, seed=6, noise=0.01, home=PANDA_HOME)
    monkeypatch.setattr(fastsolve, "available", lambda: False)
    called = []
    monkeypatch.setattr(fastsolve, "solve_rows", lambda *a, **k: called.append(1))
    auto = solve_extended(chain, x, q_init, q0=q0, z=z)
    ref = solve_extended(chain, x, q_init, q0=q0, z=z, backend="torch")
    assert not called and torch.equal(auto.q, ref.q) and bool(auto.converged.all())
    with pytest.raises(ValueError, match=r"numba is not installed or does not import \(pip install 'mnn-torch\[fast\]'\)"):
        solve_extended(chain, x, q_init, backend="numba")


@pytest.mark.parametrize("opts", [dict(enforce_limits=False), dict(max_iter=0), dict(max_iter=1), dict(stall_patience=0),
                                  dict(limit_patience=0), dict(damping=1e-3, newton=False)])
def test_compiled_loop_equals_the_torch_loop_at_edge_options(opts):
    # no clamping (the solution may leave the limits and is then only flagged), no or one
    # iteration, patience 0 (every row stops after its first step), heavier damping
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    x, q_init, q0, z = _targets(chain, 200, seed=12, noise=0.05, spread=1.4, home=PANDA_HOME)
    kw = dict(newton=True, **opts) if "newton" not in opts else opts
    ref = solve_extended(chain, x, q_init, q0=q0, z=z, backend="torch", **kw)
    fast = solve_extended(chain, x, q_init, q0=q0, z=z, backend="numba", **kw)
    assert torch.equal(fast.residual <= 1e-10, ref.residual <= 1e-10)
    # within_limits too, but for solutions on a limit to rounding (these targets were made by clamping
    # postures to the limits, so without the clamp some solutions land 1e-16 to either side of one)
    lo, hi = chain.joint_limits()
    clear = ((ref.q - lo).abs().amin(-1) > 1e-9) & ((hi - ref.q).abs().amin(-1) > 1e-9)
    assert torch.equal(fast.within_limits[clear], ref.within_limits[clear])
    assert torch.equal(fast.converged[clear], ref.converged[clear])
    assert float((fast.iterations == ref.iterations).double().mean()) >= 0.95
    both = fast.iterations == ref.iterations
    assert (fast.q - ref.q)[both].abs().max() < 1e-10
    assert (fast.fk - chain.fk(fast.q)).abs().max() < 1e-14
    if opts.get("max_iter") == 0:
        assert torch.equal(fast.q, torch.clamp(q_init, *chain.joint_limits())) and not bool(fast.iterations.any())
    if opts.get("enforce_limits") is False:
        assert not bool(ref.within_limits.all())  # some solutions do leave the limits here


def test_an_empty_batch_gives_empty_results_on_both_loops():
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    x = torch.empty(0, 9, dtype=F64)
    for backend in ("torch", "numba"):
        sol = solve_extended(chain, x, torch.tensor(PANDA_HOME, dtype=F64), backend=backend)
        assert sol.q.shape == (0, 7) and sol.fk.shape == (0, 9) and sol.converged.shape == (0,)


@pytest.mark.parametrize("bad", [dict(stall_patience=-1), dict(stall_patience=2.5), dict(limit_patience=-1),
                                 dict(limit_patience=True), dict(max_iter=-1), dict(max_iter=3.0), dict(damping=0.0),
                                 dict(damping=float("nan"))])
def test_bad_solver_options_are_refused_before_either_loop_runs(bad):
    # (the two loops would read them differently: the torch loop compares floats, the kernel takes ints)
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    x, q_init, q0, z = _targets(chain, 2, seed=1, noise=0.01, home=PANDA_HOME)
    name = next(iter(bad))
    for backend in ("torch", "numba"):
        with pytest.raises(ValueError, match=name):
            solve_extended(chain, x, q_init, backend=backend, **bad)


def test_a_spatial_dataset_records_the_newton_loop_that_built_it(monkeypatch):
    from mnn_torch.kinematics.arms import make_arm
    from mnn_torch.config import config_from_dict
    from mnn_torch.data.build import build_split

    cfg = config_from_dict({
        "name": "t", "arm": {"urdf": str(panda_urdf_path()), "tip_link": "panda_link8", "task": "pose"},
        "data": {"region": {"kind": "box", "half_size": [0.05, 0.05, 0.05], "max_angle_deg": 5},
                 "home": list(PANDA_HOME), "train_points": 40, "test_points": 20, "paths": "random", "step": 0.02},
        "model": {"kind": "mlp", "hidden": [8]}, "eval": {"line": None}})
    arm = make_arm(cfg.arm)
    assert build_split(cfg, "train").meta["newton_loop"] == "numba"
    monkeypatch.setattr(fastsolve, "available", lambda: False)
    assert build_split(cfg, "train").meta["newton_loop"] == "torch"
    assert fastsolve.loop_for(arm, torch.float32) == "torch"
