"""Tests for mnn_torch.runtime.network_ik (network IK queries, Newton refinement) and `mnn solve`.

A tiny network is trained once per module on a small paper-region set (cache
in a temporary folder). Every solution is re-checked with the arm's extended
model F = (f, g) (eq. 2), independently of the solver's own residual.
"""

import json
import math

import numpy as np
import pytest
import torch
from torch import nn
from typer.testing import CliRunner

from mnn_cli.main import app, main
from mnn_torch.config import config_from_dict
from mnn_torch.data.regions import Sector
from mnn_torch.data.build import build_datasets
from mnn_torch.kinematics.planar import PlanarArm
from mnn_torch.nn.model import MNN, StaticMLP
from mnn_torch.runtime.network_ik import NetworkIK, load_network_ik
from mnn_torch.runtime.query import query, static_map
from mnn_torch.solve.newton import solve_extended
from mnn_torch.train.trainer import train

import reference_numpy as ref

F64 = torch.float64
FIELDS = ("q", "q0", "residual", "reachable", "iterations", "nearest", "fallback")


def tiny_config():
    return config_from_dict(
        {
            "name": "tiny",
            "data": {"train_points": 120, "test_points": 40, "sequence_length": 10},
            # d = 1, the paper's equation (the config default is 0): the
            # steady-state checks below are written for it
            "model": {"hidden": [8], "memory_delay": 1},
            "train": {"direction": "lbfgs", "max_iter": 40, "checkpoint_every": 40},
        }
    )


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("solve")
    cfg = tiny_config()
    train_ds, test_ds, _ = build_datasets(cfg, cache_dir=root / "cache")
    train(cfg, train_ds, test_ds, root / "run", make_plot=False)
    ckpt = root / "run" / "best.ckpt"
    return {"ckpt": ckpt, "solver": load_network_ik(ckpt), "cfg": cfg, "root": root}


def region_targets(cfg, count, seed=0):
    return torch.as_tensor(Sector.from_config(cfg).sample(np.random.default_rng(seed), count), dtype=F64)


def extended_residual(arm, out, x, z):
    return torch.linalg.vector_norm(arm.extended(out.q, out.q0) - torch.cat([x, z], -1), dim=-1)


# ---------------------------------------------------------------- static map
def test_steady_map_equals_the_network_after_a_long_held_input():
    torch.manual_seed(0)
    model = MNN(3, [7, 5], 3).double()
    u = torch.randn(6, 3, dtype=F64)
    m_max = max(float(s.memory.coefficient.detach().max()) for s in model.stages)
    T = int(math.ceil(math.log(1e-14) / math.log(m_max))) + 50
    with torch.no_grad():
        held, _ = model(u[:, None, :].expand(-1, T, -1))
    torch.testing.assert_close(static_map(model, u, "steady"), held[:, -1], rtol=0, atol=1e-10)


def test_first_step_map_is_one_step_from_zero_state_and_blind_to_the_input_with_delay_1():
    torch.manual_seed(1)
    model = MNN(3, [6], 3, memory_delay=1).double()
    u = torch.randn(5, 3, dtype=F64)
    with torch.no_grad():
        y, _ = model(u[:, None, :])
    first = static_map(model, u, "first_step")
    torch.testing.assert_close(first, y[:, 0], rtol=0, atol=0)
    # the reason the default is the steady state: delay 1 + W^0 = 0 sees no input at k = 0
    torch.testing.assert_close(first, first[:1].expand_as(first), rtol=0, atol=0)
    steady = static_map(model, u, "steady")
    assert (steady - steady[:1]).abs().max() > 1e-3


def test_static_mlp_map_is_its_forward():
    torch.manual_seed(2)
    model = StaticMLP(3, [5], 3).double()
    u = torch.randn(4, 3, dtype=F64)
    torch.testing.assert_close(static_map(model, u), model(u)[0], rtol=0, atol=0)


# ------------------------------------------------------------------- solve
def test_refined_solutions_satisfy_the_extended_model_for_region_targets(trained):
    solver, cfg = trained["solver"], trained["cfg"]
    x = region_targets(cfg, 200)
    z = torch.zeros(200, 1, dtype=F64)
    z[100:] = 0.05
    out = solver.solve(x, z, refine=True)
    assert bool(out.reachable.all())
    assert float(extended_residual(solver.arm, out, x, z).max()) <= 1e-9
    assert float(out.residual.max()) <= 1e-9
    assert bool((out.iterations > 0).any())
    torch.testing.assert_close(out.q0, solver.home.expand(200, -1))


