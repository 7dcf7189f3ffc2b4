"""The one pose and action convention of demogen-gym, and its conversions.

Convention (shared by every backend, observation and action):

* Frames are right-handed, world frame = the simulator's world frame, metres.
* Quaternions are unit, scalar first: ``(w, x, y, z)``. ``q`` and ``-q`` are the same
  rotation; :func:`canonical_quat` picks ``w >= 0`` so that stored data are unique.
* A pose is a 7-vector ``(x, y, z, qw, qx, qy, qz)`` or a 4x4 homogeneous matrix
  ``T = [[R, p], [0, 1]]`` mapping points from the body frame to the world frame.
* ``agent_pos`` and the action share one 8-vector layout: EE position (3), EE quaternion
  (4), gripper (1). In ``agent_pos`` the gripper entry is the opening in ``[0, 1]``
  (1 = open); in an action it is the command in ``[-1, 1]`` (+1 = close).

Example:
    >>> import numpy as np
    >>> T = pose_to_matrix(np.array([0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]))
    >>> matrix_to_pose(T).round(3).tolist()
    [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import InvalidPoseError

__all__ = [
    "TOP_DOWN_QUAT",
    "POS",
    "QUAT",
    "GRIPPER",
    "POSE",
    "ACTION_DIM",
    "AGENT_POS_DIM",
    "AGENT_POS_LOW",
    "AGENT_POS_HIGH",
    "POSE_DIM",
    "normalize_quat",
    "canonical_quat",
    "mean_quat",
    "quat_to_matrix",
    "matrix_to_quat",
    "pose_to_matrix",
    "matrix_to_pose",
    "invert",
    "yaw_quat",
    "quat_to_yaw",
    "quat_angle",
    "make_action",
    "check_action",
    "quat_multiply",
    "quat_conjugate",
    "quat_slerp",
]

TOP_DOWN_QUAT = (float(np.sqrt(0.5)), 0.0, float(np.sqrt(0.5)), 0.0)
"""EE pointing straight down (MetaWorld's fixed Sawyer mocap orientation); every backend's
EE frame is defined so that this quaternion means the same gripper attitude."""

POS = slice(0, 3)
"""Position entries of a pose, ``agent_pos`` or action."""
QUAT = slice(3, 7)
"""Quaternion entries (w, x, y, z)."""
POSE = slice(0, 7)
"""Pose entries of ``agent_pos`` or an action."""
GRIPPER = 7
"""Index of the gripper entry of ``agent_pos`` or an action."""
POSE_DIM = 7
ACTION_DIM = 8
AGENT_POS_DIM = 8
# ``agent_pos`` bounds shared by every backend: EE positions within 2 m of the world
# origin, unit-quaternion entries in [-1, 1], gripper opening in [0, 1].
AGENT_POS_LOW = np.array([-2.0, -2.0, -2.0, -1.0, -1.0, -1.0, -1.0, 0.0], dtype=np.float32)
AGENT_POS_HIGH = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 1.0], dtype=np.float32)


def _as_quats(q: ArrayLike) -> NDArray[np.float64]:
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise InvalidPoseError(f"quaternion must have a last axis of 4 (w, x, y, z), got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InvalidPoseError(f"quaternion has non-finite entries: {q.tolist()}")
    return q


def normalize_quat(q: ArrayLike) -> NDArray[np.float64]:
    """Scale quaternion(s) ``(..., 4)`` to unit norm.

    Raises:
        InvalidPoseError: if a quaternion has (near) zero norm or non-finite entries.
    """
    q = _as_quats(q)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise InvalidPoseError(f"quaternion has zero norm: {q.tolist()}")
    return q / norm


def canonical_quat(q: ArrayLike) -> NDArray[np.float64]:
    """The unique representative of ``±q``: ``w > 0``, or for ``w = 0`` the first nonzero of x, y, z > 0."""
    q = normalize_quat(q)
    # The sign of the first nonzero component (w first): a half-turn (w = 0) has two
    # representatives with w = 0, and only this tie-break makes the choice unique.
    first = np.argmax(q != 0, axis=-1)[..., None]
    return np.where(np.take_along_axis(q, first, axis=-1) < 0, -q, q)


def mean_quat(q: ArrayLike) -> NDArray[np.float64]:
    """The mean rotation ``(4,)`` of w,x,y,z quaternions ``(M, 4)`` (scipy's chordal L2 mean), canonical.

    Sign-invariant: ``q`` and ``-q`` count as the same rotation.
    """
    from scipy.spatial.transform import Rotation  # on first use: it is most of the package's start-up

    mean = Rotation.from_quat(_as_quats(q).reshape(-1, 4), scalar_first=True).mean()
    return canonical_quat(mean.as_quat(scalar_first=True))


def quat_to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix/matrices ``(..., 3, 3)`` of quaternion(s) ``(..., 4)`` w,x,y,z.

    The closed form, in numpy: it runs per generated frame, where scipy's per-call overhead
    (~20 µs) would be most of the cost. Tested against scipy's ``Rotation``.
    """
    w, x, y, z = np.moveaxis(normalize_quat(q), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_slerp(q0: ArrayLike, q1: ArrayLike, alphas: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternions ``(len(alphas), 4)`` on the shortest arc from ``q0`` to ``q1``.

    ``alpha = 0`` gives ``q0`` and ``alpha = 1`` gives ``q1`` (or ``-q1``, the same rotation).
    Tested against scipy's ``Slerp``.
    """
    q0, q1 = normalize_quat(q0), normalize_quat(q1)
    alphas = np.asarray(alphas, float)[:, None]
    dot = float(np.dot(q0, q1))
    if dot < 0.0:  # the shorter way round
        q1, dot = -q1, -dot
    if dot > 1.0 - 1e-12:
        out = q0 + alphas * (q1 - q0)
    else:
        theta = np.arccos(dot)
        out = (np.sin((1 - alphas) * theta) * q0 + np.sin(alphas * theta) * q1) / np.sin(theta)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def matrix_to_quat(m: ArrayLike) -> NDArray[np.float64]:
    """Canonical quaternion(s) w,x,y,z of rotation matrix/matrices ``(..., 3, 3)``."""
    m = np.asarray(m, dtype=np.float64)
    from scipy.spatial.transform import Rotation  # on first use (start-up)

    q = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(scalar_first=True)
    return canonical_quat(q.reshape(m.shape[:-2] + (4,)))


def pose_to_matrix(pose: ArrayLike) -> NDArray[np.float64]:
    """4x4 matrix/matrices of pose 7-vector(s) ``(..., 7)``."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape[-1:] != (POSE_DIM,):
        raise InvalidPoseError(f"pose must have a last axis of 7 (x, y, z, qw, qx, qy, qz), got shape {pose.shape}")
    out = np.zeros(pose.shape[:-1] + (4, 4))
    out[..., :3, :3] = quat_to_matrix(pose[..., QUAT])
    out[..., :3, 3] = pose[..., POS]
    out[..., 3, 3] = 1.0
    return out


def matrix_to_pose(T: ArrayLike) -> NDArray[np.float64]:
    """Pose 7-vector(s) (canonical quaternion) of 4x4 matrix/matrices."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise InvalidPoseError(f"homogeneous transform must be 4x4, got shape {T.shape}")
    return np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)


def invert(T: ArrayLike) -> NDArray[np.float64]:
    """Inverse of rigid transform(s) ``(..., 4, 4)`` without a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def yaw_quat(yaw: ArrayLike) -> NDArray[np.float64]:
    """Quaternion(s) w,x,y,z of a rotation by ``yaw`` radians about the world z axis."""
    yaw = np.asarray(yaw, dtype=np.float64)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def quat_to_yaw(q: ArrayLike) -> NDArray[np.float64]:
    """Heading (rotation of the body x axis about world z) of quaternion(s), radians."""
    R = quat_to_matrix(q)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def quat_angle(q1: ArrayLike, q2: ArrayLike) -> NDArray[np.float64]:
    """Geodesic angle in radians between rotations ``q1`` and ``q2`` (sign-invariant)."""
    q1, q2 = normalize_quat(q1), normalize_quat(q2)
    dot = np.clip(np.abs(np.sum(q1 * q2, axis=-1)), 0.0, 1.0)
    return 2.0 * np.arccos(dot)


def check_action(action: ArrayLike) -> NDArray[np.float64]:
    """An action as a float64 ``(8,)`` array, or a clear error: every env checks actions with this.

    Raises:
        InvalidPoseError: for another number of entries or non-finite ones.
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_DIM,):
        raise InvalidPoseError(
            f"action must have {ACTION_DIM} entries [x, y, z, qw, qx, qy, qz, gripper], got shape {np.shape(action)}"
        )
    if not np.all(np.isfinite(a)):
        raise InvalidPoseError(f"action has non-finite entries: {a.tolist()}")
    return a


def make_action(pos: ArrayLike, quat: ArrayLike, gripper: float) -> NDArray[np.float32]:
    """Pack an absolute EE-pose action ``(8,)`` float32 from its parts."""
    return np.concatenate([np.asarray(pos, dtype=np.float64), normalize_quat(quat), [float(gripper)]]).astype(
        np.float32
    )


def quat_multiply(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Hamilton product ``a ⊗ b`` of w,x,y,z quaternions (rotation ``b`` then ``a``), batched.

    Pure numpy: on a hot path (a quaternion per generated frame) scipy's per-call
    overhead dominates.
    """
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: ArrayLike) -> NDArray[np.float64]:
    """Conjugate (the inverse, for unit quaternions) of w,x,y,z quaternion(s)."""
    return np.asarray(q, float) * np.array([1.0, -1.0, -1.0, -1.0])
