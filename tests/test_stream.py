"""The one-target seeded call (mnn_torch.runtime.stream): the compiled coding, network and refinement
against the torch path they replace (seeded_inputs, the model in float64, solve_extended's
torch loop), and the call's failures said, never hidden.

The network is a tiny seeded Panda pose MLP fitted here in float64 to the constrained optima
of targets within 5 cm and 10 degrees of random seeds (z in the trained range), so that the
refinement starts where a trained network would put it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from mnn_torch.config import load_config
from mnn_torch.data.regions import Reach
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.runtime.network_ik import NetworkIK
from mnn_torch.nn.model import StaticMLP
from mnn_torch.nn.seeded import seeded_inputs, seeded_width
from mnn_torch.solve.newton import solve_extended
from mnn_torch.runtime.stream import SeededStream, StreamInfo, stream_latency

pytest.importorskip("numba")  # the `fast` extra: the compiled call is what these tests compare

CONFIG = "configs/panda-workspace.yaml"
HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
DOMAIN = {"region": {"kind": "seeded", "reach_m": 0.1, "reach_deg": 20.0}, "z_range": [-0.01, 0.01]}


@pytest.fixture(scope="module")
def arm():
    return make_arm(load_config(CONFIG).arm)


def _rows(arm, count: int, rng_seed: int):
    """Seeds inside the limits (0.2 rad clear of them), targets within 5 cm and 10 degrees of
    their poses, z in [-0.01, 0.01]: float64 arrays (count, n), (count, x_dim), (count, r)."""
    rng = np.random.default_rng(rng_seed)
    lo, hi = (t.numpy() for t in arm.joint_limits())
    seeds = lo + 0.2 + rng.uniform(size=(count, arm.n)) * (hi - lo - 0.4)
    x = Reach(0.05, math.radians(10)).sample(rng, arm.fk(torch.as_tensor(seeds)).numpy())
    z = rng.uniform(-0.01, 0.01, (count, arm.r))
    return seeds, x, z


def _fitted_mlp(arm, activation: str = "silu") -> StaticMLP:
    """A [16] MLP fitted (Adam, full batch) to q* - base on 300 rows whose Newton solve converged."""
    seeds, x, z = (torch.as_tensor(a) for a in _rows(arm, 300, 0))
    sol = solve_extended(arm, x, seeds, q0=seeds, z=z)
    ok = sol.converged
    u, base = seeded_inputs(arm, x[ok], z[ok], seeds[ok])
    y = sol.q[ok] - base
    torch.manual_seed(0)
    model = StaticMLP(seeded_width(arm.n), [16], arm.n, init_range=None, activation=activation).double()
    model.set_normalization(u.mean(0), u.std(0).clamp_min(1e-3), y.mean(0), y.std(0).clamp_min(1e-6))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # (a tiny net: more threads only contend, 10x slower on a busy machine)
    try:
        for _ in range(300):
            opt.zero_grad()
            loss = ((model(u)[0] - y) / model.out_std).square().mean()
            loss.backward()
            opt.step()
    finally:
        torch.set_num_threads(threads)
    return model.eval()


@pytest.fixture(scope="module")
def ik(arm):
    return NetworkIK(_fitted_mlp(arm), arm, home=HOME, domain=DOMAIN)


@pytest.fixture(scope="module")
def stream(ik):
    return SeededStream(ik)


def _random_mlp(arm, activation: str, **kwargs) -> StaticMLP:
    """An untrained float64 MLP with a normalisation of its own (every term of the forward pass
    matters)."""
    torch.manual_seed(1)
    model = StaticMLP(seeded_width(arm.n), [24, 12], arm.n, init_range=None, activation=activation, **kwargs).double()
    g = torch.Generator().manual_seed(2)
    w, k = seeded_width(arm.n), arm.n
    model.set_normalization(torch.randn(w, generator=g, dtype=torch.float64), 0.5 + torch.rand(w, generator=g, dtype=torch.float64),
                            1e-2 * torch.randn(k, generator=g, dtype=torch.float64), 0.05 + torch.rand(k, generator=g, dtype=torch.float64))
    return model.eval()


def _torch_answer(model, arm, seed, x, z) -> np.ndarray:
    """base + model(u) in float64, the torch way."""
    u, base = seeded_inputs(arm, *(torch.as_tensor(v)[None] for v in (x, z, seed)))
    with torch.no_grad():
        return (base + model(u)[0])[0].numpy()


# ---------------------------------------------------------------- the compiled stages
def test_the_compiled_network_answer_equals_the_torch_model_in_float64(arm, ik, stream):
    seeds, x, z = _rows(arm, 20, 4)
    for i in range(20):
        q, info = stream(x[i], z[i], seed=seeds[i], refine=False)
        assert np.abs(q - _torch_answer(ik.model, arm, seeds[i], x[i], z[i])).max() <= 1e-12
        assert info.iterations == 0 and info.backend == "numba"
        F = arm.extended_residual(*(torch.as_tensor(v)[None] for v in (q, seeds[i], x[i], z[i])))
        assert info.residual == pytest.approx(float(torch.linalg.vector_norm(F)), rel=1e-9)


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "silu"])
def test_every_activation_of_the_mlp_runs_compiled_as_the_torch_model(arm, activation):
    model = _random_mlp(arm, activation)
    stream = SeededStream(NetworkIK(model, arm, home=HOME, domain=DOMAIN))
    assert stream.backend == "numba"
    seeds, x, z = _rows(arm, 5, 5)
    for i in range(5):
        q, _ = stream(x[i], z[i], seed=seeds[i], refine=False)
        assert np.abs(q - _torch_answer(model, arm, seeds[i], x[i], z[i])).max() <= 1e-12


def test_an_anchored_network_runs_compiled_as_the_torch_model(arm):
    import inspect

    if "anchor" not in inspect.signature(StaticMLP).parameters:
        pytest.skip("StaticMLP has no anchor here")
    from mnn_torch.nn.seeded import anchored_inputs

    model = _random_mlp(arm, "silu", anchor=anchored_inputs(arm.n))
    stream = SeededStream(NetworkIK(model, arm, home=HOME, domain=DOMAIN))
    seeds, x, z = _rows(arm, 5, 6)
    for i in range(5):
        q, _ = stream(x[i], z[i], seed=seeds[i], refine=False)
        assert np.abs(q - _torch_answer(model, arm, seeds[i], x[i], z[i])).max() <= 1e-12
    # at the seed's own pose (z = 0) an anchored answer is the seed
    pose = arm.fk(torch.as_tensor(seeds[0])[None])[0].numpy()
    q, _ = stream(pose, seed=seeds[0], refine=False)
    assert np.abs(q - seeds[0]).max() <= 1e-12


def test_the_scratch_the_newton_kernel_is_handed_has_its_own_scratch_shapes(stream):
    from mnn_torch.solve import _kernel, _stream_kernel

    F, I = stream._scratch()[:2]
    S = _stream_kernel.views(F, I, *stream._tick.dims)[0]
    n, m = stream._tick.dims[:2]
    assert [a.shape for a in S] == [a.shape for a in _kernel._scratch(n, m)]
    assert [a.dtype for a in S] == [a.dtype for a in _kernel._scratch(n, m)]


# ---------------------------------------------------------------- the refined answer
def test_the_refined_answer_is_solve_extendeds_from_the_same_start_and_solves_f(arm, stream):
    seeds, x, z = _rows(arm, 20, 7)
    for i in range(20):
        start, _ = stream(x[i], z[i], seed=seeds[i], refine=False)
        q, info = stream(x[i], z[i], seed=seeds[i])
        ref = solve_extended(arm, *(torch.as_tensor(v)[None] for v in (x[i], start)), q0=torch.as_tensor(seeds[i])[None],
                             z=torch.as_tensor(z[i])[None], backend="torch")
        assert bool(ref.converged[0]) and info.converged
        assert np.abs(q - ref.q[0].numpy()).max() <= 1e-9
        F = arm.extended_residual(*(torch.as_tensor(v)[None] for v in (q, seeds[i], x[i], z[i])))
        assert float(torch.linalg.vector_norm(F)) <= 1e-10
        assert info.residual <= 1e-10 and info.within_limits and 0 < info.iterations <= 100


def test_the_torch_path_gives_the_compiled_calls_answer(arm, ik, stream):
    slow = SeededStream(ik, backend="torch")
    assert slow.backend == "torch"
    seeds, x, z = _rows(arm, 5, 8)
    for i in range(5):
        q, info = stream(x[i], z[i], seed=seeds[i])
        q_t, info_t = slow(x[i], z[i], seed=seeds[i])
        assert info.converged and info_t.converged and info_t.backend == "torch"
        assert np.abs(q - q_t).max() <= 1e-9
        u, base = slow.coding(x[i], z[i], seed=seeds[i])
        assert np.abs(u - stream.coding(x[i], z[i], seed=seeds[i])[0]).max() <= 1e-12


def test_without_numba_the_stream_runs_the_torch_path(arm, ik, stream, monkeypatch):
    from mnn_torch.solve import fast

    monkeypatch.setattr(fast, "available", lambda: False)
    fallback = SeededStream(ik)
    assert fallback.backend == "torch"
    with pytest.raises(ValueError, match="backend='numba': numba is not installed"):
        SeededStream(ik, backend="numba")
    seeds, x, z = _rows(arm, 2, 9)
    q, info = fallback(x[0], z[0], seed=seeds[0])
    assert info.converged and np.abs(q - stream(x[0], z[0], seed=seeds[0])[0]).max() <= 1e-9


def test_a_row_the_compiled_loop_hands_back_is_refined_by_the_torch_loop_from_the_same_start(arm, stream, monkeypatch):
    from mnn_torch.solve import _stream_kernel as sk

    seeds, x, z = _rows(arm, 1, 10)
    want, _ = stream(x[0], z[0], seed=seeds[0])
    start, _ = stream(x[0], z[0], seed=seeds[0], refine=False)
    row = sk.stream_row

    def handed_back(*args):
        row(*args)
        args[8][sk.INFO_STATUS] = sk.SLOW_REFINE  # (as where J_F at an iterate needs the exact formula)

    monkeypatch.setattr(sk, "stream_row", handed_back)
    q, info = stream(x[0], z[0], seed=seeds[0])
    assert info.backend == "torch" and info.converged
    assert np.abs(q - want).max() <= 1e-9
    ref = solve_extended(arm, *(torch.as_tensor(v)[None] for v in (x[0], start)), q0=torch.as_tensor(seeds[0])[None],
                         z=torch.as_tensor(z[0])[None], backend="torch")
    assert np.array_equal(q, ref.q[0].numpy())


# ---------------------------------------------------------------- failures said
def test_a_call_whose_null_space_needs_the_exact_formula_is_answered_by_the_torch_path(arm, stream, monkeypatch):
    from mnn_torch.solve import _stream_kernel as sk

    seeds, x, z = _rows(arm, 1, 15)
    want, _ = stream(x[0], z[0], seed=seeds[0])
    row = sk.stream_row

    def singular(*args):
        row(*args)
        args[8][sk.INFO_STATUS] = sk.SLOW  # (as where rank J < m exactly at the seed)

    monkeypatch.setattr(sk, "stream_row", singular)
    q, info = stream(x[0], z[0], seed=seeds[0])
    assert info.backend == "torch" and info.converged and np.abs(q - want).max() <= 1e-9
    u, base = stream.coding(x[0], z[0], seed=seeds[0])
    u_t, _ = seeded_inputs(arm, *(torch.as_tensor(v)[None] for v in (x[0], z[0], seeds[0])))
    assert np.array_equal(u, u_t[0].numpy())


def test_a_target_out_of_reach_is_reported_not_converged(arm, stream):
    seeds, x, z = _rows(arm, 1, 11)
    far = x[0].copy()
    far[:3] += np.array([2.0, 0.0, 0.0])  # 2 m beyond: the Panda reaches about 0.9 m
    q, info = stream(far, z[0], seed=seeds[0])
    assert not info.converged and info.residual > 1e-3
    assert np.isfinite(q).all() and info.within_limits
    F = arm.extended_residual(*(torch.as_tensor(v)[None] for v in (q, seeds[0], far, z[0])))
    assert float(torch.linalg.vector_norm(F)) == pytest.approx(info.residual, rel=1e-9)


def test_a_non_finite_input_a_wrong_shape_or_a_seed_outside_the_limits_is_a_value_error(arm, stream):
    seeds, x, z = _rows(arm, 1, 12)
    s, t, c = seeds[0], x[0], z[0]
    for name, (a, b, c_) in (("x", (np.where(np.arange(t.size) == 2, np.nan, t), s, c)),
                             ("seed", (t, np.where(np.arange(s.size) == 0, np.inf, s), c)),
                             ("z", (t, s, np.full(arm.r, np.nan)))):
        with pytest.raises(ValueError, match=f"{name} is not finite"):
            stream(a, c_, seed=b)
        with pytest.raises(ValueError, match=f"{name} is not finite"):
            stream(a, c_, seed=b, refine=False)
    with pytest.raises(ValueError, match=r"x must be a 1-D array of 9 values, got shape \(1, 9\)"):
        stream(t[None], c, seed=s)
    with pytest.raises(ValueError, match="seed must be a 1-D array of 7 values"):
        stream(t, c, seed=s[:6])
    outside = s.copy()
    outside[3] = 0.5  # the Panda's joint 4 range is [-3.07, -0.07]
    with pytest.raises(ValueError, match="seed is outside the joint limits: joint 3"):
        stream(t, c, seed=outside)


def test_the_torch_paths_refuse_what_the_compiled_call_refuses(arm, ik):
    slow = SeededStream(ik, backend="torch")
    seeds, x, z = _rows(arm, 1, 12)
    with pytest.raises(ValueError, match="x is not finite"):
        slow(np.full(arm.x_dim, np.nan), z[0], seed=seeds[0])
    with pytest.raises(ValueError, match="z is not finite"):
        slow.coding(x[0], np.full(arm.r, np.inf), seed=seeds[0])
    outside = seeds[0].copy()
    outside[3] = 0.5
    with pytest.raises(ValueError, match="seed is outside the joint limits: joint 3"):
        slow(x[0], z[0], seed=outside, refine=False)


def test_a_read_only_or_strided_input_runs_the_compiled_call_already_there(arm, stream):
    from mnn_torch.solve import _stream_kernel as sk

    seeds, x, z = _rows(arm, 1, 14)
    want, _ = stream(x[0], z[0], seed=seeds[0])
    compiled = len(sk.stream_row.signatures)
    frozen = x[0].copy()
    frozen.flags.writeable = False
    strided = np.repeat(seeds[0], 2)[::2]
    q, info = stream(frozen, list(z[0]), seed=strided)
    assert np.array_equal(q, want) and info.converged
    assert len(sk.stream_row.signatures) == compiled


def test_a_network_that_is_not_seeded_is_refused(arm, ik):
    with pytest.raises(ValueError, match="seeded network"):
        SeededStream(NetworkIK(ik.model, arm, home=HOME, domain=None))
    with pytest.raises(ValueError, match="seeded network"):
        SeededStream(ik.model)
    with pytest.raises(ValueError, match="backend must be one of"):
        SeededStream(ik, backend="cuda")


def test_a_call_returns_a_fresh_q_and_leaves_its_inputs_as_they_were(arm, stream):
    seeds, x, z = _rows(arm, 1, 13)
    seed, target = seeds[0].copy(), x[0].copy()
    q1, info1 = stream(target, seed=seed)
    q2, info2 = stream(target, seed=q1)  # the seed following the answer, as in a control loop
    assert np.array_equal(seed, seeds[0]) and np.array_equal(target, x[0])
    assert q1 is not q2 and isinstance(info2, StreamInfo)
    assert info1.converged and info2.converged


# ---------------------------------------------------------------- the latency measurement
def test_stream_latency_reports_ordered_percentiles_and_restores_the_thread_counts(ik):
    import numba

    threads = (torch.get_num_threads(), numba.get_num_threads())
    out = stream_latency(ik, calls=40, warmup=3)
    assert (torch.get_num_threads(), numba.get_num_threads()) == threads
    assert out["backend"] == "numba" and out["calls"] == 40 and out["threads"] == 1
    assert 0 < out["p50_us"] <= out["p99_us"] <= out["max_us"]
    assert out["converged"] == 1.0 and out["iterations_mean"] >= 1
    assert 1.0 < out["step_mm"] < 6.0
    assert math.isfinite(out["load_average"])
