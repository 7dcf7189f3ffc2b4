"""Observation wrappers that turn a depth camera into DemoGen's point-cloud observation.

The stack, each usable alone, over any env whose observation ``Dict`` has ``depth`` (and
optionally ``rgb`` / ``segmentation``) and that exposes ``camera_intrinsics`` and
``camera_extrinsics``:

* :class:`BackprojectDepth` — depth image → world-frame cloud, one point per pixel, with a
  validity mask (fixed shape, so Gymnasium spaces stay static);
* :class:`CropPointCloud` — keep the points inside workspace bounds (removes the table);
* :class:`FilterPointCloudOutliers` — DBSCAN (open3d) outlier removal;
* :class:`SamplePointCloud` — farthest point sampling (fpsample) to a fixed ``N``.

Example:
    >>> import gymnasium as gym, demogen_gym
    >>> from demogen_gym.envs.factory import make_task_env
    >>> env = make_task_env("DemoGen/PickCube-v0")  # the unwrapped task env
    >>> env = SamplePointCloud(CropPointCloud(BackprojectDepth(env), bounds), 512)  # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.geometry.camera import backproject
from demogen_gym.geometry.pointcloud import Bounds, crop_mask, dbscan_inlier_mask, farthest_point_sample

__all__ = ["BackprojectDepth", "CropPointCloud", "FilterPointCloudOutliers", "SamplePointCloud"]


def _replace_spaces(space: spaces.Dict, drop: tuple[str, ...], add: dict[str, spaces.Space]) -> spaces.Dict:
    kept = {k: v for k, v in space.spaces.items() if k not in drop}
    kept.update(add)
    return spaces.Dict(kept)


def _require(space: gym.Space, key: str, wrapper: str) -> None:
    if not isinstance(space, spaces.Dict) or key not in space.spaces:
        raise ValueError(f"{wrapper} needs a Dict observation with key {key!r}; got {space}")


class BackprojectDepth(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Replace ``depth`` (and ``rgb``, ``segmentation``) by a per-pixel world-frame cloud.

    The new observation has ``point_cloud`` ``(H*W, 3)`` float32 (``(H*W, 6)`` with rgb in
    [0, 1] when the env renders ``rgb``), ``point_mask`` ``(H*W,)`` int8 (1 where the depth
    hit a surface closer than ``max_depth``) and, from ``segmentation``, ``point_labels``
    ``(H*W,)`` int32.

    Args:
        env: env with ``depth`` in its observation and camera attributes.
        max_depth: depths at or beyond this (m) are background.
    """

    def __init__(self, env: gym.Env, max_depth: float = 3.0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, max_depth=max_depth)
        gym.ObservationWrapper.__init__(self, env)
        _require(env.observation_space, keys.DEPTH, "BackprojectDepth")
        h, w = env.observation_space[keys.DEPTH].shape
        self._rgb = keys.RGB in env.observation_space.spaces
        self._labels = keys.SEGMENTATION in env.observation_space.spaces
        self.max_depth = max_depth
        m = h * w
        low, high = self._point_bounds(env, h, w, max_depth)
        add: dict[str, spaces.Space] = {
            keys.POINT_CLOUD: spaces.Box(low, high, dtype=np.float32),
            keys.POINT_MASK: spaces.MultiBinary(m),
        }
        if self._labels:
            add[keys.POINT_LABELS] = spaces.Box(0, env.observation_space[keys.SEGMENTATION].high.max(), (m,), np.int32)
        self.observation_space = _replace_spaces(env.observation_space, (keys.DEPTH, keys.RGB, keys.SEGMENTATION), add)

    @staticmethod
    def _point_bounds(env: gym.Env, h: int, w: int, max_depth: float) -> tuple[NDArray, NDArray]:
        # Depth is clamped to max_depth, so every point lies within the longest ray (the
        # image corner's) of the camera centre; rgb columns lie in [0, 1].
        K = np.asarray(env.get_wrapper_attr("camera_intrinsics"))
        T = np.asarray(env.get_wrapper_attr("camera_extrinsics"))
        corner = np.hypot(max(K[0, 2], w - K[0, 2]) / K[0, 0], max(K[1, 2], h - K[1, 2]) / K[1, 1])
        reach = max_depth * np.sqrt(1.0 + corner**2) + 1e-3
        low = np.concatenate([T[:3, 3] - reach, np.zeros(3)]).astype(np.float32)
        high = np.concatenate([T[:3, 3] + reach, np.ones(3)]).astype(np.float32)
        cols = 6 if keys.RGB in env.observation_space.spaces else 3
        return np.tile(low[:cols], (h * w, 1)), np.tile(high[:cols], (h * w, 1))

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        obs = dict(observation)
        depth = np.minimum(obs.pop(keys.DEPTH), self.max_depth)
        K = self.env.get_wrapper_attr("camera_intrinsics")
        T = self.env.get_wrapper_attr("camera_extrinsics")
        points = backproject(depth, K, T)
        if self._rgb:
            rgb = obs.pop(keys.RGB).reshape(-1, 3).astype(np.float32) / 255.0
            points = np.concatenate([points, rgb], axis=1)
        obs[keys.POINT_CLOUD] = points.astype(np.float32)
        obs[keys.POINT_MASK] = (depth.reshape(-1) < self.max_depth - 1e-6).astype(np.int8)
        if self._labels:
            obs[keys.POINT_LABELS] = obs.pop(keys.SEGMENTATION).reshape(-1).astype(np.int32)
        return obs


