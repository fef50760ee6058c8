"""The paper's literal reading made learnable: q0 = the previous configuration, the previous
posture an input of the network (model.seed_input, configs/paper-seeded.yaml).

Checked against independent computations: Newton on F(q; q0) = (x, z) for the targets, the
arm's forward kinematics, and a loop of single steps for the path fed back.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from conftest import ROOT, debug_config, train_run
from mnn_torch.config import ConfigError, load_config
from mnn_torch.data.build import build_datasets
from mnn_torch.export import ExportError
from mnn_torch.runtime.network_ik import load_network_ik
from mnn_torch.paper.evaluate import evaluate_checkpoint, seeded_path_ik
from mnn_torch.solve.newton import solve_extended

pytestmark = pytest.mark.usefixtures("mnn_cache")

OVERRIDES = ("model.kind=mlp", "model.seed_input=true", "data.q0_mode=previous", "model.hidden=[12]",
             "train.max_iter=300", "train.dtype=float64", "data.train_points=200", "data.test_points=60")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return train_run(tmp_path_factory, "paper-seeded", debug_config(*OVERRIDES)) / "best.ckpt"


def test_the_preset_loads_and_a_seed_input_needs_a_static_network():
    cfg = load_config(ROOT / "configs" / "paper-seeded.yaml")
    assert cfg.model.seed_input and cfg.model.kind == "mlp" and cfg.model.hidden == [15] and cfg.data.q0_mode == "previous"
    with pytest.raises(ConfigError, match="model.seed_input"):
        debug_config("model.seed_input=true")  # the debug preset's network is the memory MNN


def test_answers_from_the_seed_are_refined_to_the_optimum_measured_from_it(run):
    ik = load_network_ik(run)
    assert ik.coding.takes_seed and not ik.seeded
    rng = np.random.default_rng(5)
    home = ik.home
    seeds = home + torch.as_tensor(rng.uniform(-0.3, 0.3, size=(20, 3)))
    x = ik.arm.fk(seeds) + torch.as_tensor(rng.uniform(-0.08, 0.08, size=(20, 2)))
    out = ik.solve(x.numpy(), seed=seeds.numpy(), refine=True)
    assert torch.equal(out.q0, seeds)
    ref = solve_extended(ik.arm, x, seeds, q0=seeds)  # Newton from the seed, phi measured from it
    ok = ref.converged & out.reachable
    assert int(ok.sum()) >= 15
    assert torch.allclose(out.q[ok], ref.q[ok], atol=1e-8)
    F = ik.arm.extended_residual(out.q[ok], seeds[ok], x[ok], torch.zeros(int(ok.sum()), 1, dtype=torch.float64))
    assert float(F.abs().max()) < 1e-9
    # the network alone: step(x, seed) is the unrefined answer, and it is near the optimum
    q_net, state = ik.step(x.numpy(), seed=seeds.numpy())
    assert state == () and torch.allclose(q_net, ik.solve(x.numpy(), seed=seeds.numpy()).q, atol=1e-12)
    assert float((ik.arm.fk(q_net) - x).norm(dim=-1).median()) < 0.02


def test_the_path_feeds_back_the_previous_answer(run):
    ik = load_network_ik(run)
    x = torch.stack([torch.linspace(0.6, 1.6, 8), torch.linspace(1.6, 0.6, 8)], -1).double()
    q = seeded_path_ik(ik.model, ik.arm, ik.home)(x)
    seed = ik.home
    for k in range(len(x)):
        step, _ = ik.step(x[k].numpy(), seed=seed.numpy())
        assert torch.allclose(q[k], step[0], atol=1e-12), k
        seed = step[0]


def test_eval_reports_table_1_and_the_line_with_the_previous_posture_fed_back(run):
    rep = evaluate_checkpoint(run, plots=False, control=False)
    for key in ("sse", "sset", "sset_outside"):
        assert math.isfinite(rep[key]) and rep[key] >= 0, key
    line = rep["tracking"]["line"]["neural"]
    assert line["samples"] == 12 and math.isfinite(line["max_error_m"])
    # the SSE is the paper's J over the training set (1/2 the squared joint errors over n_out),
    # recomputed here from the network's answers to the dataset's own seeds
    ik = load_network_ik(run)
    train_ds = build_datasets(ik.cfg)[0]
    q = ik.step(train_ds.inputs[:, :2], z=train_ds.inputs[:, 2:], seed=train_ds.q0)[0].numpy()
    assert rep["sse"] == pytest.approx(0.5 * float(((q - train_ds.targets) ** 2).sum()) / 3, rel=1e-9)


def test_an_export_of_a_planar_network_that_takes_the_seed_is_refused(run, tmp_path):
    ik = load_network_ik(run)
    with pytest.raises(ExportError, match="takes the seed"):
        ik.export(tmp_path / "step.npz")
    assert not (tmp_path / "step.npz").exists()
