"""A generic depth-camera env whose scene is injected by the test (no simulator)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from demogen_gym import keys
from demogen_gym.camera import CameraSpec, project


class DepthSceneEnv(gym.Env):
    """Renders a known point set into a depth image by z-buffered projection.

    Args:
        points: ``(M, 3)`` world points making up the scene.
        labels: ``(M,)`` their object labels.
        camera: the camera.
        rgb: also emit an rgb image (colour = label-coded).
    """

    metadata = {"render_modes": []}

    def __init__(self, points, labels=None, camera=None, rgb=False):
        self.camera = camera or CameraSpec(
            position=(0.0, 0.0, 1.0), lookat=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=64, height=48
        )
        self.points = np.asarray(points, float)
        self.labels = np.zeros(len(points), int) if labels is None else np.asarray(labels)
        self.camera_intrinsics = self.camera.intrinsics
        self.camera_extrinsics = self.camera.extrinsics
        h, w = self.camera.height, self.camera.width
        sp = {
            keys.AGENT_POS: spaces.Box(-1, 1, (8,), np.float32),
            keys.DEPTH: spaces.Box(0, 10, (h, w), np.float32),
            keys.SEGMENTATION: spaces.Box(0, 10, (h, w), np.int32),
        }
        if rgb:
            sp[keys.RGB] = spaces.Box(0, 255, (h, w, 3), np.uint8)
        self.observation_space = spaces.Dict(sp)
        self.action_space = spaces.Box(-1, 1, (8,), np.float32)
        self._rgb = rgb

    def _obs(self):
        h, w = self.camera.height, self.camera.width
        depth = np.full((h, w), 10.0, np.float32)
        seg = np.zeros((h, w), np.int32)
        uv, z = project(self.points, self.camera_intrinsics, self.camera_extrinsics)
        px = np.floor(uv).astype(int)
        ok = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
        for (u, v), d, lab in zip(px[ok], z[ok], self.labels[ok], strict=True):
            if d < depth[v, u]:
                depth[v, u] = d
                seg[v, u] = lab
        obs = {keys.AGENT_POS: np.zeros(8, np.float32), keys.DEPTH: depth, keys.SEGMENTATION: seg}
        if self._rgb:
            obs[keys.RGB] = np.stack([seg * 20] * 3, axis=-1).astype(np.uint8)
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        return self._obs(), 0.0, False, False, {}
