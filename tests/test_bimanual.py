"""DemoGen/BimanualBasket-v0: two robosuite Pandas, 16-D absolute EE-pose actions, scripted expert."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from demogen_gym import keys
from demogen_gym.envs.registry import ENVS
from tests.conftest import check_env_without_warnings

pytest.importorskip("robosuite")
pytest.importorskip("mink")

from demogen_gym.envs.bimanual_env import (  # noqa: E402 -- after the skips: needs robosuite and mink
    BASKET_SIZE,
    BASKET_Z,
    BIMANUAL_DIM,
    GOAL_XY,
    ITEM_HALF,
    WALL,
    BimanualBasket,
    BimanualBasketEnv,
    basket_success,
)
from demogen_gym.exceptions import InvalidPoseError, WorkspaceError  # noqa: E402
from demogen_gym.layout import BIMANUAL  # noqa: E402
from demogen_gym.policies import make_expert  # noqa: E402

ENV_ID = "DemoGen/BimanualBasket-v0"


@pytest.fixture(scope="module")
def env():
    """One ``gym.make`` env for the module: building two Pandas costs seconds."""
    env = gym.make(ENV_ID, point_labels=True)
    yield env
    env.close()


@pytest.fixture
def task_env(env):
    """The unwrapped task env (raw depth observations)."""
    return env.unwrapped


def _hold(obs: dict) -> np.ndarray:
    """The action that keeps both arms where they are, grippers open."""
    a = obs[keys.AGENT_POS].astype(np.float64).copy()
    a[[7, 15]] = -1.0
    return a


def test_registered_with_the_table_limit_and_task_record():
    assert gym.registry[ENV_ID].max_episode_steps == ENVS[ENV_ID].max_episode_steps == BimanualBasket.max_episode_steps
    task = BimanualBasket()  # the constructor checks the record
    assert task.env_id == ENV_ID and task.object_names == ("basket", "item")
    # Datasets collected from it store the 16-D layout (collect reads these attributes).
    assert BimanualBasketEnv.action_layout == BimanualBasketEnv.agent_pos_layout == BIMANUAL
    assert [p.name for p in BIMANUAL.parts] == ["left_ee_pose", "left_gripper", "right_ee_pose", "right_gripper"]


def test_check_env_and_the_point_cloud_observation(env):
    assert isinstance(env.unwrapped, BimanualBasketEnv)
    check_env_without_warnings(env.unwrapped)
    check_env_without_warnings(env)
    obs, info = env.reset(seed=0)
    assert env.action_space.shape == (BIMANUAL_DIM,)
    assert obs[keys.AGENT_POS].shape == (16,) and obs[keys.AGENT_POS].dtype == np.float32
    assert obs[keys.POINT_CLOUD].shape == (512, 3)
    labels = obs[keys.POINT_LABELS]
    # Both objects and the robots are seen (0 robots, 1 basket, 2 item).
    assert {0, 1, 2} <= set(np.unique(labels).tolist())
    for k, name in enumerate(env.unwrapped.object_names, start=1):
        centre = obs[keys.POINT_CLOUD][labels == k].mean(axis=0)
        assert np.linalg.norm(centre[:2] - info[keys.OBJECT_POSES][name][:2]) < 0.05, name
    assert not info[keys.IS_SUCCESS]


def test_each_half_of_the_action_drives_its_own_arm(task_env):
    obs, _ = task_env.reset(seed=1)
    start = obs[keys.AGENT_POS].copy()
    action = _hold(obs)
    action[0] += 0.06  # the left arm's x only
    for _ in range(30):
        obs, _, _, _, info = task_env.step(action)
    moved = obs[keys.AGENT_POS] - start
    assert abs(moved[0] - 0.06) < 0.005  # left arm (the robot at y = +0.25) followed its target
    assert start[1] > 0.2 and np.linalg.norm(moved[8:11]) < 0.003  # the right arm stayed
    assert np.allclose(obs[keys.AGENT_POS][[7, 15]], 1.0, atol=0.05)  # both grippers open
    assert info["left_ik_reached"] and info["right_ik_reached"]


def test_gripper_commands_are_per_arm(task_env):
    obs, _ = task_env.reset(seed=2)
    action = _hold(obs)
    action[15] = 1.0  # close the right gripper only
    for _ in range(15):
        obs, *_ = task_env.step(action)
    assert obs[keys.AGENT_POS][7] > 0.9 and obs[keys.AGENT_POS][15] < 0.1


def test_reset_options_and_bad_input_fail_in_one_line(task_env):
    poses = {"basket": [0.08, -0.2, BASKET_Z, 1, 0, 0, 0], "item": [0.0, 0.25, 0.8 + ITEM_HALF, 1, 0, 0, 0]}
    _, info = task_env.reset(seed=3, options={keys.OPT_OBJECT_POSES: poses})
    for name, pose in poses.items():
        assert np.allclose(info[keys.OBJECT_POSES][name], pose, atol=1e-6)
    with pytest.raises(WorkspaceError, match="basket"):
        task_env.reset(seed=3, options={keys.OPT_OBJECT_POSES: {"basket": [0.3, 0.3, BASKET_Z, 1, 0, 0, 0]}})
    task_env.reset(seed=3)
    with pytest.raises(InvalidPoseError, match="16 entries") as err:
        task_env.step(np.zeros(8))
    assert "\n" not in str(err.value)
    with pytest.raises(InvalidPoseError, match="non-finite"):
        task_env.step(np.full(16, np.nan))


def test_success_needs_the_basket_at_the_goal_and_the_item_resting_inside():
    up = np.array([1.0, 0, 0, 0])
    basket = np.array([*GOAL_XY, BASKET_Z])
    on_floor = basket + [0.0, 0.0, -BASKET_SIZE[2] / 2 + WALL + ITEM_HALF]
    assert basket_success(basket, up, on_floor)
    assert not basket_success(basket + [0.05, 0, 0], up, on_floor + [0.05, 0, 0])  # basket off the goal
    assert not basket_success(basket, up, on_floor + [0.08, 0, 0])  # item beside the basket
    assert not basket_success(basket, up, on_floor + [0, 0, 0.06])  # item still held above it
    tilted = np.array([np.cos(0.2), np.sin(0.2), 0, 0])  # 23 degrees about x
    assert not basket_success(basket, tilted, on_floor)


def test_expert_succeeds_in_the_gym_loop(env):
    expert = make_expert(env)
    for seed in (7,):
        obs, _ = env.reset(seed=seed)
        expert.reset()
        for _ in range(env.spec.max_episode_steps):
            obs, _, terminated, truncated, info = env.step(expert(obs))
            if terminated or truncated:
                break
        assert info[keys.IS_SUCCESS], seed
        assert np.linalg.norm(info[keys.OBJECT_POSES]["basket"][:2] - GOAL_XY) < 0.03


def test_missing_robosuite_is_one_line_at_make():
    code = f"import sys; sys.modules['robosuite'] = None\nimport gymnasium as gym, demogen_gym\ngym.make('{ENV_ID}')\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "DependencyNotInstalled" in last and "install the robosuite extra" in last, last
