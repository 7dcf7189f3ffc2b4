"""Camera-aware synthesis: remove the points that the moved scene hides from the camera.

Segment-and-transform (the paper) moves each segment's points rigidly and keeps them all,
so a cube slid behind the gripper, or a gripper lowered in front of a moved drawer, shows
points that the real camera cannot see — the paper's own "visual mismatch" limitation.
Given the camera that recorded the source (intrinsics, extrinsics, resolution, all stored
with every dataset), this module decides per synthetic frame which points stay visible:

* **occlusion between segments** — a per-pixel depth test: every point is splatted into a
  depth buffer of the camera's own resolution (a ``(2r + 1)²`` pixel square, so that the
  sparse points of a sampled cloud still cover the surface between them); a point is hidden
  when a point of *another* segment lies in front of it at its pixel by more than
  ``depth_tolerance``;
* **self-occlusion** of a segment seen from a new direction — open3d's hidden point removal
  (Katz et al. 2007) on the segment's source points, from the camera placed where it now is
  relative to the segment, and a back-face test on their estimated normals (a single view
  holds only the side of each surface that faced the source camera).

Both tests are differential: a point is removed only if it is visible by the same test in
its source frame and hidden in the synthetic one, so splatting never eats the silhouettes
of the source itself and a zero transform gives the source back bit for bit.

The number of points is kept: removed slots are refilled from the frame's visible points
by repeating them in order, as the point-cloud pipeline repeats points when its crop holds
fewer than the sampled count (:func:`demogen_gym.geometry.pointcloud.farthest_point_sample`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from demogen_gym.exceptions import GenerationError

__all__ = ["VISIBILITY_MODES", "PinholeCamera", "occluded_by_other_segments", "self_hidden", "refill"]

VISIBILITY_MODES = ("none", "camera")
"""Generation config ``visibility``: the paper's plain synthesis, or camera-aware."""


@dataclass(frozen=True)
class PinholeCamera:
    """The camera a source was recorded with.

    Attributes:
        intrinsics: ``(3, 3)`` pinhole matrix K.
        extrinsics: ``(4, 4)`` world-from-camera transform, OpenCV axes (z forward).
        width: image width (pixels).
        height: image height (pixels).
    """

    intrinsics: NDArray[np.float64]
    extrinsics: NDArray[np.float64]
    width: int
    height: int

    def __post_init__(self) -> None:
        if np.shape(self.intrinsics) != (3, 3) or np.shape(self.extrinsics) != (4, 4):
            raise GenerationError(
                f"camera needs a (3, 3) intrinsics and a (4, 4) extrinsics matrix, got "
                f"{np.shape(self.intrinsics)} and {np.shape(self.extrinsics)}"
            )
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise GenerationError(f"camera resolution must be positive, got {self.width}x{self.height}")
        if not np.all(np.isfinite(self.intrinsics)) or not np.all(np.isfinite(self.extrinsics)):
            raise GenerationError("camera intrinsics/extrinsics hold non-finite values")

    @property
    def position(self) -> NDArray[np.float64]:
        """Camera centre in the world frame."""
        return np.asarray(self.extrinsics, float)[:3, 3]


def _pixels_and_depth(points: NDArray[np.floating], camera: PinholeCamera) -> tuple[NDArray, NDArray, NDArray]:
    """Integer pixel (u, v) and depth of ``(..., 3)`` world points."""
    T = np.asarray(camera.extrinsics, np.float32)
    K = np.asarray(camera.intrinsics, np.float32)
    cam = (points[..., :3] - T[:3, 3]) @ T[:3, :3]
    z = cam[..., 2]
    safe = np.where(z > 1e-6, z, np.float32(1e-6))
    u = np.floor(cam[..., 0] / safe * K[0, 0] + K[0, 2]).astype(np.int64)
    v = np.floor(cam[..., 1] / safe * K[1, 1] + K[1, 2]).astype(np.int64)
    return u, v, z


