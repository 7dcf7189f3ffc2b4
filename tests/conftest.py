import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import pytest

import demogen_gym  # noqa: F401
from demogen_gym.envs.tasks import TASKS

ENV_IDS = sorted(k for k in gym.registry if k.startswith("DemoGen/") and k in TASKS)


@pytest.fixture
def make_env():
    """gym.make that closes every env it made at teardown (EGL needs renderer.close())."""
    made = []

    def _make(env_id, **kwargs):
        env = gym.make(env_id, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()
