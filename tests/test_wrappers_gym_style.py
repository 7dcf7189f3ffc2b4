"""The point-cloud wrappers tested the way Gymnasium tests its own observation wrappers.

For each wrapper alone and for the stacks: every observation (reset and each step) lies in
the wrapper's ``observation_space``; the recorded constructor args let ``gym.make(env.spec)``
rebuild the same stack, giving equal observations for the same seed; wrong inputs fail
with one clear error naming what was expected. Scenes come from ``tests/testing_env.py``;
every observation is produced by the production wrappers, none is re-derived here.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.wrappers import BackprojectDepth, CropPointCloud, FilterPointCloudOutliers, SamplePointCloud
from tests.testing_env import DepthlessEnv, MovingCubeEnv

SCENE_ID = "DemoGenTest/MovingCube-v0"
STEPS = 6
# Keeps the cube top (z = 4 cm) and drops the plate (z = 0), so the crop changes the mask.
CROP = ((-0.2, -0.2, 0.01), (0.2, 0.2, 0.2))


@pytest.fixture(autouse=True, scope="module")
def scene_id():
    # Registered so the scene env has a spec: without one there is nothing to round-trip.
    gym.register(SCENE_ID, entry_point="tests.testing_env:MovingCubeEnv", max_episode_steps=STEPS)
    yield SCENE_ID
    del gym.registry[SCENE_ID]


# Each builder wraps an env in the production wrappers; the names are the pytest ids.
STACKS = {
    "backproject": lambda env: BackprojectDepth(env),
    "crop": lambda env: CropPointCloud(BackprojectDepth(env), *CROP),
    "filter": lambda env: FilterPointCloudOutliers(BackprojectDepth(env), eps=0.05, min_points=3, voxel_size=None),
    "sample": lambda env: SamplePointCloud(BackprojectDepth(env), 32),
    "full_stack": lambda env: SamplePointCloud(
        FilterPointCloudOutliers(CropPointCloud(BackprojectDepth(env), *CROP), eps=0.05, min_points=3), 32
    ),
}


def _rollout(env: gym.Env, seed: int) -> list[dict]:
    """Reset with ``seed`` and step until the episode ends, checking every observation's space."""
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    assert obs in env.observation_space, "reset observation outside observation_space"
    observations = [obs]
    while True:
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert obs in env.observation_space, f"step {len(observations)} observation outside observation_space"
        observations.append(obs)
        if terminated or truncated:
            return observations


def _assert_same(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for t, (x, y) in enumerate(zip(a, b, strict=True)):
        assert x.keys() == y.keys(), f"step {t}"
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=f"step {t} key {k}")


def _wrapper_chain(env: gym.Env) -> list[type]:
    chain = []
    while isinstance(env, gym.Wrapper):
        chain.append(type(env))
        env = env.env
    return chain


@pytest.mark.parametrize("rgb", [False, True], ids=["xyz", "xyzrgb"])
@pytest.mark.parametrize("stack", STACKS)
def test_observations_in_space_every_step(stack, rgb):
    env = STACKS[stack](gym.make(SCENE_ID, rgb=rgb))
    observations = _rollout(env, seed=3)
    assert len(observations) == STEPS + 1  # the TimeLimit ended it, not an early exit
    # The cube moves, so the steps are not one frame repeated: the check saw distinct observations.
    assert not np.array_equal(observations[0][keys.POINT_CLOUD], observations[-1][keys.POINT_CLOUD])


@pytest.mark.parametrize("stack", STACKS)
def test_spec_round_trip_rebuilds_the_stack(stack):
    env = STACKS[stack](gym.make(SCENE_ID, rgb=True))
    rebuilt = gym.make(env.spec)
    assert _wrapper_chain(rebuilt) == _wrapper_chain(env)
    assert rebuilt.spec == env.spec
    assert rebuilt.observation_space == env.observation_space
    _assert_same(_rollout(env, seed=5), _rollout(rebuilt, seed=5))


