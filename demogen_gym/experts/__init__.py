"""Layer 3, scripted experts: the privileged policies that record the source demonstrations.

They read the simulator's state; one module per task, and the collection loop
(:mod:`.collect`, :mod:`.sim_recording`).

Learned policies and the ``--policy`` loaders are in :mod:`demogen_gym.policies`.

:data:`EXPERTS` maps each env id to its scripted expert (``"module:Class"``, resolved on
first use); :func:`make_expert` builds the right one for an env.
"""

from __future__ import annotations

import importlib

import gymnasium as gym

from demogen_gym.envs.registry import ENVS
from demogen_gym.experts.base import ScriptedExpert

__all__ = ["EXPERTS", "make_expert", "ScriptedExpert"]

# A view of the one table (demogen_gym.envs.registry), kept for the modules that import it.
EXPERTS: dict[str, str] = {env_id: e.expert for env_id, e in ENVS.items() if e.expert is not None}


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
