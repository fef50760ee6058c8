"""The fast paths of the Newton solve against their references.

- :func:`solve_extended`'s torch loop (``backend="torch"``; the compiled one is
  held to it in tests/test_fast.py) (active rows compacted, blocks of ``chunk`` rows, J_F
  formed only at accepted unconverged iterates) against the plain full-batch
  Levenberg-Marquardt loop it replaced (``_reference_solve`` below, the
  previous code of solve_extended kept here as the reference): the same q,
  iterations and convergence on seeded batches, planar (bit for bit) and
  Panda (pose r = 1 and position r = 4).
- ``SerialChain.extended_residual_staged``: J_F at chosen rows equals
  extended_jacobian at those rows; the residual equals the separate calls.
- The cofactor path (one LU of [J^T, e_s], lu_solve) against explicit
  determinants and autograd J_F on random and near-singular Panda postures.
- ``newton=True`` (plain Newton steps, damped after a rejection; used by
  network_ik.query's refinement): the same solutions as the damped default.
"""

import math

import pytest
import torch

from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.kinematics.urdf import PANDA_HOME, panda_urdf_path
from mnn_torch.kinematics.chain import SerialChain
from mnn_torch.solve.newton import limit_flags, solve_extended

F64 = torch.float64


@torch.no_grad()
def _reference_solve(arm, x, q_init, q0, z, tol=1e-10, max_iter=100, max_step=0.5, damping=1e-9, limit_patience=8):
    """The previous solve_extended: the whole batch indexed by the active rows each iteration,
    J_F from extended_residual_and_jacobian at every trial point (SerialChain) or from
    extended_jacobian at the start of each iteration (other arms)."""
    n = arm.n
    q = q_init.clone()
    lo, hi = arm.joint_limits(x.dtype, x.device)
    clamp = bool(torch.isfinite(lo).any() or torch.isfinite(hi).any())
    if clamp:
        q = torch.clamp(q, lo, hi)
    fused = isinstance(arm, SerialChain)
    eye = torch.eye(n, dtype=x.dtype)
    lam = torch.full(q.shape[:-1], float(damping), dtype=x.dtype)
    if fused:
        r, JF_all = arm.extended_residual_and_jacobian(q, q0, x, z)
    else:
        r = arm.extended_residual(q, q0, x, z)
    res = torch.linalg.vector_norm(r, dim=-1)
    iters = torch.zeros(q.shape[:-1], dtype=torch.long)
    stall = torch.zeros(q.shape[:-1], dtype=torch.long)
    idx = torch.nonzero((res > tol) & torch.isfinite(res)).flatten()
    for _ in range(max_iter):
        if idx.numel() == 0:
            break
        qa, q0a, ra, resa, lama = q[idx], q0[idx], r[idx], res[idx], lam[idx]
        JF = JF_all[idx] if fused else arm.extended_jacobian(qa, q0a)
        JFt = JF.transpose(-1, -2)
        JtJ = JFt @ JF
        A = JtJ + lama[:, None, None] * (eye + torch.diag_embed(torch.diagonal(JtJ, dim1=-2, dim2=-1)))
        dq = -torch.linalg.solve(A, (JFt @ ra[:, :, None])[:, :, 0])
        big = dq.abs().amax(-1, keepdim=True)
        dq = dq * torch.clamp(max_step / big.clamp_min(1e-300), max=1.0)
        q_new = qa + dq
        if clamp:
            q_new = torch.clamp(q_new, lo, hi)
        if fused:
            r_new, JF_new = arm.extended_residual_and_jacobian(q_new, q0a, x[idx], z[idx])
        else:
            r_new = arm.extended_residual(q_new, q0a, x[idx], z[idx])
        res_new = torch.linalg.vector_norm(r_new, dim=-1)
        better = (res_new < resa) & torch.isfinite(res_new)
        q[idx] = torch.where(better[:, None], q_new, qa)
        r[idx] = torch.where(better[:, None], r_new, ra)
        res[idx] = torch.where(better, res_new, resa)
        if fused:
            JF_all[idx] = torch.where(better[:, None, None], JF_new, JF)
        lama = torch.where(better, (lama / 4).clamp_min(1e-15), lama * 8)
        lam[idx] = lama
        iters[idx] += 1
        keep = (res[idx] > tol) & (lama < 1e12) & torch.isfinite(res[idx])
        if clamp:
            pinned = limit_flags(arm, q[idx])[1] & ~(res[idx] <= 0.5 * resa)
            st = torch.where(pinned, stall[idx] + 1, torch.zeros_like(stall[idx]))
            stall[idx] = st
            keep = keep & (st < limit_patience)
        idx = idx[keep]
    within = limit_flags(arm, q)[0]
    return q, res, iters, (res <= tol) & within


