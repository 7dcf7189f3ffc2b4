"""Pinhole camera geometry: look-at placement, intrinsics, extrinsics, back-projection.

Pure numpy; the simulators (``demogen_gym.envs``) and the real-robot driver feed depth
images and call these. Extrinsics use the OpenCV camera axes (x right, y down, z forward),
which is what real RGB-D drivers report; MuJoCo's cameras look along -z with y up, and
:func:`mujoco_to_opencv` converts between the two.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.geometry.pose import matrix_to_quat

__all__ = [
    "MAX_DEPTH",
    "CameraSpec",
    "look_at_matrix",
    "intrinsics_from_fovy",
    "mujoco_to_opencv",
    "backproject",
    "project",
]

_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])

MAX_DEPTH = 10.0
"""Depth (m) that means "no surface" in every backend's depth image (far plane, holes)."""


@dataclass(frozen=True)
class CameraSpec:
    """Where a simulated camera sits and what it renders.

    Attributes:
        position: camera centre in the world frame (m).
        lookat: point the optical axis passes through (m).
        fovy: vertical field of view (degrees).
        width: image width (pixels).
        height: image height (pixels).
        up: world direction that appears upward in the image.
    """

    # Front-right, above the table: sees the whole workspace and the gripper from the
    # side the arm does not cover.
    position: tuple[float, float, float] = (0.35, 1.2, 0.65)
    lookat: tuple[float, float, float] = (0.0, 0.62, 0.05)
    fovy: float = 58.0
    width: int = 128
    height: int = 128
    up: tuple[float, float, float] = field(default=(0.0, 0.0, 1.0))

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera width/height must be positive, got {self.width}x{self.height}")
        if not 1.0 <= self.fovy <= 170.0:
            raise ValueError(f"camera fovy must be in [1, 170] degrees, got {self.fovy}")
        if np.linalg.norm(np.subtract(self.lookat, self.position)) < 1e-6:
            raise ValueError("camera lookat must differ from its position")

    @property
    def rotation_mujoco(self) -> NDArray[np.float64]:
        """World-from-camera rotation in MuJoCo's camera axes (looks along -z)."""
        return look_at_matrix(self.position, self.lookat, self.up)

    @property
    def quat_mujoco(self) -> NDArray[np.float64]:
        """MuJoCo ``cam_quat`` (w, x, y, z) for a camera attached to the world body."""
        return matrix_to_quat(self.rotation_mujoco)

    @property
    def intrinsics(self) -> NDArray[np.float64]:
        """3x3 pinhole matrix K for this resolution and field of view."""
        return intrinsics_from_fovy(self.fovy, self.width, self.height)

    @property
    def extrinsics(self) -> NDArray[np.float64]:
        """4x4 world-from-camera transform in OpenCV camera axes."""
        return mujoco_to_opencv(self.rotation_mujoco, self.position)


def look_at_matrix(position: ArrayLike, lookat: ArrayLike, up: ArrayLike = (0, 0, 1)) -> NDArray[np.float64]:
    """World-from-camera rotation of a MuJoCo camera at ``position`` aimed at ``lookat``.

    Columns are the camera's x (right), y (up) and z (backward) axes in the world frame.
    """
    forward = np.asarray(lookat, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("camera up vector is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, forward)
    return np.stack([right, cam_up, -forward], axis=1)


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> NDArray[np.float64]:
    """Pinhole K with square pixels, as MuJoCo renders (``fovy`` is vertical)."""
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def mujoco_to_opencv(rotation_mj: ArrayLike, position: ArrayLike) -> NDArray[np.float64]:
    """4x4 world-from-camera transform in OpenCV axes from a MuJoCo camera's frame."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(rotation_mj, float).reshape(3, 3) @ _MJ_TO_CV
    T[:3, 3] = np.asarray(position, float)
    return T


def backproject(depth: ArrayLike, K: ArrayLike, extrinsics: ArrayLike) -> NDArray[np.float32]:
    """World-frame points ``(H*W, 3)`` of a metric depth image, one per pixel, row-major.

    Args:
        depth: ``(H, W)`` depth along the optical axis (m); row 0 is the image top.
        K: 3x3 pinhole intrinsics.
        extrinsics: 4x4 world-from-camera transform, OpenCV axes.
    """
    depth = np.asarray(depth, dtype=np.float32)
    K = np.asarray(K, dtype=np.float32)
    T = np.asarray(extrinsics, dtype=np.float32)
    h, w = depth.shape
    # Pixel centres sit at half-integers; the grid is cached per resolution.
    u, v = _pixel_grid(h, w)
    z = depth.reshape(-1)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    cam = np.stack([x, y, z], axis=1)
    return cam @ T[:3, :3].T + T[:3, 3]


def project(points: ArrayLike, K: ArrayLike, extrinsics: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixel coordinates ``(M, 2)`` (u, v) and depths ``(M,)`` of world points."""
    points = np.asarray(points, dtype=np.float64)
    T = np.asarray(extrinsics, dtype=np.float64)
    cam = (points - T[:3, 3]) @ T[:3, :3]
    z = cam[:, 2]
    uv = (cam[:, :2] / np.where(np.abs(z) < 1e-12, 1e-12, z)[:, None]) @ np.asarray(K)[:2, :2].T + np.asarray(K)[:2, 2]
    return uv, z


_GRIDS: dict[tuple[int, int], tuple[NDArray[np.float32], NDArray[np.float32]]] = {}


def _pixel_grid(h: int, w: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    if (h, w) not in _GRIDS:
        v, u = np.mgrid[0:h, 0:w].astype(np.float32) + 0.5
        _GRIDS[(h, w)] = (u.reshape(-1), v.reshape(-1))
    return _GRIDS[(h, w)]
