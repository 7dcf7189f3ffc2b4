"""Policies: scripted experts (one module per task) and, later, learned policies.

:data:`EXPERTS` maps each env id to its scripted expert (``"module:Class"``, resolved on
first use); :func:`make_expert` builds the right one for an env.
"""

from __future__ import annotations

import importlib

import gymnasium as gym

from demogen_gym.policies.base import ScriptedExpert

__all__ = ["EXPERTS", "make_expert", "ScriptedExpert"]

EXPERTS: dict[str, str] = {
    "DemoGen/PickCube-v0": "demogen_gym.policies.pick_cube:PickCubeExpert",
    "DemoGen/ButtonSmall-v0": "demogen_gym.policies.button_small:ButtonSmallExpert",
    "DemoGen/DrawerClose-v0": "demogen_gym.policies.drawer_close:DrawerCloseExpert",
    "DemoGen/FaucetOpen-v0": "demogen_gym.policies.faucet_open:FaucetOpenExpert",
    "DemoGen/HandlePress-v0": "demogen_gym.policies.handle_press:HandlePressExpert",
    "DemoGen/BoxLid-v0": "demogen_gym.policies.box_lid:BoxLidExpert",
    "DemoGen/StackCube-v0": "demogen_gym.policies.stack_cube:StackCubeExpert",
    "DemoGen/Assembly-v0": "demogen_gym.policies.assembly:AssemblyExpert",
    "DemoGen/RobosuiteLift-v0": "demogen_gym.policies.robosuite_lift:RobosuiteLiftExpert",
    "DemoGen/RobosuiteStack-v0": "demogen_gym.policies.robosuite_stack:RobosuiteStackExpert",
    "DemoGen/RobosuiteNutAssembly-v0": "demogen_gym.policies.robosuite_nut_assembly:RobosuiteNutAssemblyExpert",
}


def make_expert(env: gym.Env, env_id: str | None = None) -> ScriptedExpert:
    """The scripted expert for ``env`` (looked up by ``env_id`` or the env's spec id).

    Raises:
        ValueError: if no expert is registered for the id.
    """
    env_id = env_id or (env.spec.id if env.spec is not None else None)
    if env_id not in EXPERTS:
        raise ValueError(f"no scripted expert for env id {env_id!r}; known: {sorted(EXPERTS)}")
    module, name = EXPERTS[env_id].split(":")
    return getattr(importlib.import_module(module), name)(env)
