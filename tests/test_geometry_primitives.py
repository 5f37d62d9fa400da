"""Rigid transforms and quaternion conversions against scipy's Rotation (an independent reference)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from semcli.pipeline.frame import CameraIntrinsics, RigidTransform
from semcli.session.messages import matrix_from_quaternion, quaternion_from_matrix


@pytest.mark.parametrize("seed", range(20))
def test_quaternion_matches_scipy(seed: int) -> None:
    rot = Rotation.random(random_state=seed)
    q = quaternion_from_matrix(rot.as_matrix())
    ref = rot.as_quat()  # x, y, z, w
    ref = -ref if ref[3] < 0 else ref
    np.testing.assert_allclose(q, ref, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quaternion(ref), rot.as_matrix(), atol=1e-12)


def test_quaternion_of_half_turns() -> None:
    """The branches where the trace is negative: 180° turns about each axis."""
    for axis in np.eye(3):
        r = Rotation.from_rotvec(np.pi * axis).as_matrix()
        np.testing.assert_allclose(matrix_from_quaternion(quaternion_from_matrix(r)), r, atol=1e-12)


def test_rigid_transform_compose_and_inverse() -> None:
    a = RigidTransform(Rotation.from_euler("xyz", [0.1, -0.4, 1.2]).as_matrix(), np.array([1.0, 2.0, 3.0]))
    b = RigidTransform(Rotation.from_euler("zyx", [-0.7, 0.2, 0.3]).as_matrix(), np.array([-0.5, 0.0, 0.25]))
    p = np.array([[0.3, -1.0, 2.0], [4.0, 0.5, -0.2]])
    np.testing.assert_allclose(a.compose(b).apply(p), a.apply(b.apply(p)), atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply(a.apply(p)), p, atol=1e-12)
    np.testing.assert_allclose(a.compose(b).matrix, a.matrix @ b.matrix, atol=1e-12)


def test_camera_matrix() -> None:
    k = CameraIntrinsics(848, 480, 430.5, 431.0, 424.2, 239.8)
    x = np.array([0.2, -0.1, 2.0])
    u, v, w = k.matrix @ x
    assert u / w == pytest.approx(430.5 * 0.1 + 424.2)
    assert v / w == pytest.approx(431.0 * -0.05 + 239.8)
