"""The one place a config's arm becomes a :class:`~mnn_torch.kinematics.base.Kinematics`:
a :class:`~mnn_torch.kinematics.planar.PlanarArm` (the paper's arm, link lengths) or
a :class:`~mnn_torch.kinematics.chain.SerialChain` (a URDF arm, paper.md section 5).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from .base import Kinematics
from .planar import PlanarArm
from .chain import SerialChain
from .urdf import resolve_urdf

__all__ = ["make_arm", "same_arm"]

_ARM_CACHE: dict = {}


def make_arm(arm_cfg) -> Kinematics:
    """The arm of an ``ArmConfig`` (every consumer builds it here): a
    :class:`PlanarArm` from ``lengths``, else a
    :class:`mnn_torch.kinematics.chain.SerialChain` from ``urdf`` (parsed once per
    file content and options, then reused)."""
    if getattr(arm_cfg, "urdf", None) is None:
        return PlanarArm.from_config(arm_cfg)
    path = Path(resolve_urdf(arm_cfg.urdf))
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    weights = None if arm_cfg.weights is None else tuple(arm_cfg.weights)
    primary = None if arm_cfg.primary_joints is None else tuple(arm_cfg.primary_joints)
    crit = getattr(arm_cfg, "criterion", None)
    crit = None if crit is None else ((crit,) if isinstance(crit, str) else tuple(crit))
    cw = getattr(arm_cfg, "criterion_weights", None)
    cw = None if cw is None else tuple(cw)
    key = (str(path), digest, arm_cfg.tip_link, arm_cfg.base_link, arm_cfg.task or "position", weights, primary, crit, cw)
    if key not in _ARM_CACHE:
        _ARM_CACHE[key] = SerialChain(
            str(path),
            arm_cfg.tip_link,
            base_link=arm_cfg.base_link,
            task=arm_cfg.task or "position",
            weights=None if weights is None else list(weights),
            primary_joints=None if primary is None else list(primary),
            criterion=None if crit is None else list(crit),
            criterion_weights=None if cw is None else list(cw),
        )
    return _ARM_CACHE[key]


def same_arm(a, b) -> bool:
    """Whether two ``to_dict()`` arm records describe the same arm. A URDF
    arm is its file's content (``urdf_sha256``) and options, not where the
    file lies: a set or checkpoint made in another checkout or install of the
    package (another absolute ``package://`` path) is the same arm."""
    if not isinstance(a, dict) or not isinstance(b, dict):
        return False
    return {k: v for k, v in a.items() if k != "urdf"} == {k: v for k, v in b.items() if k != "urdf"}