def occluded_by_other_segments(
    points: NDArray[np.floating],
    segment: NDArray[np.integer],
    camera: PinholeCamera,
    splat_radius: int = 1,
    depth_tolerance: float = 0.01,
) -> NDArray[np.bool_]:
    """Per point: does a point of another segment hide it from the camera?

    Args:
        points: ``(F, N, >=3)`` world-frame clouds of F frames.
        segment: ``(F, N)`` segment id of each point (points of one id move rigidly together).
        camera: the camera.
        splat_radius: each point covers the ``(2r + 1)²`` pixels around its own.
        depth_tolerance: how far (m) in front a point of another segment must be to hide it.

    Returns:
        ``(F, N)`` True where hidden.
    """
    f_len, n = segment.shape
    h, w = int(camera.height), int(camera.width)
    u, v, z = _pixels_and_depth(np.asarray(points, np.float32), camera)
    ids = np.unique(segment)
    # One depth buffer per segment (a handful: robot + objects), each the min over its splats.
    offsets = np.arange(-splat_radius, splat_radius + 1)
    du, dv = (a.reshape(-1) for a in np.meshgrid(offsets, offsets))
    frame = np.broadcast_to(np.arange(f_len)[:, None], (f_len, n))
    buffers = np.full((len(ids), f_len * h * w), np.inf, np.float32)
    for i, g in enumerate(ids):
        mine = segment == g
        fu, fv, fz, ff = u[mine], v[mine], z[mine], frame[mine]
        su, sv = (fu[:, None] + du).reshape(-1), (fv[:, None] + dv).reshape(-1)
        sz, sf = np.repeat(fz, len(du)), np.repeat(ff, len(du))
        inside = (su >= 0) & (su < w) & (sv >= 0) & (sv < h) & (sz > 0)
        np.minimum.at(buffers[i], (sf * h + sv)[inside] * w + su[inside], sz[inside])
    own = (u >= 0) & (u < w) & (v >= 0) & (v < h) & (z > 0)
    pix = (frame * h + np.clip(v, 0, h - 1)) * w + np.clip(u, 0, w - 1)
    hidden = np.zeros((f_len, n), bool)
    for i, g in enumerate(ids):
        others = [j for j in range(len(ids)) if j != i]
        if not others:
            continue
        front = np.min(buffers[others][:, pix], axis=0)
        hidden |= (segment == g) & own & (front < z - depth_tolerance)
    return hidden


def self_hidden(
    points: NDArray[np.floating],
    eye_in_segment: NDArray[np.floating],
    source_eye: NDArray[np.floating] | None = None,
    radius_factor: float = 100.0,
    grazing_deg: float = 10.0,
) -> NDArray[np.bool_]:
    """Points of one rigid segment that a camera at ``eye_in_segment`` cannot see.

    Run in the segment's source frame, from the camera's new position relative to the
    segment (the moved scene seen from the fixed camera is the source scene seen from the
    moved camera). Two tests, either hides a point:

    * open3d's hidden point removal (Katz et al. 2007): points behind the segment's own
      visible surface, e.g. inside a concavity;
    * back-facing: a single view holds one side of every surface only, and seen from behind
      that side HPR finds every point of the shell visible — so each point's normal is
      estimated (open3d), oriented towards ``source_eye`` (the side the source camera saw),
      and a point whose normal turns more than ``grazing_deg`` past perpendicular away from
      the new eye is hidden.

    Args:
        points: ``(M, 3)`` the segment's source points.
        eye_in_segment: ``(3,)`` camera centre in the segment's source frame.
        source_eye: ``(3,)`` the camera centre the points were seen from (None skips the
            back-facing test).
        radius_factor: HPR's spherical-flip radius as a multiple of the distance from the
            eye to the farthest point (open3d's examples use 100).
        grazing_deg: margin of the back-facing test.

    Returns:
        ``(M,)`` True where not visible.
    """
    import open3d as o3d  # the only open3d use of the generation core: imported when asked

    pts = np.asarray(points, np.float64)[:, :3]
    unique, inverse = np.unique(pts, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    if len(unique) < 4:  # HPR needs a 3-D hull, normals need neighbours
        return np.zeros(len(pts), bool)
    eye = np.asarray(eye_in_segment, np.float64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(unique))
    hidden = np.zeros(len(unique), bool)
    radius = radius_factor * float(np.linalg.norm(unique - eye, axis=1).max())
    try:
        _, visible = pcd.hidden_point_removal(eye, radius)
        hidden[:] = True
        hidden[np.asarray(visible, np.int64)] = False
    except RuntimeError:  # degenerate (flat) hull: HPR cannot judge
        pass
    if source_eye is not None:
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=min(12, len(unique))))
        pcd.orient_normals_towards_camera_location(np.asarray(source_eye, np.float64))
        normals = np.asarray(pcd.normals)
        view = eye - unique
        cos = np.einsum("ij,ij->i", normals, view) / np.maximum(np.linalg.norm(view, axis=1), 1e-12)
        hidden |= cos < -np.sin(np.deg2rad(grazing_deg))
    return hidden[inverse]


def refill(clouds: NDArray[np.floating], removed: NDArray[np.bool_]) -> NDArray[np.floating]:
    """Replace removed points by repeating each frame's kept points in order.

    Args:
        clouds: ``(F, N, D)`` clouds (modified in place and returned).
        removed: ``(F, N)`` the points to replace; a frame keeps at least one point.

    Returns:
        ``clouds``, with every removed slot holding a copy of a kept point of its frame.
    """
    for f in np.flatnonzero(removed.any(axis=1)):
        keep = np.flatnonzero(~removed[f])
        if len(keep) == 0:  # everything hidden: leave the frame as synthesised
            continue
        gone = np.flatnonzero(removed[f])
        clouds[f, gone] = clouds[f, keep[np.arange(len(gone)) % len(keep)]]
    return clouds
