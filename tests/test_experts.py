"""Scripted experts succeed (>= 90 % here; the 50-seed figures are in benchmarks/RESULTS.md)."""

import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.experts import EXPERTS, make_expert
from tests.conftest import ENV_IDS

SEEDS = range(100, 110)


def test_every_task_has_an_expert():
    assert set(ENV_IDS) <= set(EXPERTS)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_expert_success_rate(env_id, make_env):
    env = make_env(env_id)
    expert = make_expert(env)
    wins, lengths = 0, []
    for seed in SEEDS:
        obs, info = env.reset(seed=seed)
        expert.reset()
        steps = 0
        for _ in range(env.spec.max_episode_steps):
            steps += 1
            action = expert(obs)
            assert action.shape == (8,) and action.dtype == np.float32 and np.all(np.isfinite(action))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        wins += info[keys.IS_SUCCESS]
        lengths.append(steps)
    assert wins >= 0.9 * len(SEEDS), f"{env_id}: {wins}/{len(SEEDS)} (lengths {lengths})"


def test_make_expert_rejects_unknown_ids(make_env):
    env = make_env(ENV_IDS[0])
    with pytest.raises(ValueError, match="no scripted expert for env id 'Nope-v0'"):
        make_expert(env, "Nope-v0")


@pytest.mark.parametrize("env_id", ["DemoGen/PickCube-v0", "DemoGen/RobosuiteLift-v0"])
def test_sim_envs_refuse_a_step_after_termination(env_id, make_env):
    """As the real robot and the synthetic env: after a terminating step, step() needs a reset()."""
    from gymnasium.error import ResetNeeded

    env = make_env(env_id)
    expert = make_expert(env)
    obs, _ = env.reset(seed=0)
    expert.reset()
    for _ in range(env.spec.max_episode_steps):
        obs, _, terminated, truncated, _ = env.step(expert(obs))
        if terminated or truncated:
            break
    assert terminated, "the expert succeeds on seed 0 and success terminates the episode"
    with pytest.raises(ResetNeeded, match="call reset"):
        env.step(expert(obs))
    obs, _ = env.reset(seed=1)
    env.step(expert(obs))  # a reset starts a new episode