def _panda_targets(task, count, seed, noise):
    """Targets fk(q_t) of seeded postures around the home, warm starts q_t + noise, q0 = home,
    z = the constraint value at q_t (so each target has an exact solution, some near a limit)."""
    chain = SerialChain(panda_urdf_path(), "panda_link8", task=task)
    gen = torch.Generator().manual_seed(seed)
    home = torch.tensor(PANDA_HOME, dtype=F64)
    lo, hi = chain.joint_limits()
    q_t = torch.maximum(torch.minimum(home + 0.8 * (2 * torch.rand(count, 7, generator=gen, dtype=F64) - 1), hi), lo)
    q0 = home.expand(count, 7).clone()
    x = chain.fk(q_t)
    z = chain.constraint(q_t, q0)
    q_init = q_t + noise * torch.randn(count, 7, generator=gen, dtype=F64)
    return chain, x, q_init, q0, z


@pytest.mark.slow
@pytest.mark.parametrize("task,noise", [("pose", 0.01), ("pose", 0.3), ("position", 0.1)])
def test_solve_extended_equals_the_previous_full_batch_loop_on_the_panda(task, noise):
    chain, x, q_init, q0, z = _panda_targets(task, 300, seed=3, noise=noise)
    q_ref, res_ref, it_ref, conv_ref = _reference_solve(chain, x, q_init, q0, z)
    for chunk in (8192, 37):
        sol = solve_extended(chain, x, q_init, q0=q0, z=z, chunk=chunk, backend="torch")
        assert torch.equal(sol.iterations, it_ref) and torch.equal(sol.converged, conv_ref)
        assert float(conv_ref.double().mean()) > 0.5  # the test is not about failures only
        # converged rows: the same solution to rounding; the others stop at the same iterate count
        assert (sol.q - q_ref)[conv_ref].abs().max() < 1e-12
        assert ((sol.residual - res_ref)[conv_ref].abs() < 1e-14).all()


@pytest.mark.slow
def test_solve_extended_is_bit_identical_to_the_previous_loop_on_the_planar_arm():
    # The planar arm (the paper's datasets) takes J_F from extended_jacobian as before: the
    # same arithmetic on the same rows, so the same bits, for any chunk size.
    arm = PlanarArm([2.0, 1.0, 0.5])
    gen = torch.Generator().manual_seed(4)
    q_t = 3 * torch.rand(500, 3, generator=gen, dtype=F64)
    q0 = q_t + 0.2 * torch.randn(500, 3, generator=gen, dtype=F64)
    x = arm.fk(q_t)
    z = 0.05 * torch.randn(500, 1, generator=gen, dtype=F64)
    q_init = q_t + 0.4 * torch.randn(500, 3, generator=gen, dtype=F64)
    q_ref, res_ref, it_ref, conv_ref = _reference_solve(arm, x, q_init, q0, z)
    for chunk in (8192, 64):
        sol = solve_extended(arm, x, q_init, q0=q0, z=z, chunk=chunk)
        assert torch.equal(sol.q, q_ref) and torch.equal(sol.residual, res_ref)
        assert torch.equal(sol.iterations, it_ref) and torch.equal(sol.converged, conv_ref)


