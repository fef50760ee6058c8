"""mnn_torch.pose (kinematics.rotations.pose, rpy_matrix): the pose code from a matrix, a
quaternion (w, x, y, z) or URDF roll-pitch-yaw equals scipy's rotation of the same input, the
code goes back to the same rotation, and a bad input is one ValueError."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import mnn_torch
from mnn_torch.kinematics.rotations import code_rotation, rpy_matrix


def _code(p, R):
    return np.concatenate([p, R[:, 0], R[:, 1]])


def test_each_orientation_form_gives_scipys_rotation():
    rng = np.random.default_rng(0)
    rot = Rotation.random(6, random_state=1)
    p = rng.normal(size=(6, 3))
    R = rot.as_matrix()
    want = np.stack([_code(p[i], R[i]) for i in range(6)])
    xyzw = rot.as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1)
    # URDF rpy: R = Rz(y) Ry(p) Rx(r), scipy's extrinsic "xyz" angles
    rpy = rot.as_euler("xyz")
    for got in (mnn_torch.pose(p, R), mnn_torch.pose(p, quaternion=3.0 * wxyz), mnn_torch.pose(p, rpy=rpy)):
        assert got.shape == (6, 9) and got.dtype == torch.float64
        np.testing.assert_allclose(got.numpy(), want, atol=1e-12)
        np.testing.assert_allclose(code_rotation(got).numpy(), R, atol=1e-12)
    for i in range(6):
        np.testing.assert_allclose(np.array(rpy_matrix(*rpy[i])), R[i], atol=1e-12)


def test_one_position_without_orientation_is_the_identity_and_broadcasts():
    got = mnn_torch.pose([0.4, 0.1, 0.5])
    assert got.tolist() == [0.4, 0.1, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    many = mnn_torch.pose([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]], rpy=[0.0, 0.0, np.pi / 2])
    assert many.shape == (2, 9)
    np.testing.assert_allclose(many[:, 3:6].numpy(), [[0.0, 1.0, 0.0]] * 2, atol=1e-15)


@pytest.mark.parametrize("kwargs, message", [
    (dict(position=[0.0, 0.0]), "3 values"),
    (dict(position=[0.0, 0.0, 0.0], rpy=[0.0, 0.0]), "rpy must have shape"),
    (dict(position=[0.0, 0.0, 0.0], quaternion=[1.0, 0, 0, 0], rpy=[0.0, 0.0, 0.0]), "one orientation form"),
    (dict(position=[0.0, float("nan"), 0.0]), "not finite"),
])
def test_a_bad_pose_is_one_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        mnn_torch.pose(**kwargs)