def test_network_answer_without_refine_reports_its_true_residual(trained):
    solver, cfg = trained["solver"], trained["cfg"]
    x = region_targets(cfg, 50, seed=1)
    out = solver.solve(x)
    z = torch.zeros(50, 1, dtype=F64)
    torch.testing.assert_close(out.residual, extended_residual(solver.arm, out, x, z), rtol=0, atol=1e-14)
    # the answer, computed independently with a numpy step loop: static mode
    # "auto" is the held-input steady state for a d = 1, W^0 = 0 net (run
    # until every memory has forgotten its zero start, M^T < 1e-15) and the
    # first step from the zero state otherwise (d = 0, the default)
    params = ref.mnn_params(solver.model)
    delay = solver.model.memory_delay
    u = torch.cat([x, z], -1).numpy()
    if delay == 1 and not solver.model.direct_input:
        m_max = max(float(s["M"].max()) for s in params["stages"])
        T = int(math.ceil(math.log(1e-15) / math.log(m_max))) + 20
    else:
        T = 1
    want = ref.mnn_forward(np.broadcast_to(u, (T, *u.shape)), params, delay=delay)[-1]
    tol = 1e-10 if solver.model.in_mean.dtype == F64 else 1e-4
    np.testing.assert_allclose(out.q.numpy(), want, rtol=0, atol=tol)
    assert bool(out.reachable.all()) and int(out.iterations.abs().sum()) == 0
    assert float(out.residual.min()) > 1e-9  # an untuned network is not exact


class Oracle(nn.Module):
    """Stands in for a network: returns fixed joint angles (B, n) for a batch of length-1 sequences."""

    def __init__(self, q):
        super().__init__()
        self.register_buffer("q", q)

    def forward(self, u, state=None):
        assert u.shape[:2] == (self.q.shape[0], 1)
        return self.q[:, None, :], ()


def test_refinement_keeps_the_branch_of_the_network_answer():
    arm = PlanarArm([2.0, 1.0, 0.5])
    home = torch.tensor([0.3, 1.2, 0.8], dtype=F64)
    x = torch.tensor([[1.8, 1.2], [1.0, 2.0], [2.2, 0.4]], dtype=F64)
    up = solve_extended(arm, x, home, q0=home)
    down = solve_extended(arm, x, torch.tensor([1.2, -1.2, -0.8], dtype=F64), q0=home)
    assert bool(up.converged.all()) and bool(down.converged.all())
    assert float((up.q - down.q).abs().amax(-1).min()) > 0.5  # two distinct solutions
    noise = 0.05 * torch.tensor([[1.0, -1.0, 0.5], [-0.5, 1.0, 1.0], [1.0, 0.5, -1.0]], dtype=F64)
    for branch in (up.q, down.q):
        out = query(Oracle(branch + noise), arm, x, q0=home, refine=True, static="first_step")
        assert bool(out.reachable.all()) and not bool(out.fallback.any())
        torch.testing.assert_close(out.q, branch, rtol=0, atol=1e-7)


def test_refinement_falls_back_to_a_cold_start_from_a_singular_network_answer():
    arm = PlanarArm([2.0, 1.0, 0.5])
    home = torch.tensor([0.3, 1.2, 0.8], dtype=F64)
    x = torch.tensor([[1.0, 0.9]], dtype=F64)
    folded = torch.tensor([[0.7, math.pi, -math.pi]], dtype=F64)  # N = 0: Newton stalls here
    stuck = query(Oracle(folded), arm, x, q0=home, refine=True, static="first_step", fallback=False)
    assert not bool(stuck.reachable[0])
    out = query(Oracle(folded), arm, x, q0=home, refine=True, static="first_step")
    assert bool(out.reachable[0]) and bool(out.fallback[0])
    assert float(extended_residual(arm, out, x, torch.zeros(1, 1, dtype=F64))[0]) <= 1e-9


def test_a_nan_warm_residual_never_beats_a_finite_cold_one(monkeypatch):
    """Where the warm Newton start has a NaN residual (a basis undefined at the
    network's q) and the cold retry does not converge but ends finite, the cold
    answer is kept: NaN ranks last, as inf does."""
    import mnn_torch.runtime.query as nik

    arm = PlanarArm([2.0, 1.0, 0.5])
    home = torch.tensor([0.3, 1.2, 0.8], dtype=F64)
    x = torch.tensor([[1.0, 0.9], [1.8, 1.2]], dtype=F64)
    real, calls = nik.solve_extended, []

    def fake(*args, **kw):
        sol = real(*args, **kw)
        calls.append(sol)
        if len(calls) == 1:  # the warm solve: row 0 NaN
            sol.residual[0], sol.converged[0] = math.nan, False
        elif len(calls) == 2:  # the cold retry of row 0: finite, not converged
            sol.residual[0], sol.converged[0] = 1e-3, False
        return sol

    monkeypatch.setattr(nik, "solve_extended", fake)
    out = query(Oracle(home.expand(2, 3) + 0.01), arm, x, q0=home, refine=True, static="first_step")
    assert len(calls) >= 2
    assert bool(out.fallback[0]) and not bool(out.fallback[1])
    torch.testing.assert_close(out.q[0], calls[1].q[0], rtol=0, atol=0)


