"""Registration of the ``DemoGen/*`` ids with Gymnasium (run at package import)."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["register_envs", "METAWORLD_IDS"]

METAWORLD_IDS = {
    "DemoGen/PickCube-v0": ("pick_cube", 150),
}


def register_envs() -> None:
    """Register every DemoGen id once (idempotent)."""
    for env_id, (task, steps) in METAWORLD_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="demogen_gym.envs.factory:make_metaworld_env",
            kwargs={"task": task},
            max_episode_steps=steps,
            disable_env_checker=False,
        )
