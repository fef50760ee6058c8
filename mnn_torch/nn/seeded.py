"""The input coding of a seeded network: the answer q to a target (x, z) near a seed posture.

A seeded network is trained with phi measured from the seed (q0 = seed, the
paper's "minimum joint displacement between two successive points"), so its
target map is a plain function of (seed, x, z). What it is given and what it
answers (both built here, so the trainer, the evaluation and the solver read
the same coding):

    u = (seed, dq, sin(seed), cos(seed), r)      (5 n values)
    q = seed + dq + network(u)

r = F(seed; seed) - (x, z) is the extended residual at the seed (the task
error (p_s - p_d, log(R_d^T R_s)), then -z: g(seed; seed) = 0), and
dq = -J_F^T (J_F J_F^T + LAMBDA^2 I)^-1 r is the damped Newton step from the
seed, scaled down to at most MAX_STEP rad (near a singular seed the undamped
step is unbounded). The network learns what that first-order step leaves
out (the curvature of the constrained solution), a small and smooth
correction, instead of the whole answer over the joint range: on the Panda
pose task with targets within 0.1 m and 20 degrees of the seed, the step alone
is off by a few millimetres, the network's correction brings the median under
a tenth of that (docs/decisions.md, "Seeded solving, the whole workspace").

The raw seed angles give the network the joint-limit position, sin/cos the
kinematics (periodic in each angle).

The network is anchored (:class:`~mnn_torch.nn.model.StaticMLP`'s ``anchor``,
the inputs of :func:`anchored_inputs`): its output is |(dq, r)| (net(u) -
net(u0)), u0 = u with dq and r set to 0. It vanishes to second order in the
step, as the correction it learns does (the first-order step's own error is
second order): for the seed's own pose (z = 0) the answer is the seed, as the
optimum measured from it is, and for a target a fraction of a millimetre
away it is the first-order step, accurate to a few micrometres. A plain
network carries an error of its own there (about 0.9 mm on the Panda for a
network trained on targets within 0.1 m), which a control loop, querying
targets a fraction of a millimetre from the measured posture every tick,
would track instead of the path; and without the factor |(dq, r)| the
network's relative error (several percent of a small step) still moved the
tracked path by half a millimetre at 0.5 m/s.
"""

from __future__ import annotations

import torch

__all__ = ["LAMBDA", "MAX_STEP", "seeded_width", "anchored_inputs", "seeded_inputs", "is_seeded", "coded_dataset"]

#: Damping of the first-order step (units of J_F's rows: metres, radians, z).
LAMBDA = 1e-2
#: Largest joint move of the first-order step (rad, inf-norm).
MAX_STEP = 1.0


def seeded_width(n: int) -> int:
    """Inputs of a seeded network for an n-joint arm (5 n)."""
    return 5 * n


def anchored_inputs(n: int) -> list[int]:
    """The coding's entries that vanish at the seed's own pose: dq (n .. 2n - 1) and r (4n .. 5n - 1)."""
    return list(range(n, 2 * n)) + list(range(4 * n, 5 * n))


@torch.no_grad()
def seeded_inputs(arm, x: torch.Tensor, z: torch.Tensor, seed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(u (B, 5 n), base (B, n)) for targets x (B, x_dim) and z (B, r) and seeds (B, n), float64.

    The network's answer is ``base + network(u)``; base = seed + dq (module docstring)."""
    seed, x, z = seed.to(torch.float64), x.to(torch.float64), z.to(torch.float64)
    r, J = arm.extended_residual_and_jacobian(seed, seed, x, z)
    n = J.shape[-1]
    eye = torch.eye(n, dtype=J.dtype, device=J.device)
    A = J @ J.transpose(-1, -2) + LAMBDA**2 * eye
    dq = -(J.transpose(-1, -2) @ torch.linalg.solve(A, r.unsqueeze(-1))).squeeze(-1)
    dq = torch.where(torch.isfinite(dq), dq, torch.zeros_like(dq))
    big = dq.abs().amax(-1, keepdim=True)
    dq = dq * torch.clamp(MAX_STEP / torch.clamp(big, min=1e-300), max=1.0)
    r = torch.where(torch.isfinite(r), r, torch.zeros_like(r))
    u = torch.cat([seed, dq, torch.sin(seed), torch.cos(seed), r], -1)
    return u, seed + dq


def is_seeded(region: dict | None) -> bool:
    """Whether a dataset's recorded ``region`` (or a config's, as a dict) is the seeded one."""
    return isinstance(region, dict) and region.get("kind") == "seeded"


def coded_dataset(arm, ds):
    """A seeded dataset as its network sees it: inputs the coding u, targets q* - base
    (the rest, q0 = the seed, unchanged). ``ds``: a :class:`mnn_torch.data.Dataset` with
    inputs (x, z), targets q*, q0 the seeds."""
    import dataclasses

    xz = torch.as_tensor(ds.inputs, dtype=torch.float64)
    u, base = seeded_inputs(arm, xz[:, : arm.x_dim], xz[:, arm.x_dim :], torch.as_tensor(ds.q0, dtype=torch.float64))
    return dataclasses.replace(ds, inputs=u.numpy(), targets=ds.targets - base.numpy())