def test_solve_extended_rejects_a_bad_chunk():
    arm = PlanarArm([2.0, 1.0, 0.5])
    x = torch.tensor([[1.5, 1.0]], dtype=F64)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="chunk"):
            solve_extended(arm, x, torch.zeros(1, 3, dtype=F64), chunk=bad)


@pytest.mark.parametrize("task", ["pose", "position"])
def test_staged_jacobian_at_chosen_rows_equals_extended_jacobian(task):
    chain, x, q, q0, z = _panda_targets(task, 40, seed=5, noise=0.05)
    r, jac = chain.extended_residual_staged(q, q0, x, z)
    assert torch.equal(r, chain.extended_residual(q, q0, x, z))
    rows = torch.tensor([0, 3, 4, 17, 39])
    JF = chain.extended_jacobian(q, q0)
    assert (jac(rows) - JF[rows]).abs().max() < 1e-15
    assert torch.equal(jac(), JF)
    res, JF2 = chain.extended_residual_and_jacobian(q, q0, x, z)
    assert torch.equal(res, r) and torch.equal(JF2, JF)


def _near_singular_panda(count, seed):
    """Panda postures: two thirds within 1e-2..1e-5 rad of the singular set q2 = q4 = q6 = 0
    (shoulder, elbow and wrist axes aligned: rank J = 5 there, every cofactor 0), a third
    random, for the conditioning of the cofactor path."""
    gen = torch.Generator().manual_seed(seed)
    home = torch.tensor(PANDA_HOME, dtype=F64)
    q = home + 0.6 * (2 * torch.rand(count, 7, generator=gen, dtype=F64) - 1)
    k = 2 * count // 3
    eps = 10.0 ** (-2 - 3 * torch.rand(k, 3, generator=gen, dtype=F64))
    sign = torch.where(torch.rand(k, 3, generator=gen) < 0.5, -1.0, 1.0).to(F64)
    q[:k, 1::2] = sign * eps
    return q


@pytest.mark.slow
def test_cofactor_path_equals_explicit_determinants_and_autograd_near_singularities():
    chain = SerialChain(panda_urdf_path(), "panda_link8", task="pose")
    q = _near_singular_panda(60, seed=6)
    q0 = torch.tensor(PANDA_HOME, dtype=F64).expand_as(q)
    J = chain.jacobian(q)
    ref_N = torch.stack([(-1) ** i * torch.linalg.det(J[..., [j for j in range(7) if j != i]]) for i in range(7)], -1)
    N = chain.null_space(q)[..., 0]
    assert (N - ref_N).abs().max() < 1e-13
    assert float(ref_N.abs().amax(-1).min()) < 1e-6  # some postures are close to singular
    x = chain.fk(q)
    z = chain.constraint(q, q0)
    JF = chain.extended_jacobian(q, q0)
    ref = torch.stack([
        torch.autograd.functional.jacobian(lambda qq: chain.extended_residual(qq, q0[b], x[b], z[b]), q[b])
        for b in range(len(q))
    ])
    scale = 1.0 + ref.abs().amax((-1, -2))
    assert float(((JF - ref).abs().amax((-1, -2)) / scale).max()) < 1e-12


@pytest.mark.parametrize("task,noise", [("pose", 0.01), ("pose", 0.3), ("position", 0.1)])
def test_newton_steps_find_the_same_solutions_as_the_damped_steps(task, noise):
    chain, x, q_init, q0, z = _panda_targets(task, 300, seed=7, noise=noise)
    lm = solve_extended(chain, x, q_init, q0=q0, z=z)
    nt = solve_extended(chain, x, q_init, q0=q0, z=z, newton=True)
    assert torch.equal(nt.converged, lm.converged) and float(lm.converged.double().mean()) > 0.5
    c = lm.converged
    assert (nt.q - lm.q)[c].abs().max() < 1e-8  # two points of the same 1e-10 residual ball
    assert float(nt.residual[c].max()) <= 1e-10
    assert (nt.iterations[c] - lm.iterations[c]).abs().max() <= 1


