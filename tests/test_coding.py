"""The input codings (mnn_torch.nn.coding): the plain coding is (x, z) and the network's output;
the seeded coding is seeded_inputs and base + output; a non-finite answer row falls back to the
given posture and no other row changes; each preset's config names the coding its network is
trained with, and a training checkpoint's solver reads the same one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from mnn_torch.config import load_config
from mnn_torch.data.regions import uniform_postures
from mnn_torch.kinematics.arms import make_arm
from mnn_torch.nn.coding import PLAIN, SEEDED, coding_for
from mnn_torch.nn.seeded import LAMBDA, MAX_STEP

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def arm():
    return make_arm(load_config(ROOT / "configs" / "panda-workspace.yaml").arm)


def _rows(arm, k: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    s = torch.as_tensor(uniform_postures(arm, rng, k))
    q = torch.as_tensor(uniform_postures(arm, rng, k))
    return s, arm.fk(s + 0.05 * (q - s)), torch.zeros(k, arm.r, dtype=torch.float64)


def test_the_plain_coding_is_x_then_z_and_the_answer_is_the_output(arm):
    s, x, z = _rows(arm, 5)
    z = z + 0.25
    u, base = PLAIN.encode(arm, x, z, s)
    assert base is None and u.shape == (5, PLAIN.width(arm)) == (5, arm.x_dim + arm.r)
    assert torch.equal(u[:, : arm.x_dim], x) and torch.equal(u[:, arm.x_dim:], z)
    y = torch.randn(5, arm.n, dtype=torch.float32)
    assert torch.equal(PLAIN.decode(y, None), y.double())
    assert PLAIN.anchored(arm.n) is None and not PLAIN.takes_seed


def test_the_seeded_coding_is_the_damped_step_from_the_seed_recomputed_here(arm):
    s, x, z = _rows(arm, 6, seed=1)
    u, base = SEEDED.encode(arm, x, z, s)
    n = arm.n
    assert u.shape == (6, SEEDED.width(arm)) == (6, 5 * n)
    for i in range(6):  # the damped step of the module docstring, one row at a time in numpy
        r, J = (t.numpy() for t in arm.extended_residual_and_jacobian(s[i:i + 1], s[i:i + 1], x[i:i + 1], z[i:i + 1]))
        r, J = r[0], J[0]
        dq = -J.T @ np.linalg.solve(J @ J.T + LAMBDA**2 * np.eye(len(r)), r)
        dq *= min(1.0, MAX_STEP / np.abs(dq).max())
        want = np.concatenate([s[i].numpy(), dq, np.sin(s[i].numpy()), np.cos(s[i].numpy()), r])
        np.testing.assert_allclose(u[i].numpy(), want, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(base[i].numpy(), s[i].numpy() + dq, rtol=1e-12, atol=1e-12)
    y = torch.randn(6, n, dtype=torch.float32)
    assert torch.equal(SEEDED.decode(y, base), base + y.double())
    assert SEEDED.anchored(n) == list(range(n, 2 * n)) + list(range(4 * n, 5 * n))


@pytest.mark.parametrize("coding", [PLAIN, SEEDED], ids=lambda c: c.name)
def test_a_non_finite_answer_row_falls_back_and_no_other_row_changes(arm, coding):
    s, x, z = _rows(arm, 4, seed=2)
    _, base = coding.encode(arm, x, z, s)
    y = torch.randn(4, arm.n, dtype=torch.float64)
    y[1, 3], y[3, 0] = float("nan"), float("inf")
    q = coding.decode(y, base, fallback=s)
    plain = coding.decode(y, base)
    assert torch.equal(q[[1, 3]], s[[1, 3]])
    assert torch.equal(q[[0, 2]], plain[[0, 2]]) and torch.isfinite(q).all()


@pytest.mark.parametrize("preset, want", [("paper.yaml", PLAIN), ("panda-pose.yaml", PLAIN),
                                          ("panda-workspace.yaml", SEEDED), ("paper-seeded.yaml", SEEDED)])
def test_each_preset_names_the_coding_its_data_and_model_use(preset, want):
    cfg = load_config(ROOT / "configs" / preset)
    assert coding_for(cfg) is want
    # the seeded coding goes with a seeded region or model.seed_input, and only with those
    assert want.takes_seed == (cfg.data.region.kind == "seeded" or bool(cfg.model.seed_input))
