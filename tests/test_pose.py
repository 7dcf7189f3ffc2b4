import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from demogen_gym.exceptions import InvalidPoseError
from demogen_gym.geometry.pose import (
    canonical_quat,
    invert,
    make_action,
    matrix_to_pose,
    matrix_to_quat,
    pose_to_matrix,
    quat_angle,
    quat_conjugate,
    quat_multiply,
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

    from demogen_gym.geometry.pose import quat_slerp

    r = Rotation.random(2, random_state=3)
    q = r.as_quat(scalar_first=True)
    alphas = np.linspace(0, 1, 9)
    ours = quat_slerp(q[0], -q[1], alphas)  # the sign of q1 must not matter
    expected = Slerp([0, 1], r)(alphas).as_quat(scalar_first=True)
    np.testing.assert_allclose(quat_angle(ours, expected), 0, atol=1e-6)
    np.testing.assert_allclose(quat_angle(ours[[0, -1]], q), 0, atol=1e-7)


# --- quaternion group axioms (the generator's hot path composes with these) ---------------

unit_quats = (
    st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: np.asarray(v) / np.linalg.norm(v))
)


def same_rotation(a, b, atol=1e-9):
    """q and -q are one rotation (the double cover)."""
    return np.allclose(a, b, atol=atol) or np.allclose(a, -b, atol=atol)


@settings(max_examples=200, deadline=None)
@given(unit_quats, unit_quats, unit_quats)
def test_quat_multiply_is_associative_and_matches_matrix_products(a, b, c):
    np.testing.assert_allclose(quat_multiply(quat_multiply(a, b), c), quat_multiply(a, quat_multiply(b, c)), atol=1e-12)
    # R(a ⊗ b) = R(a) R(b): the Hamilton product composes rotations in the order of matrices.
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)
    # And agrees with scipy (scalar-last there).
    ref = (Rotation.from_quat(a[[1, 2, 3, 0]]) * Rotation.from_quat(b[[1, 2, 3, 0]])).as_quat()[[3, 0, 1, 2]]
    assert same_rotation(quat_multiply(a, b), ref)


@settings(max_examples=200, deadline=None)
@given(unit_quats)
def test_quat_identity_inverse_and_double_cover(q):
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(quat_multiply(identity, q), q, atol=1e-15)
    np.testing.assert_allclose(quat_multiply(q, identity), q, atol=1e-15)
    # The conjugate of a unit quaternion is its inverse, on both sides.
    assert same_rotation(quat_multiply(q, quat_conjugate(q)), identity, atol=1e-12)
    assert same_rotation(quat_multiply(quat_conjugate(q), q), identity, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(quat_conjugate(q)), quat_to_matrix(q).T, atol=1e-12)
    # q and -q are the same rotation; canonical_quat picks one of the two.
    np.testing.assert_allclose(quat_to_matrix(-q), quat_to_matrix(q), atol=1e-12)
    np.testing.assert_allclose(canonical_quat(-q), canonical_quat(q), atol=1e-15)


def test_quat_multiply_broadcasts_over_batches():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = rng.normal(size=(5, 4))
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    batched = quat_multiply(a, b)
    for i in range(5):
        np.testing.assert_allclose(batched[i], quat_multiply(a[i], b[i]), atol=1e-15)
    np.testing.assert_allclose(quat_multiply(a, b[0]), np.stack([quat_multiply(x, b[0]) for x in a]), atol=1e-15)
