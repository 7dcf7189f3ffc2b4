"""Point-cloud processing: workspace crop, DBSCAN outlier removal, farthest point sampling.

Pure functions over ``(M, D)`` arrays whose first three columns are xyz. The wrappers in
``demogen_gym.wrappers.point_cloud`` and the real-robot env call these, so sim and real
data go through the same code.
"""

from __future__ import annotations

from dataclasses import dataclass

import fpsample
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Bounds", "crop_mask", "dbscan_inlier_mask", "farthest_point_sample"]


@dataclass(frozen=True)
class Bounds:
    """Axis-aligned box in the world frame (m): points inside are kept.

    Example:
        >>> Bounds((-1, -1, 0), (1, 1, 1)).contains(np.array([[0.0, 0.0, 0.5]])).tolist()
        [True]
    """

    low: tuple[float, float, float]
    high: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.low) != 3 or len(self.high) != 3:
            raise ValueError(f"bounds need 3 lows and 3 highs, got {self.low} and {self.high}")
        if np.any(np.asarray(self.low) >= np.asarray(self.high)):
            raise ValueError(f"bounds low {self.low} must be below high {self.high} on every axis")

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Boolean mask of which points lie inside the box."""
        xyz = np.asarray(points)
        low, high = np.asarray(self.low, np.float32), np.asarray(self.high, np.float32)
        # Column by column (the same comparisons, in the same dtypes): np.all over the
        # rows of an (M, 3) mask cost ~10x more, the most of a crop of 16k points.
        inside = (xyz[:, 0] >= low[0]) & (xyz[:, 0] <= high[0])
        for k in (1, 2):
            inside &= xyz[:, k] >= low[k]
            inside &= xyz[:, k] <= high[k]
        return inside


def crop_mask(points: ArrayLike, bounds: Bounds) -> NDArray[np.bool_]:
    """Mask of the points inside ``bounds`` (NaN/inf points are outside)."""
    points = np.asarray(points)
    inside = bounds.contains(points)
    if not np.all(np.isfinite((*bounds.low, *bounds.high))):
        # Finite bounds already exclude them: NaN fails every comparison, an infinity one.
        inside &= np.all(np.isfinite(points[:, :3]), axis=1)
    return inside


def dbscan_inlier_mask(
    points: ArrayLike, eps: float = 0.03, min_points: int = 6, voxel_size: float | None = None
) -> NDArray[np.bool_]:
    """Mask of the points that DBSCAN (open3d) puts in a cluster; noise points are False.

    Args:
        points: ``(M, >=3)`` points.
        eps: neighbourhood radius (m).
        min_points: points within ``eps`` that make a core point.
        voxel_size: if given, cluster a voxel-downsampled copy (~10x faster on dense
            clouds) and give every point the label of its voxel.
    """
    import open3d as o3d  # deferred: open3d takes ~0.5 s to import

    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    if len(xyz) == 0:
        return np.zeros(0, dtype=bool)
    if voxel_size:
        keys = np.floor(xyz / voxel_size).astype(np.int64)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        centres = xyz[first]
    else:
        centres, inverse = xyz, np.arange(len(xyz))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(centres))
    labels = np.asarray(pcd.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False))
    return labels[inverse.reshape(-1)] >= 0


def farthest_point_sample(
    points: ArrayLike, n: int, start_idx: int = 0, rng: np.random.Generator | None = None
) -> NDArray[np.int64]:
    """Indices of ``n`` points chosen by farthest point sampling (fpsample's bucket FPS).

    With fewer than ``n`` points all are kept and the rest is filled by repeating points,
    so the output always has exactly ``n`` indices (a policy needs a fixed shape).

    Args:
        points: ``(M, >=3)`` candidates.
        n: number of indices to return.
        start_idx: the seed point of FPS; a fixed value makes sampling deterministic.
        rng: generator for the repeats when ``M < n`` (deterministic tiling if None).

    Raises:
        ValueError: if ``points`` is empty or ``n`` is not positive.
    """
    xyz = np.ascontiguousarray(np.asarray(points, dtype=np.float32)[:, :3])
    m = len(xyz)
    if n <= 0:
        raise ValueError(f"number of sampled points must be positive, got {n}")
    if m == 0:
        raise ValueError("cannot sample from an empty point cloud (is the crop box around the scene?)")
    if m <= n:
        extra = rng.integers(0, m, n - m) if rng is not None else np.arange(n - m) % m
        return np.concatenate([np.arange(m), extra]).astype(np.int64)
    # The kd-tree's height: fpsample needs 2**h <= m, so a handful of points (an object's few
    # points in a cloud) takes a shallower tree; from 32 points on it is the tuned height.
    h = min(5 if m < 8000 else 7, int(np.log2(m)))
    idx = fpsample.bucket_fps_kdline_sampling(xyz, n, h=h, start_idx=int(start_idx) % m)
    return np.asarray(idx, dtype=np.int64)
