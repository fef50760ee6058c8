"""mnn-torch: Memory Neural Network inverse kinematics for redundant arms
(B. Daachi et al., ICAR 2003), in PyTorch.

The Python API in three lines::

    import mnn_torch
    solver = mnn_torch.load("runs/paper/best.ckpt")      # network + arm + home + domain
    out = solver.solve([[1.0, 1.5]], refine=True)        # NetworkIKResult: q, position_error, status, in_domain

A pose task's target is the 9-value code of :func:`pose`:
``solver.solve(mnn_torch.pose([0.4, 0.1, 0.5], rpy=[3.14, 0, 0]), seed=q, refine=True)``.

``solver.step(x, state=state)`` (a seeded network: ``solver.step(x, seed=q)``) is the streaming
call of a control loop; ``solver.export(path, fmt)`` writes ONNX, TorchScript or a
numpy step with its metadata. See :mod:`mnn_torch.runtime.network_ik`.
"""

from __future__ import annotations

__all__ = ["__version__", "load", "pose"]


def _version() -> str:
    """The installed package's version; from pyproject.toml in a source tree that is not installed."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("mnn-torch")
    except PackageNotFoundError:
        import re
        from pathlib import Path

        pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
        try:
            m = re.search(r'^version\s*=\s*"([^"]+)"', pyproject.read_text(), re.M)
        except OSError:
            m = None
        return m.group(1) if m else "0+unknown"


__version__ = _version()


def load(ckpt, device: str = "cpu", dtype=None):
    """A :class:`mnn_torch.runtime.network_ik.NetworkIK` from a training checkpoint (see :func:`mnn_torch.runtime.network_ik.load_network_ik`)."""
    from .runtime.network_ik import load_network_ik

    return load_network_ik(ckpt, device=device, dtype=dtype)


def pose(position, rotation=None, *, quaternion=None, rpy=None):
    """The 9-value pose code of a pose-task target (:func:`mnn_torch.kinematics.rotations.pose`):
    position (..., 3) and one of ``rotation`` (..., 3, 3), ``quaternion`` (w, x, y, z) or ``rpy``."""
    from .kinematics.rotations import pose as _pose

    return _pose(position, rotation, quaternion=quaternion, rpy=rpy)