def test_spec_round_trip_carries_non_default_args():
    # Defaults would round-trip even if an arg were dropped; these are all non-default.
    env = SamplePointCloud(
        FilterPointCloudOutliers(
            CropPointCloud(BackprojectDepth(gym.make(SCENE_ID), max_depth=2.5), *CROP),
            eps=0.04,
            min_points=4,
            voxel_size=None,
        ),
        num_points=17,
    )
    rebuilt = gym.make(env.spec)
    assert [w.kwargs for w in rebuilt.spec.additional_wrappers] == [
        {"max_depth": 2.5},
        {"low": list(CROP[0]), "high": list(CROP[1])},  # lists: what a JSON round trip gives
        {"eps": 0.04, "min_points": 4, "voxel_size": None},
        {"num_points": 17},
    ]
    assert rebuilt.get_wrapper_attr("max_depth") == 2.5
    assert rebuilt.observation_space[keys.POINT_CLOUD].shape == (17, 3)


def test_round_trip_seed_matters():
    # Guards the round-trip test: different seeds place the cube differently, so equal
    # observations there come from the rebuilt stack, not from a seed-blind scene.
    env = STACKS["full_stack"](gym.make(SCENE_ID))
    a, b = env.reset(seed=0)[0], env.reset(seed=1)[0]
    assert not np.array_equal(a[keys.POINT_CLOUD], b[keys.POINT_CLOUD])


def _one_line_error(exc_info) -> str:
    message = str(exc_info.value)
    assert "\n" not in message, message
    return message


def test_backproject_without_depth_names_depth():
    with pytest.raises(ValueError, match="BackprojectDepth needs a Dict observation with key 'depth'") as exc:
        BackprojectDepth(DepthlessEnv())
    _one_line_error(exc)


@pytest.mark.parametrize("wrapper", [CropPointCloud, FilterPointCloudOutliers, SamplePointCloud])
def test_cloud_wrappers_on_raw_depth_name_point_mask(wrapper):
    args = CROP if wrapper is CropPointCloud else ()
    with pytest.raises(ValueError, match=f"{wrapper.__name__} needs a Dict observation with key 'point_mask'") as exc:
        wrapper(MovingCubeEnv(), *args)
    _one_line_error(exc)


@pytest.mark.parametrize(
    "low, high",
    [((0, 0, 0.5), (1, 1, 0.1)), ((0, 0, 0), (0, 1, 1))],
    ids=["low_above_high", "empty_axis"],
)
def test_crop_bounds_low_not_below_high(low, high):
    with pytest.raises(ValueError, match="must be below high") as exc:
        CropPointCloud(BackprojectDepth(MovingCubeEnv()), low, high)
    _one_line_error(exc)


@pytest.mark.parametrize("n", [0, -4, "x", 2.5, True])
def test_sample_non_positive_points(n):
    with pytest.raises(ValueError, match=f"num_points must be a positive integer, got {n!r}") as exc:
        SamplePointCloud(BackprojectDepth(MovingCubeEnv()), n)
    _one_line_error(exc)


REAL_ID = "DemoGen/PickCube-v0"
# The round trip compares a short episode: MetaWorld renders every step and each is rebuilt twice.
REAL_STEPS = 4


@pytest.fixture(scope="module")
def real_env_kwargs():
    pytest.importorskip("metaworld")
    # Every optional wrapper and channel on, so each of the four wrappers is in the stack.
    return {"rgb": True, "point_labels": True, "dbscan": True, "num_points": 128}


def test_real_stack_observations_in_space(real_env_kwargs):
    # One whole episode at the registered limit (random actions rarely succeed early).
    env = gym.make(REAL_ID, **real_env_kwargs)
    try:
        assert {BackprojectDepth, CropPointCloud, FilterPointCloudOutliers, SamplePointCloud} <= set(
            _wrapper_chain(env)
        )
        assert len(_rollout(env, seed=0)) <= env.spec.max_episode_steps + 1
    finally:
        env.close()


def test_real_stack_spec_round_trip(real_env_kwargs):
    env = gym.make(REAL_ID, max_episode_steps=REAL_STEPS, **real_env_kwargs)
    rebuilt = gym.make(env.spec)
    try:
        assert _wrapper_chain(rebuilt) == _wrapper_chain(env)
        assert rebuilt.spec == env.spec
        _assert_same(_rollout(env, seed=7), _rollout(rebuilt, seed=7))
    finally:
        env.close()
        rebuilt.close()
