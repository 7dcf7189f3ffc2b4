"""The faster paths of issue #13, part 5 compute what the slower ones did, bit for bit.

:class:`~demogen_gym.envs.robosuite_env._ControlLoop` replaces ``robosuite``'s ``step``
for speed. Two envs with the same seed, one on robosuite's ``step``, are driven by the
same scripted-expert actions (grasps, contacts, lifts, releases): the simulator state and
the observations must be equal at every step, not close. The column-wise crop must give
the mask of the row-wise one it replaced, on every dtype and edge (NaN, infinities,
points on the bounds, infinite bounds).
"""

import importlib.util

import gymnasium as gym
import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.experts import make_expert
from demogen_gym.geometry.pointcloud import Bounds, crop_mask


def _row_wise_crop(points: np.ndarray, bounds: Bounds) -> np.ndarray:
    """The crop before issue #13: np.all over the rows of (M, 3) masks."""
    xyz = np.asarray(points)[:, :3]
    low, high = np.asarray(bounds.low, np.float32), np.asarray(bounds.high, np.float32)
    return np.all((xyz >= low) & (xyz <= high), axis=1) & np.all(np.isfinite(xyz), axis=1)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("columns", [3, 6])
def test_column_wise_crop_equals_the_row_wise_one(dtype, columns):
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.6, 1.4, (20000, columns)).astype(dtype)
    points[::97, 0], points[::101, 1], points[::103, 2] = np.nan, np.inf, -np.inf
    # On the bounds, as float32 and as float64 values (a float64 crop compares to float32 bounds).
    points[::7, 0], points[::11, 2], points[::13, 1] = 0.4, np.float32(0.808), -0.4
    for bounds in (
        Bounds((-0.4, -0.4, 0.808), (0.4, 0.4, 1.25)),
        Bounds((-np.inf, -1.0, 0.0), (np.inf, 1.0, 1.0)),
    ):
        expected = _row_wise_crop(points, bounds)
        assert 0 < expected.sum() < len(points)
        np.testing.assert_array_equal(crop_mask(points, bounds), expected)
        finite = points[np.isfinite(points[:, :3]).all(axis=1)]
        np.testing.assert_array_equal(bounds.contains(finite), _row_wise_crop(finite, bounds))


ROBOSUITE = pytest.mark.skipif(
    not all(importlib.util.find_spec(m) for m in ("robosuite", "mink")), reason="needs robosuite and mink"
)
IDS = ("DemoGen/RobosuiteLift-v0", "DemoGen/RobosuiteStack-v0", "DemoGen/RobosuiteNutAssembly-v0")


def _state(env: gym.Env) -> dict[str, np.ndarray]:
    data = env.unwrapped.data
    return {"qpos": data.qpos.copy(), "qvel": data.qvel.copy(), "ctrl": data.ctrl.copy(), "time": np.array(data.time)}


@ROBOSUITE
@pytest.mark.parametrize("env_id", IDS)
def test_control_loop_equals_robosuites_step_along_an_expert_episode(env_id):
    fast, reference = gym.make(env_id), gym.make(env_id)
    try:
        assert fast.unwrapped._control_loop is not None, "the fast loop should apply to the DemoGen config"
        reference.unwrapped._control_loop = None  # robosuite's own step
        for env in (fast, reference):
            env.unwrapped.render_observations = False  # physics only: rendering is the same code
        expert = make_expert(fast.unwrapped)
        obs, _ = fast.unwrapped.reset(seed=0)
        reference.unwrapped.reset(seed=0)
        expert.reset()
        success = False
        for step in range(fast.spec.max_episode_steps):
            action = expert(obs)
            obs, _, done, _, info = fast.unwrapped.step(action)
            ref_obs, _, ref_done, _, ref_info = reference.unwrapped.step(action)
            for name, value in _state(reference).items():
                np.testing.assert_array_equal(_state(fast)[name], value, err_msg=f"{env_id} step {step}: {name}")
            np.testing.assert_array_equal(obs[keys.AGENT_POS], ref_obs[keys.AGENT_POS])
            assert (done, info[keys.IS_SUCCESS]) == (ref_done, ref_info[keys.IS_SUCCESS])
            assert info[keys.INFO_IK_ERROR] == ref_info[keys.INFO_IK_ERROR]
            success = info[keys.IS_SUCCESS]
            if done:
                break
        assert success, f"{env_id}: the expert should succeed on seed 0 (contacts and lifts covered)"
    finally:
        fast.close()
        reference.close()


@ROBOSUITE
def test_control_loop_steps_the_rendered_observation_identically():
    env_id = IDS[0]
    fast, reference = gym.make(env_id, point_labels=True), gym.make(env_id, point_labels=True)
    try:
        reference.unwrapped._control_loop = None
        obs, _ = fast.reset(seed=1)
        ref_obs, _ = reference.reset(seed=1)
        rng = np.random.default_rng(0)
        start = obs[keys.AGENT_POS]
        for step in range(15):
            action = np.r_[start[:7], 1.0 if step > 7 else -1.0].astype(np.float32)
            action[:3] += rng.uniform(-0.04, 0.04, 3).astype(np.float32)
            obs, *_ = fast.step(action)
            ref_obs, *_ = reference.step(action)
            for key in ref_obs:
                np.testing.assert_array_equal(obs[key], ref_obs[key], err_msg=f"step {step}: {key}")
    finally:
        fast.close()
        reference.close()
