import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import pytest

import demogen_gym  # noqa: F401
from demogen_gym.envs.tasks import TASKS

ENV_IDS = sorted(k for k in gym.registry if k.startswith("DemoGen/") and k in TASKS)


@pytest.fixture(scope="session")
def tiny_dp3():
    """``tiny_dp3(**overrides)``: the cpu DP3 preset made small enough that a few hundred steps take seconds."""
    from demogen_gym.policies.dp3 import get_config

    tiny = dict(
        down_dims=(16, 32),
        encoder_channels=(16, 32),
        encoder_output_dim=16,
        state_mlp_dims=(16,),
        diffusion_step_embed_dim=16,
        batch_size=16,
        lr_warmup_steps=5,
    )
    return lambda **overrides: get_config("cpu", **{**tiny, **overrides})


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
