"""Registration of the ``DemoGen/*`` ids with Gymnasium (run at package import)."""

from __future__ import annotations

import gymnasium as gym

from demogen_gym.envs.tasks import TASKS

__all__ = ["register_envs"]

_BACKENDS = ("metaworld", "mujoco")


def register_envs() -> None:
    """Register every DemoGen id once (idempotent).

    The episode limit is the task's ``max_episode_steps``; it is read from the task
    module at registration so that the two never disagree.
    """
    from demogen_gym.envs.tasks import task_class

    for env_id in TASKS:
        if env_id in gym.registry:
            continue
        try:
            steps = task_class(env_id).max_episode_steps
        except ModuleNotFoundError as err:
            if (err.name or "").split(".")[0] in _BACKENDS:  # backend not installed: its ids stay unregistered
                continue
            raise
        gym.register(
            id=env_id,
            entry_point="demogen_gym.envs.factory:make_env",
            kwargs={"task": env_id},
            max_episode_steps=steps,
        )
    from demogen_gym.envs.real_robot import register_real_robot_env
    from demogen_gym.envs.synthetic_env import register_synthetic_env

    register_synthetic_env()
    register_real_robot_env()
    try:
        from demogen_gym.envs.robosuite_env import register_robosuite_envs
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] not in _BACKENDS:
            raise
        return
    register_robosuite_envs()  # only when robosuite and mink are installed
