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


def check_env_without_warnings(env, skip_render_check=True):
    """gymnasium's ``check_env``, failing on any warning but the two expected ones.

    Expected: the wrapped-env notice, and the advice to normalise Box actions (ours are
    absolute EE poses in metres by design: the paper's IK + absolute targets).
    """
    import warnings

    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=skip_render_check)
    expected = ("different from the unwrapped", "symmetric and normalized space")
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in expected)]
    assert not unexpected, unexpected
