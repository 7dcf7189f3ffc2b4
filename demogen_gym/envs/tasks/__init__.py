"""One module per DemoGen simulation task; :data:`TASKS` maps env id to its task class.

Entries are ``"module:Class"`` strings resolved on first use, as Gymnasium's entry points
are, so importing the package does not import every MetaWorld env.
"""

from __future__ import annotations

import importlib

from demogen_gym.envs.task import SawyerTask

__all__ = ["TASKS", "task_class"]

TASKS: dict[str, str] = {
    "DemoGen/PickCube-v0": "demogen_gym.envs.tasks.pick_cube:PickCube",
    "DemoGen/ButtonSmall-v0": "demogen_gym.envs.tasks.button_small:ButtonSmall",
    "DemoGen/DrawerClose-v0": "demogen_gym.envs.tasks.drawer_close:DrawerClose",
    "DemoGen/FaucetOpen-v0": "demogen_gym.envs.tasks.faucet_open:FaucetOpen",
    "DemoGen/HandlePress-v0": "demogen_gym.envs.tasks.handle_press:HandlePress",
    "DemoGen/BoxLid-v0": "demogen_gym.envs.tasks.box_lid:BoxLid",
    "DemoGen/StackCube-v0": "demogen_gym.envs.tasks.stack_cube:StackCube",
    "DemoGen/Assembly-v0": "demogen_gym.envs.tasks.assembly:Assembly",
}


def task_class(env_id: str) -> type[SawyerTask]:
    """The task class registered under ``env_id``.

    Raises:
        ValueError: if ``env_id`` is not a DemoGen MetaWorld task.
    """
    if env_id not in TASKS:
        raise ValueError(f"unknown DemoGen task {env_id!r}; known: {sorted(TASKS)}")
    module, name = TASKS[env_id].split(":")
    return getattr(importlib.import_module(module), name)
