import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demogen_gym.exceptions import InvalidPoseError
from demogen_gym.pose import (
    canonical_quat,
    invert,
    make_action,
    matrix_to_pose,
    matrix_to_quat,
    pose_to_matrix,
    quat_angle,
    quat_to_matrix,
    quat_to_yaw,
    yaw_quat,
)

rng = np.random.default_rng(0)


def random_poses(n):
    q = Rotation.random(n, random_state=1).as_quat(scalar_first=True)
    return np.concatenate([rng.uniform(-1, 1, (n, 3)), q], axis=1)


def test_quat_matrix_matches_scipy_scalar_first():
    q = Rotation.random(20, random_state=2).as_quat(scalar_first=True)
    expected = Rotation.from_quat(q, scalar_first=True).as_matrix()
    np.testing.assert_allclose(quat_to_matrix(q), expected, atol=1e-12)
    back = matrix_to_quat(expected)
    assert np.all(back[:, 0] >= 0)
    np.testing.assert_allclose(quat_angle(back, q), 0, atol=1e-6)


def test_pose_matrix_round_trip_and_composition():
    p = random_poses(10)
    T = pose_to_matrix(p)
    np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)), T, atol=1e-12)
    a, b = T[0], T[1]
    ra = Rotation.from_quat(p[0, 3:], scalar_first=True)
    rb = Rotation.from_quat(p[1, 3:], scalar_first=True)
    ab = a @ b
    np.testing.assert_allclose(ab[:3, :3], (ra * rb).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(ab[:3, 3], ra.apply(p[1, :3]) + p[0, :3], atol=1e-12)


def test_invert_is_the_inverse():
    T = pose_to_matrix(random_poses(5))
    np.testing.assert_allclose(invert(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(invert(T), np.linalg.inv(T), atol=1e-12)


def test_yaw_helpers():
    yaws = np.array([-2.0, -0.3, 0.0, 0.7, 3.0])
    q = yaw_quat(yaws)
    np.testing.assert_allclose(quat_to_yaw(q), yaws, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(q, scalar_first=True).as_euler("xyz")[:, 2], yaws, atol=1e-12)


def test_canonical_quat_picks_positive_w():
    q = np.array([-0.5, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(canonical_quat(q), -q)


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], [1, 0, 0], [np.nan, 0, 0, 1]])
def test_bad_quaternions_raise(bad):
    with pytest.raises(InvalidPoseError):
        quat_to_matrix(bad)


def test_make_action_layout():
    a = make_action([0.1, 0.2, 0.3], [2, 0, 0, 0], 1.0)
    assert a.dtype == np.float32 and a.shape == (8,)
    np.testing.assert_allclose(a, [0.1, 0.2, 0.3, 1, 0, 0, 0, 1], atol=1e-7)


def test_bad_pose_shapes_raise():
    with pytest.raises(InvalidPoseError, match="last axis of 7"):
        pose_to_matrix(np.zeros(6))
    with pytest.raises(InvalidPoseError, match="4x4"):
        matrix_to_pose(np.eye(3))


def test_quat_slerp_matches_scipy():
    from scipy.spatial.transform import Slerp

    from demogen_gym.pose import quat_slerp

    r = Rotation.random(2, random_state=3)
    q = r.as_quat(scalar_first=True)
    alphas = np.linspace(0, 1, 9)
    ours = quat_slerp(q[0], -q[1], alphas)  # the sign of q1 must not matter
    expected = Slerp([0, 1], r)(alphas).as_quat(scalar_first=True)
    np.testing.assert_allclose(quat_angle(ours, expected), 0, atol=1e-6)
    np.testing.assert_allclose(quat_angle(ours[[0, -1]], q), 0, atol=1e-7)
