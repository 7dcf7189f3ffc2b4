"""A generic depth-camera env whose scene is injected by the test (no simulator)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from demogen_gym.data import keys
from demogen_gym.geometry.camera import CameraSpec, project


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


def cube_on_plate_scene():
    """A 20 x 20 cm plate at z = 0 (label 0) and a 4 cm cube top at z = 4 cm (label 1)."""
    g = np.linspace(-0.1, 0.1, 120)
    plate = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    plate = np.concatenate([plate, np.zeros((len(plate), 1))], 1)
    c = np.linspace(-0.02, 0.02, 30)
    top = np.stack(np.meshgrid(c, c), -1).reshape(-1, 2)
    cube = np.concatenate([top, np.full((len(top), 1), 0.04)], 1)
    return np.concatenate([plate, cube]), np.r_[np.zeros(len(plate), int), np.ones(len(cube), int)]


class MovingCubeEnv(DepthSceneEnv):
    """The cube-on-plate scene whose cube the seed places and each step moves by ``action[:2]``.

    Reset draws the cube's x-y offset from ``np_random``, so two envs agree only when they are
    seeded alike; steps move it, so every step renders a different depth image.

    Args:
        rgb: also emit an rgb image.
        step_size: metres the cube moves per unit of action.
    """

    def __init__(self, rgb=False, step_size=0.02):
        points, labels = cube_on_plate_scene()
        super().__init__(points, labels, rgb=rgb)
        self._base = self.points.copy()
        self._cube = labels == 1
        self.step_size = step_size

    def _place(self, offset):
        self.points = self._base.copy()
        self.points[self._cube, :2] += offset

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._offset = self.np_random.uniform(-0.05, 0.05, 2)
        self._place(self._offset)
        return self._obs(), {}

    def step(self, action):
        self._offset = np.clip(self._offset + self.step_size * np.asarray(action[:2]), -0.07, 0.07)
        self._place(self._offset)
        return self._obs(), 0.0, False, False, {}


class DepthlessEnv(gym.Env):
    """An env with camera attributes but only an ``rgb`` image: no ``depth`` to back-project."""

    metadata = {"render_modes": []}

    def __init__(self):
        cam = CameraSpec(position=(0.0, 0.0, 1.0), lookat=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=8, height=6)
        self.camera_intrinsics, self.camera_extrinsics = cam.intrinsics, cam.extrinsics
        self.observation_space = spaces.Dict({keys.RGB: spaces.Box(0, 255, (6, 8, 3), np.uint8)})
        self.action_space = spaces.Box(-1, 1, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return {keys.RGB: np.zeros((6, 8, 3), np.uint8)}, {}

    def step(self, action):
        return {keys.RGB: np.zeros((6, 8, 3), np.uint8)}, 0.0, False, False, {}
