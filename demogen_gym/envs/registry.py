"""The one table of ``DemoGen/*`` ids: task, expert, backend and episode limit per id.

Every id is registered with Gymnasium at package import, whether or not its backend is
installed, from string entry points only (as ``gymnasium/envs/__init__.py`` does), so
``import demogen_gym`` loads no simulator and no torch. A missing backend is reported
when the env is made, by :func:`require_backend`, as one
:class:`gymnasium.error.DependencyNotInstalled` line naming the extra to install.

The other id tables (``envs.tasks.TASKS``, ``envs.robosuite_env.ROBOSUITE_TASKS``,
``policies.EXPERTS``) are views of :data:`ENVS`.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
from gymnasium.error import DependencyNotInstalled

from demogen_gym.data import keys
from demogen_gym.geometry.pointcloud import Bounds

__all__ = [
    "BACKENDS",
    "env_crop",
    "ENVS",
    "Backend",
    "EnvEntry",
    "backend_missing",
    "ids_of_backend",
    "register_envs",
    "require_backend",
    "resolve",
]

_MAKE_ENV = "demogen_gym.envs.factory:make_env"


@dataclass(frozen=True)
class Backend:
    """A simulator backend: the modules it needs and the pip extra that installs them.

    Attributes:
        name: ``"metaworld"`` or ``"robosuite"``.
        modules: top-level modules that must be importable.
        extra: the ``demogen-gym[...]`` extra that installs them.
    """

    name: str
    modules: tuple[str, ...]
    extra: str


BACKENDS: dict[str, Backend] = {
    "metaworld": Backend("metaworld", ("metaworld", "mujoco"), "metaworld"),
    # mink: the robosuite envs drive the arm with their own IK (demogen_gym.envs.ik).
    "robosuite": Backend("robosuite", ("robosuite", "mink", "mujoco"), "robosuite"),
    "gymnasium_robotics": Backend("gymnasium_robotics", ("gymnasium_robotics", "mujoco"), "robotics"),
    # Two robosuite Pandas (envs.bimanual_env): its own env class, not RobosuiteTaskEnv.
    "robosuite_bimanual": Backend("robosuite_bimanual", ("robosuite", "mink", "mujoco"), "robosuite"),
}


@dataclass(frozen=True)
class EnvEntry:
    """One registered id.

    Attributes:
        env_id: the Gymnasium id.
        entry_point: ``"module:callable"`` that ``gym.make`` calls.
        backend: key of :data:`BACKENDS`, or None (no simulator: synthetic, real robot).
        task: ``"module:Class"`` of the task record, or None.
        expert: ``"module:Class"`` of the scripted expert, or None.
        max_episode_steps: the episode limit (equal to the task's ``max_episode_steps``,
            which a test checks), or None for no limit.
    """

    env_id: str
    entry_point: str
    backend: str | None = None
    task: str | None = None
    expert: str | None = None
    max_episode_steps: int | None = None

    @property
    def kwargs(self) -> dict[str, str]:
        """Keyword arguments the id passes to its entry point."""
        return {"task": self.env_id} if self.entry_point == _MAKE_ENV else {}


def _sim(name: str, module: str, backend: str, steps: int) -> EnvEntry:
    """A simulated task row: ``DemoGen/<name>-v0``, its task class ``<name>`` and expert ``<name>Expert``."""
    task_module = f"demogen_gym.envs.tasks.{module}" if backend == "metaworld" else "demogen_gym.envs.robosuite_env"
    return EnvEntry(
        env_id=f"DemoGen/{name}-v0",
        entry_point=_MAKE_ENV,
        backend=backend,
        task=f"{task_module}:{name}",
        expert=f"demogen_gym.experts.{module}:{name}Expert",
        max_episode_steps=steps,
    )


ENVS: dict[str, EnvEntry] = {
    e.env_id: e
    for e in (
        _sim("PickCube", "pick_cube", "metaworld", 150),
        _sim("ButtonSmall", "button_small", "metaworld", 120),
        _sim("DrawerClose", "drawer_close", "metaworld", 120),
        _sim("FaucetOpen", "faucet_open", "metaworld", 160),
        _sim("HandlePress", "handle_press", "metaworld", 120),
        _sim("BoxLid", "box_lid", "metaworld", 200),
        _sim("StackCube", "stack_cube", "metaworld", 200),
        _sim("Assembly", "assembly", "metaworld", 250),
        _sim("RobosuiteLift", "robosuite_lift", "robosuite", 120),
        _sim("RobosuiteStack", "robosuite_stack", "robosuite", 200),
        _sim("RobosuiteNutAssembly", "robosuite_nut_assembly", "robosuite", 250),
        # The Adroit hand (31-D actions: hand-base pose + 24 joint targets); make_env builds it.
        EnvEntry(
            "DemoGen/AdroitRelocate-v0",
            _MAKE_ENV,
            "gymnasium_robotics",
            "demogen_gym.envs.adroit_env:AdroitRelocate",
            "demogen_gym.experts.adroit_relocate:AdroitRelocateExpert",
            250,
        ),
        # Two arms (16-D actions: left EE pose + gripper, right EE pose + gripper); make_env builds it.
        EnvEntry(
            "DemoGen/BimanualBasket-v0",
            _MAKE_ENV,
            "robosuite_bimanual",
            "demogen_gym.envs.bimanual_env:BimanualBasket",
            "demogen_gym.experts.bimanual_basket:BimanualBasketExpert",
            250,
        ),
        # Episodes end when their recorded steps run out: no step limit.
        EnvEntry(keys.SYNTHETIC_ENV_ID, "demogen_gym.envs.synthetic_env:SyntheticDemoEnv"),
        # No step limit either; pass ``max_episode_steps`` to ``gym.make``.
        EnvEntry(keys.REAL_ROBOT_ENV_ID, "demogen_gym.envs.real_robot:make_real_robot_env"),
    )
}
"""Every ``DemoGen/*`` id, in registration order."""


def ids_of_backend(backend: str) -> tuple[str, ...]:
    """The ids simulated by ``backend``, in table order."""
    return tuple(e.env_id for e in ENVS.values() if e.backend == backend)


def resolve(ref: str) -> type:
    """The object named by a ``"module:Name"`` string (imports the module)."""
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


def backend_missing(env_id: str) -> str | None:
    """The first module ``env_id``'s backend needs that is not installed, or None.

    ``find_spec``, not import: it answers without paying for (or printing) a simulator's
    import, and a module blocked with ``sys.modules[name] = None`` counts as missing.
    """
    entry = ENVS.get(env_id)
    if entry is None or entry.backend is None:
        return None
    for module in BACKENDS[entry.backend].modules:
        try:
            if importlib.util.find_spec(module) is None:
                return module
        except ValueError:  # a module in sys.modules without a spec
            return module
    return None


def require_backend(env_id: str) -> None:
    """Raise if ``env_id``'s simulator backend is not installed.

    Raises:
        DependencyNotInstalled: one line naming the missing module and the extra.
    """
    missing = backend_missing(env_id)
    if missing is not None:
        extra = BACKENDS[ENVS[env_id].backend].extra  # type: ignore[index]
        raise DependencyNotInstalled(
            f"{env_id} needs {missing!r}, which is not installed: "
            f"install the {extra} extra: pip install demogen-gym[{extra}]"
        )


def register_envs(env_ids: Iterable[str] | None = None) -> None:
    """Register ``env_ids`` (every id in :data:`ENVS` by default) with Gymnasium; idempotent."""
    for env_id in ENVS if env_ids is None else env_ids:
        if env_id in gym.registry:
            continue
        entry = ENVS[env_id]
        gym.register(
            id=entry.env_id,
            entry_point=entry.entry_point,
            kwargs=entry.kwargs,
            max_episode_steps=entry.max_episode_steps,
        )


def env_crop(env_id: str, env_kwargs: Mapping[str, Any]) -> Bounds | None:
    """The point-cloud crop of a dataset's env (its ``crop`` kwarg or its task's), None if unknown here."""
    crop = env_kwargs.get("crop")
    if crop is not None:
        return Bounds(tuple(crop[0]), tuple(crop[1]))
    entry = ENVS.get(env_id)
    if entry is None or entry.task is None:
        return None
    try:
        return resolve(entry.task).crop
    except ImportError:  # the task's simulator is not installed: no crop known
        return None