class CropPointCloud(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Mask out the points of ``point_cloud`` outside axis-aligned workspace bounds.

    The corners are recorded in ``env.spec`` as lists of floats, the form they take after a
    JSON round trip, so ``gym.make(EnvSpec.from_json(env.spec.to_json()))`` rebuilds this
    wrapper (any sequence of three numbers is accepted).

    Args:
        env: env with ``point_cloud`` and ``point_mask`` observations.
        low: lower x, y, z corner (m); a low z just above the table removes the table.
        high: upper x, y, z corner (m).
    """

    def __init__(self, env: gym.Env, low: Sequence[float], high: Sequence[float]) -> None:
        # Plain floats: the same values (the crop compares in float32 whatever their type).
        low, high = [float(v) for v in low], [float(v) for v in high]
        gym.utils.RecordConstructorArgs.__init__(self, low=low, high=high)
        gym.ObservationWrapper.__init__(self, env)
        _require(env.observation_space, keys.POINT_MASK, "CropPointCloud")
        self.bounds = Bounds(tuple(low), tuple(high))

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        obs = dict(observation)
        inside = crop_mask(obs[keys.POINT_CLOUD], self.bounds)
        obs[keys.POINT_MASK] = (obs[keys.POINT_MASK].astype(bool) & inside).astype(np.int8)
        return obs


class FilterPointCloudOutliers(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Mask out points that DBSCAN (open3d) leaves unclustered — sensor noise, flying pixels.

    Args:
        env: env with ``point_cloud`` and ``point_mask`` observations.
        eps: DBSCAN neighbourhood radius (m).
        min_points: neighbours that make a core point.
        voxel_size: cluster a voxel-downsampled copy for speed (m); None clusters all points.
    """

    def __init__(self, env: gym.Env, eps: float = 0.03, min_points: int = 6, voxel_size: float | None = 0.005) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, eps=eps, min_points=min_points, voxel_size=voxel_size)
        gym.ObservationWrapper.__init__(self, env)
        _require(env.observation_space, keys.POINT_MASK, "FilterPointCloudOutliers")
        self.eps, self.min_points, self.voxel_size = eps, min_points, voxel_size

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        obs = dict(observation)
        mask = obs[keys.POINT_MASK].astype(bool)
        idx = np.flatnonzero(mask)
        keep = dbscan_inlier_mask(obs[keys.POINT_CLOUD][idx], self.eps, self.min_points, self.voxel_size)
        mask[idx[~keep]] = False
        obs[keys.POINT_MASK] = mask.astype(np.int8)
        return obs


class SamplePointCloud(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Farthest-point-sample the valid points to exactly ``num_points`` and drop the mask.

    ``point_labels`` (if present) are sampled with the same indices. FPS starts from the
    first valid point, so the same scene gives the same cloud; with fewer valid points
    than ``num_points`` points are repeated.

    Args:
        env: env with ``point_cloud`` and ``point_mask`` observations.
        num_points: points per observation (512 in the paper's simulation setting).
    """

    def __init__(self, env: gym.Env, num_points: int = 512) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, num_points=num_points)
        gym.ObservationWrapper.__init__(self, env)
        _require(env.observation_space, keys.POINT_MASK, "SamplePointCloud")
        if isinstance(num_points, bool) or not isinstance(num_points, (int, np.integer)) or num_points <= 0:
            raise ValueError(f"num_points must be a positive integer, got {num_points!r}")
        self.num_points = num_points
        space = env.observation_space
        cloud = space[keys.POINT_CLOUD]
        add: dict[str, spaces.Space] = {
            keys.POINT_CLOUD: spaces.Box(
                np.broadcast_to(cloud.low.min(axis=0), (num_points, cloud.shape[1])),
                np.broadcast_to(cloud.high.max(axis=0), (num_points, cloud.shape[1])),
                dtype=np.float32,
            )
        }
        if keys.POINT_LABELS in space.spaces:
            add[keys.POINT_LABELS] = spaces.Box(0, space[keys.POINT_LABELS].high.max(), (num_points,), np.int32)
        self.observation_space = _replace_spaces(space, (keys.POINT_MASK,), add)

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        obs = dict(observation)
        valid = np.flatnonzero(obs.pop(keys.POINT_MASK))
        if len(valid) == 0:
            raise RuntimeError("no valid points left after cropping/filtering; check the crop bounds and camera")
        pick = valid[farthest_point_sample(obs[keys.POINT_CLOUD][valid], self.num_points)]
        obs[keys.POINT_CLOUD] = np.ascontiguousarray(obs[keys.POINT_CLOUD][pick])
        if keys.POINT_LABELS in obs:
            obs[keys.POINT_LABELS] = np.ascontiguousarray(obs[keys.POINT_LABELS][pick])
        return obs


def valid_points(observation: dict[str, Any]) -> NDArray[np.float32]:
    """The rows of an un-sampled ``point_cloud`` that ``point_mask`` marks valid."""
    return observation[keys.POINT_CLOUD][observation[keys.POINT_MASK].astype(bool)]