@pytest.mark.parametrize("refine", [False, True])
def test_out_of_reach_targets_are_flagged_with_finite_q_and_nearest_on_the_annulus(trained, refine):
    solver = trained["solver"]
    r_min, r_max = solver.arm.reach()
    x = torch.tensor([[5.0, 1.0], [0.1, -0.2], [0.0, 0.0], [-3.6, 0.0], [1.5, 1.5]], dtype=F64)
    out = solver.solve(x, refine=refine)
    assert out.reachable.tolist() == [False, False, False, False, True]
    assert bool(torch.isfinite(out.q).all()) and bool(torch.isfinite(out.residual).all())
    radius = torch.linalg.vector_norm(out.nearest, dim=-1)
    torch.testing.assert_close(radius[:4], torch.tensor([r_max, r_min, r_min, r_max], dtype=F64))
    torch.testing.assert_close(out.nearest[4], x[4])
    # the reported residual is against the requested target, so it is at least the miss distance
    miss = torch.linalg.vector_norm(x[:4] - out.nearest[:4], dim=-1)
    assert bool((out.residual[:4] >= miss - 1e-9).all())
    if refine:  # the arm is placed as close as it gets: at the nearest point
        torch.testing.assert_close(solver.arm.fk(out.q[:4]), out.nearest[:4], rtol=0, atol=1e-6)


@pytest.mark.parametrize("refine", [False, True])
def test_chunked_and_unchunked_solves_agree_exactly(trained, refine):
    solver, cfg = trained["solver"], trained["cfg"]
    x = torch.cat([region_targets(cfg, 61, seed=3), torch.tensor([[4.0, 0.0], [0.2, 0.1]], dtype=F64)])
    whole = solver.solve(x, refine=refine)
    for chunk in (1, 7, 64):
        part = solver.solve(x, refine=refine, chunk=chunk)
        for name in FIELDS:
            assert torch.equal(getattr(part, name), getattr(whole, name)), (chunk, name)


def test_solve_rejects_bad_shapes_and_non_finite_targets(trained):
    solver = trained["solver"]
    with pytest.raises(ValueError, match="x must have shape"):
        solver.solve(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="z must have shape"):
        solver.solve(torch.ones(3, 2), z=torch.zeros(3, 2))
    with pytest.raises(ValueError, match="x row 1 is not finite"):
        solver.solve([[1.0, 1.0], [float("nan"), 1.0]])
    with pytest.raises(ValueError, match="chunk"):
        solver.solve(torch.ones(2, 2), chunk=0)


def test_solver_reference_posture_is_the_checkpoint_home(trained):
    solver = trained["solver"]
    home = solver.info["dataset"]["train"]["home"]
    assert solver.home.tolist() == home
    other = torch.tensor([0.1, 0.9, 0.4], dtype=F64)
    out = solver.solve(torch.tensor([[1.5, 1.5]], dtype=F64), q0=other, refine=True)
    torch.testing.assert_close(out.q0[0], other)
    g = solver.arm.constraint(out.q, other[None])
    assert float(g.abs().max()) <= 1e-9


def test_solver_wraps_a_model_without_a_checkpoint():
    torch.manual_seed(3)
    arm = PlanarArm([2.0, 1.0, 0.5])
    s = NetworkIK(MNN(3, [4], 3).double(), arm)
    out = s(torch.tensor([[1.5, 1.0]], dtype=F64), refine=True)
    assert bool(out.reachable[0]) and float(out.residual[0]) <= 1e-9


# --------------------------------------------------------------------- CLI
runner = CliRunner()


def test_cli_solve_single_target_prints_the_result_fields_as_json(trained):
    res = runner.invoke(app, ["solve", str(trained["ckpt"]), "--x", "1.5", "1.2", "--refine", "--json"])
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert {"q", "q0", "residual", "reachable", "iterations", "nearest"} <= set(rep)
    assert rep["reachable"] is True and rep["residual"] <= 1e-9 and rep["iterations"] >= 1
    arm = trained["solver"].arm
    F = arm.extended(torch.tensor(rep["q"], dtype=F64), torch.tensor(rep["q0"], dtype=F64))
    assert float(torch.linalg.vector_norm(F - torch.tensor([1.5, 1.2, 0.0], dtype=F64))) <= 1e-9


def test_cli_solve_unreachable_target_prints_json_and_exits_1_with_one_error_line(trained):
    res = runner.invoke(app, ["solve", str(trained["ckpt"]), "--x", "4", "1", "--json"])
    assert res.exit_code == 1
    rep = json.loads(res.stdout)
    assert rep["reachable"] is False and all(math.isfinite(v) for v in rep["q"])
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: target (4, 1) is unreachable")


