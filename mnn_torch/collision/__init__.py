"""Collision checking: an arm's collision bodies from its URDF, scenes of obstacles, and the
signed clearance of postures (exact sphere, capsule and box distances, compiled).

    scene.py    Scene, Obstacle: the YAML scene of obstacles in the base frame
    model.py    CollisionModel: the bodies, the pairs checked and the clearance of postures
    _kernel.py  the numba distance kernels
"""

from .model import Body, CollisionError, CollisionModel
from .scene import Obstacle, Scene, SceneError, load_scene, scene_from_dict

__all__ = ["Body", "CollisionError", "CollisionModel", "Obstacle", "Scene", "SceneError", "load_scene", "scene_from_dict"]
