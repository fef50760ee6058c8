"""Arms: the Kinematics interface, the paper's planar arm and URDF serial chains
(paper sections 1-2; paper.md section 5 for spatial arms).

    base.py       the Kinematics interface every consumer uses, SINGULAR_RCOND
    planar.py     PlanarArm, the paper's n-link planar arm (eqs. 2, 4-7)
    rotations.py  the pose code, rotation angle, quaternions, so3_log
    urdf.py       reading a URDF into a ChainModel, the shipped Panda
    chain.py      SerialChain: the extended model of any URDF chain (FK, J, N, F)
    criteria.py   the redundancy criteria phi, their gradients and Hessians
    staged.py     the staged F and J_F the Newton solver evaluates
    primary.py    the primary joints of Baillieul's basis, tie-safe ranking
    capsule_fit.py  bounding capsules of collision meshes
    arms.py       make_arm: the one place a config's arm becomes a Kinematics
"""

from .arms import make_arm, same_arm
from .base import SINGULAR_RCOND, Kinematics
from .chain import SerialChain
from .primary import choose_primary_joints, rank_by_keys, rcond_summary
from .planar import PlanarArm
from .rotations import code_rotation, pose_code, quat_to_rotation, rotation_angle, rotation_from_code, rotation_to_quat, so3_log
from .urdf import PANDA_HOME, ChainModel, URDFError, panda_urdf_path, parse_urdf

__all__ = [
    "SINGULAR_RCOND", "Kinematics", "PlanarArm", "SerialChain", "ChainModel", "URDFError", "PANDA_HOME",
    "make_arm", "same_arm", "parse_urdf", "panda_urdf_path", "choose_primary_joints", "rank_by_keys", "rcond_summary",
    "pose_code", "code_rotation", "rotation_angle", "quat_to_rotation", "rotation_to_quat", "rotation_from_code", "so3_log",
]