def test_newton_steps_fall_back_to_damped_steps_at_a_singular_start():
    # q = (0.5, 0, 0) is a stretched planar arm: J_F is singular, the Newton step is not
    # finite (or rejected), and the damped steps take over as in the default solver.
    arm = PlanarArm([2.0, 1.0, 0.5])
    x = torch.tensor([[2.0, 1.0], [1.0, 2.0]], dtype=F64)
    q_init = torch.tensor([[0.5, 0.0, 0.0], [0.5, math.pi, 0.0]], dtype=F64)
    lm = solve_extended(arm, x, q_init)
    nt = solve_extended(arm, x, q_init, newton=True)
    assert torch.isfinite(nt.q).all() and torch.equal(nt.converged, lm.converged)
    assert bool(nt.converged.all())
    assert (arm.extended_residual(nt.q, q_init, x, torch.zeros(2, 1, dtype=F64)).norm(dim=-1) <= 1e-10).all()


class _Oracle(torch.nn.Module):
    """Stands in for a network: fixed joint angles (B, n) for a batch of length-1 sequences."""

    def __init__(self, q):
        super().__init__()
        self.register_buffer("q", q)

    def forward(self, u, state=None):
        return self.q[:, None, :], ()


def test_refined_query_reports_the_residual_at_the_q_it_returns():
    # The refinement reports the solver's own residual vector (NewtonResult.F, with the cold
    # retry's where it was taken) instead of evaluating it again: it must be the residual at q.
    from mnn_torch.runtime.query import query

    chain, x, q_init, q0, z = _panda_targets("pose", 120, seed=8, noise=0.02)
    q_init[:5] = torch.tensor(PANDA_HOME, dtype=F64) + 1.5  # far starts: some take the cold retry
    out = query(_Oracle(q_init), chain, x, z=z, q0=q0, refine=True, static="first_step")
    F = chain.extended_residual(out.q, q0, x, z)
    assert float(out.reachable.double().mean()) > 0.5 and bool(out.fallback.any())
    assert (out.residual - F.norm(dim=-1)).abs().max() < 1e-15
    assert (out.position_error - F[:, :3].norm(dim=-1)).abs().max() < 1e-15
    assert (out.z_error - F[:, 6:].abs().amax(-1)).abs().max() < 1e-15
    assert bool((out.residual[out.reachable] <= 1e-10).all())


@pytest.mark.parametrize("newton,patience", [(True, 4), (False, 8)])
def test_stall_patience_gives_up_creeping_rows_only(newton, patience):
    # Targets with an exact solution (warm starts nearby) and targets out of reach (the
    # positions pushed 1 m out, beyond the reach): the rule must give up only rows that cannot converge, so
    # the converged set and its solutions are those of the solve without it, while the
    # unreachable rows stop well before max_iter (without it some creep on to the cap).
    chain, x, q_init, q0, z = _panda_targets("pose", 200, seed=11, noise=0.05)
    x = x.clone()
    x[:40, :3] += 1.0 * x[:40, :3] / x[:40, :3].norm(dim=-1, keepdim=True)
    ref = solve_extended(chain, x, q_init, q0=q0, z=z, newton=newton)
    sol = solve_extended(chain, x, q_init, q0=q0, z=z, newton=newton, stall_patience=patience)
    assert not bool(ref.converged[:40].any()) and float(ref.converged[40:].double().mean()) > 0.8
    assert torch.equal(sol.converged, ref.converged)
    c = ref.converged
    assert torch.equal(sol.iterations[c], ref.iterations[c]) and torch.equal(sol.q[c], ref.q[c])
    assert int(ref.iterations[~c].max()) == 100
    assert int(sol.iterations[~c].max()) < 50
