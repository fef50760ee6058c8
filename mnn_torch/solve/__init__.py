"""Numerical inverse kinematics on the extended model F = (f, g) (paper section 2, eq. 2):

    newton.py   solve_extended / solve_sequences, the damped Newton solver, nearest_reachable
    pose.py     the pose alone near a start (joints pinned on their limits), the kind of a stationary point of phi
    rates.py    the resolved-rate laws of eq. (1) (pseudo-inverse) and damped least squares
    fast.py     the compiled (numba) per-row Newton loop for URDF chains, when numba imports
    _kernel.py  that loop's kernel (private to this package; imports numba)
    tick.py     the compiled one-target call of a seeded network (one control tick), its stages and statuses

Numerics only: the solvers that run a trained network (mnn_torch.runtime) build on these and
are never imported here.
"""

from .fast import BACKENDS
from .newton import Q0_MODES, NewtonResult, PathSolution, limit_flags, nearest_reachable, solve_extended, solve_sequences
from .rates import dls_rate, pinv_rate

__all__ = ["BACKENDS", "Q0_MODES", "NewtonResult", "PathSolution", "limit_flags", "nearest_reachable", "solve_extended",
           "solve_sequences", "dls_rate", "pinv_rate"]
