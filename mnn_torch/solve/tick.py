"""One control tick, compiled: the seeded coding, a packed StaticMLP and the Newton refinement
for ONE target in one numba call (:mod:`mnn_torch.solve._stream_kernel`), for callers outside
this package (:class:`mnn_torch.runtime.stream.SeededStream`).

A :class:`Tick` packs a network for an arm once (:func:`mnn_torch.solve.route.pack_network`:
the chain, solve_extended's default options, the weights in float64) and runs the kernel's
``stream_row`` on the caller's working memory (:meth:`Tick.scratch`, one per thread);
:meth:`Tick.coding` and :meth:`Tick.start` read the coding (u, base) and a refinement's start
back from it. The stages, statuses and ``info`` layout below are the kernel's values, written
here so that reading them imports no numba; building a Tick (which imports the kernel, and
numba) checks that they agree.
"""

from __future__ import annotations

import numpy as np

from . import route

__all__ = ["Tick", "CODING", "NETWORK", "REFINE", "OK", "NONFINITE", "SEED_OUTSIDE", "SLOW", "SLOW_REFINE",
           "INFO_RESIDUAL", "INFO_ITERATIONS", "INFO_CONVERGED", "INFO_WITHIN", "INFO_AT_LIMIT", "INFO_STATUS", "INFO_SIZE"]

#: What a call runs (its ``stage``): the coding only; also the network's answer q = base + network(u)
#: (its residual in info); also that answer refined by Newton to tol.
CODING, NETWORK, REFINE = 0, 1, 2

#: A call's status (``info[INFO_STATUS]``): done; a non-finite input; the seed outside the joint
#: limits; the null space at the seed or at the network's answer needs the torch path's exact
#: formula (rank J < m exactly); so does J_F at an iterate of the refinement (its start left in
#: the scratch: :meth:`Tick.start`). A status other than OK leaves q meaningless.
OK, NONFINITE, SEED_OUTSIDE, SLOW, SLOW_REFINE = range(5)

#: info (INFO_SIZE,) float64: the residual norm |F(q; seed) - (x, z)|, the Newton iterations,
#: whether q converged (residual <= tol inside the limits), is inside the limits, touches a
#: limit (each 1.0 or 0.0), and the status.
INFO_RESIDUAL, INFO_ITERATIONS, INFO_CONVERGED, INFO_WITHIN, INFO_AT_LIMIT, INFO_STATUS = range(6)
INFO_SIZE = 6

_SHARED = ("CODING", "NETWORK", "REFINE", "OK", "NONFINITE", "SEED_OUTSIDE", "SLOW", "SLOW_REFINE", "INFO_RESIDUAL",
           "INFO_ITERATIONS", "INFO_CONVERGED", "INFO_WITHIN", "INFO_AT_LIMIT", "INFO_STATUS", "INFO_SIZE")


class Tick:
    """The compiled one-target call of a seeded StaticMLP on a URDF chain (where
    :func:`mnn_torch.solve.route.why_unsupported` says None; numba installed).

    ``tick(x, seed, z, F, I, q, info, stage)`` writes the answer for x (x_dim,), z (r,) from the
    posture seed (n,) into q (n,) and info (:data:`INFO_SIZE`,): x, seed, z, q, info float64,
    F and I :meth:`scratch`'s, every one writable (numba types a read-only array apart, so would
    compile the call again). The call allocates nothing, so one Tick serves several threads,
    each with its own scratch.
    """

    def __init__(self, model, arm) -> None:
        from . import _stream_kernel as sk  # (imports numba: only where a compiled call is built)

        differ = [name for name in _SHARED if globals()[name] != getattr(sk, name)]
        if differ:
            raise RuntimeError(f"mnn_torch.solve.tick's constants differ from the stream kernel's: {', '.join(differ)}")
        #: the packed network and chain (float64) and sizes (int64): what every call reads
        self.P, self.L = route.pack_network(model, arm)
        #: (n, m, x_dim, widest): the scratch's layout
        self.dims = (arm.n, arm.m, arm.x_dim, int(self.L[sk.H_WIDEST]))
        self._sk = sk  # (its functions looked up at each call, as the module holds them)

    def scratch(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(F, I, q, info): fresh working memory of one thread's calls, and its q (n,) and info."""
        F, I = self._sk.scratch(*self.dims)
        return F, I, np.zeros(self.dims[0]), np.zeros(INFO_SIZE)

    def __call__(self, x: np.ndarray, seed: np.ndarray, z: np.ndarray, F: np.ndarray, I: np.ndarray, q: np.ndarray,
                 info: np.ndarray, stage: int) -> None:
        """One call of the kernel at ``stage`` (:data:`CODING`, :data:`NETWORK` or :data:`REFINE`)."""
        self._sk.stream_row(x, seed, z, self.P, self.L, F, I, q, info, stage)

    def coding(self, F: np.ndarray, I: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u (5 n,), base (n,)): the last call's seeded coding, views of its scratch F, I."""
        u, base = self._sk.views(F, I, *self.dims)[11:13]
        return u, base

    def start(self, F: np.ndarray, I: np.ndarray) -> np.ndarray:
        """(n,): where the last call's refinement started (the clamped network answer), a view of F."""
        return self._sk.views(F, I, *self.dims)[13]