def test_cli_solve_csv_input_round_trips_to_npz(trained, tmp_path):
    solver, cfg = trained["solver"], trained["cfg"]
    x = region_targets(cfg, 20, seed=4).numpy()
    z = np.linspace(-0.05, 0.05, 20)[:, None]
    rows = np.concatenate([x, z], 1)
    rows[3] = [4.0, 0.5, 0.0]  # one unreachable row does not fail a batch
    src = tmp_path / "targets.csv"
    np.savetxt(src, rows, delimiter=",", header="x1,x2,z", comments="")
    dst = tmp_path / "out.npz"
    res = runner.invoke(app, ["solve", str(trained["ckpt"]), "--input", str(src), "--output", str(dst), "--refine", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["unreachable"] == 1
    with np.load(dst) as f:
        got = {k: f[k] for k in f.files}
    want = solver.solve(rows[:, :2], rows[:, 2:], refine=True).to_numpy()
    for name in ("q", "q0", "residual", "reachable", "iterations"):
        np.testing.assert_array_equal(got[name], want[name])
    assert got["q"].shape == (20, 3) and got["reachable"].sum() == 19


def test_cli_solve_npy_input_with_two_columns_uses_z_zero(trained, tmp_path):
    x = region_targets(trained["cfg"], 5, seed=5).numpy()
    src = tmp_path / "t.npy"
    np.save(src, x)
    dst = tmp_path / "o.npz"
    res = runner.invoke(app, ["solve", str(trained["ckpt"]), "--input", str(src), "--output", str(dst)])
    assert res.exit_code == 0, res.output
    with np.load(dst) as f:
        np.testing.assert_array_equal(f["q"], trained["solver"].solve(x).to_numpy()["q"])
        np.testing.assert_array_equal(f["z"], np.zeros((5, 1)))


@pytest.mark.parametrize(
    "case, content, message",
    [
        ("missing", None, "input file not found"),
        ("columns", "1.0,1.0,0.0,2.0\n", "columns"),
        ("nan", "1.0,1.0\nnan,1.0\n", "row 1 is not finite"),
        ("text", "a,b\nc,d\n", "cannot read targets"),
    ],
)
def test_cli_solve_bad_input_file_fails_with_one_stderr_line(trained, tmp_path, case, content, message):
    src = tmp_path / f"{case}.csv"
    if content is not None:
        src.write_text(content)
    res = runner.invoke(app, ["solve", str(trained["ckpt"]), "--input", str(src), "--output", str(tmp_path / "o.npz")])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert not (tmp_path / "o.npz").exists()


def test_cli_solve_non_numeric_x_is_a_one_line_usage_error(trained, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["solve", str(trained["ckpt"]), "--x", "abc", "1"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--x" in err[0]


def test_cli_solve_wrong_number_of_z_values_is_a_usage_error(trained):
    res = runner.invoke(app, ["solve", str(trained["ckpt"]), "--x", "1", "1", "--z", "0.1", "--z", "0.2"])
    assert res.exit_code == 2 and "--z" in res.stderr


def test_auto_static_mode_uses_first_step_only_when_the_first_step_sees_the_input():
    from mnn_torch.nn.model import MNN
    from mnn_torch.runtime.query import resolve_static_mode

    torch.manual_seed(0)
    u = torch.randn(7, 3, dtype=torch.float64)
    blind = MNN(3, [5], 3, memory_delay=1, direct_input=False).double()
    seeing = MNN(3, [5], 3, memory_delay=0, direct_input=False).double()
    direct = MNN(3, [5], 3, memory_delay=1, direct_input=True).double()
    assert resolve_static_mode(blind, "auto") == "steady"
    assert resolve_static_mode(seeing, "auto") == "first_step"
    assert resolve_static_mode(direct, "auto") == "first_step"
    # the blind network's first step ignores the input: auto must not pick it
    first = static_map(blind, u, "first_step")
    assert torch.allclose(first, first[:1].expand_as(first))
    assert torch.equal(static_map(blind, u), static_map(blind, u, "steady"))
    assert torch.equal(static_map(seeing, u), static_map(seeing, u, "first_step"))
    assert not torch.allclose(static_map(seeing, u, "steady"), static_map(seeing, u, "first_step"))


@pytest.mark.parametrize("delay,direct", [(0, False), (1, True), (1, False), (0, True)])
def test_closed_form_first_step_equals_a_length_one_sequence(delay, direct):
    from mnn_torch.nn.model import MNN

    torch.manual_seed(1)
    model = MNN(3, [6, 4], 3, memory_delay=delay, direct_input=direct).double()
    u = torch.randn(9, 3, dtype=torch.float64)
    seq, _ = model(u[:, None, :])
    torch.testing.assert_close(static_map(model, u, "first_step"), seq[:, 0], rtol=0, atol=1e-12)
