"""What a DemoGen task is made of, whatever simulates it.

:class:`Task` is the contract every task record derives from, one subclass per backend
(:class:`SawyerTask` here for MetaWorld's Sawyer, ``RobosuiteTask`` in
:mod:`demogen_gym.envs.robosuite_env`) and one per task below that: the paper's view of a
task — named objects with their evaluation and generation ranges, the point-cloud crop,
the reachable box of EE targets, the episode limit, the parse distance and metric — plus
the success test and the privileged state a scripted expert may read. The rest of
demogen-gym (collection, generation, evaluation, the point-cloud stack) reads only these.

A :class:`SawyerTask` ties that to the MetaWorld environment that simulates it (which
bodies are the objects, how MetaWorld's reset vector encodes their placement, how its
scene is edited). One subclass per task lives in ``demogen_gym.envs.tasks``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data.keys import PARSE_METRICS  # re-exported: what a task's parse_distance is measured to
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.exceptions import WorkspaceError
from demogen_gym.geometry.camera import CameraSpec
from demogen_gym.geometry.pointcloud import Bounds
from demogen_gym.geometry.pose import TOP_DOWN_QUAT  # re-exported: it was defined here before pose.py owned it
from demogen_gym.geometry.workspace import Workspace

if TYPE_CHECKING:
    import mujoco
    from metaworld.sawyer_xyz_env import SawyerXYZEnv

__all__ = ["PARSE_METRICS", "RANGE_NAMES", "Task", "SawyerTask", "ObjectBodies", "TOP_DOWN_QUAT", "range_name"]

RANGE_NAMES = ("evaluation", "generation")
"""The names of a task's two object ranges: where it is evaluated and where demos are generated."""


def range_name(ranges: str | None = None, workspace: str | None = None) -> str:
    """The object-range name an env keyword asks for: ``ranges``, or its former name ``workspace``.

    "Workspace" is the :class:`~demogen_gym.geometry.workspace.Workspace` itself (the object ranges);
    the keyword that picks one of a task's two is ``ranges``. ``workspace=`` still works
    (datasets recorded before the rename store it in their ``gym.make`` keywords).

    Example:
        >>> range_name(), range_name("generation"), range_name(workspace="generation")
        ('evaluation', 'generation', 'generation')

    Raises:
        TypeError: both are given, with different values.
    """
    if workspace is not None:
        if ranges is not None and ranges != workspace:
            raise TypeError(f"ranges={ranges!r} and its former name workspace={workspace!r} disagree: give one")
        ranges = workspace
    return RANGE_NAMES[0] if ranges is None else ranges


class Task(ABC):
    """The contract of a DemoGen task record, for every backend (MetaWorld, robosuite, ...).

    A backend's base class (:class:`SawyerTask`, ``RobosuiteTask``) adds what its env
    needs to build and place the scene; a task subclass sets the class attributes below
    and implements :meth:`is_success` where its backend's base does not.

    Attributes:
        env_id: the Gymnasium id (a row of :data:`~demogen_gym.envs.registry.ENVS`).
        objects: object name -> the backend's record of the simulator elements behind it,
            in label order (point label k is the k-th name).
        evaluation: the object ranges the task is evaluated on.
        generation: the (wider) object ranges demos are generated for.
        reach_low: lowest x, y, z of an EE target (m, world frame); lower ones are clipped.
        reach_high: highest x, y, z of an EE target.
        crop: the point-cloud crop (objects and the gripper, no table).
        camera: the default depth camera.
        max_episode_steps: the episode limit of the id.
        parse_distance: EE-to-object distance (m) under which the source demo is in a
            skill segment.
        parse_metric: what ``parse_distance`` is measured to: the object's first-frame
            ``"centre"`` or ``"nearest"`` point.
        state_type: the :class:`~demogen_gym.envs.privileged_state.PrivilegedState`
            (sub)class of the env's ``privileged_state()``; its fields beyond the base's are
            what :meth:`privileged_state` returns.
    """

    env_id: ClassVar[str]
    objects: ClassVar[Mapping[str, Any]]
    evaluation: ClassVar[Workspace]
    generation: ClassVar[Workspace]
    reach_low: ClassVar[tuple[float, float, float]]
    reach_high: ClassVar[tuple[float, float, float]]
    crop: ClassVar[Bounds]
    camera: ClassVar[CameraSpec] = CameraSpec()
    max_episode_steps: ClassVar[int]
    parse_distance: ClassVar[float] = 0.05
    parse_metric: ClassVar[str] = "centre"
    state_type: ClassVar[type[PrivilegedState]] = PrivilegedState

    def __init__(self) -> None:
        self.check()

    def check(self) -> None:
        """Raise if the record is incomplete or inconsistent (called by the constructor).

        Raises:
            TypeError: a required class attribute is missing.
            WorkspaceError: a range names an object the task does not have, or misses one.
            ValueError: a value is out of its domain (named in the message).
        """
        name = type(self).__name__
        required = (
            "env_id",
            "objects",
            "evaluation",
            "generation",
            "reach_low",
            "reach_high",
            "crop",
            "max_episode_steps",
        )
        missing = [a for a in required if not hasattr(self, a)]
        if missing:
            raise TypeError(f"task {name} does not set {missing}")
        for range_name in RANGE_NAMES:
            ranged = self.workspace(range_name).names
            if sorted(ranged) != sorted(self.objects):
                raise WorkspaceError(
                    f"task {name}: the {range_name} ranges are for {list(ranged)}, its objects are {list(self.objects)}"
                )
        low, high = np.asarray(self.reach_low, float), np.asarray(self.reach_high, float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(low < high):
            raise ValueError(f"task {name}: reach_low {self.reach_low} must be below reach_high {self.reach_high}")
        if self.parse_metric not in PARSE_METRICS:
            raise ValueError(f"task {name}: parse_metric must be one of {PARSE_METRICS}, got {self.parse_metric!r}")
        if not self.parse_distance > 0 or not self.max_episode_steps > 0:
            raise ValueError(
                f"task {name}: parse_distance ({self.parse_distance}) and max_episode_steps "
                f"({self.max_episode_steps}) must be positive"
            )

    @property
    def object_names(self) -> tuple[str, ...]:
        """Object names, in label order (label k is ``object_names[k - 1]``)."""
        return tuple(self.objects)

    def workspace(self, which: str) -> Workspace:
        """The object ranges named ``which``: ``"evaluation"`` or ``"generation"``."""
        if which == "evaluation":
            return self.evaluation
        if which == "generation":
            return self.generation
        raise ValueError(f"workspace must be 'evaluation' or 'generation', got {which!r}")

    @abstractmethod
    def is_success(self, sim: Any, gripper_command: float) -> bool:
        """Whether the task is solved in the simulator's current state.

        Args:
            sim: the backend's simulation object (MetaWorld's env, robosuite's env).
            gripper_command: the last gripper command (some tests need the hand open).
        """

    def privileged_state(self, sim: Any) -> dict[str, Any]:
        """The task's fields of :attr:`state_type` (sites, joints) read from ``sim``; none by default."""
        return {}


@dataclass(frozen=True)
class ObjectBodies:
    """The MuJoCo bodies behind one task object.

    Attributes:
        pose_body: body whose world pose is the object's pose.
        label_bodies: bodies whose subtrees' geoms get the object's point label.
    """

    pose_body: str
    label_bodies: tuple[str, ...]


class SawyerTask(Task):
    """Base class of the eight DemoGen tasks on MetaWorld's Sawyer (one subclass per task).

    Subclasses set the class attributes and override :meth:`rand_vec`, and where the
    task differs from MetaWorld, :meth:`edit_spec` and :meth:`is_success`.
    """

    metaworld_env: ClassVar[type[SawyerXYZEnv]]
    objects: ClassVar[dict[str, ObjectBodies]]
    hand_init: ClassVar[tuple[float, float, float]] = (0.0, 0.6, 0.2)
    reach_low: ClassVar[tuple[float, float, float]] = (-0.5, 0.40, 0.0)
    reach_high: ClassVar[tuple[float, float, float]] = (0.5, 1.0, 0.5)
    # Above the table top (z = 0) and inside the table's retaining walls (inner faces at
    # y = 0.22 and 0.98, x = +-0.68): what is left is objects and robot. The top at 0.45 m
    # keeps the gripper and wrist but drops the upper arm, whose links do not move
    # rigidly with the EE (segment-and-transform moves robot points with the EE).
    crop: ClassVar[Bounds] = Bounds((-0.6, 0.26, 0.008), (0.6, 0.975, 0.45))
    max_episode_steps: ClassVar[int] = 200

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        """Change MetaWorld's scene before it is compiled (new objects, sizes, colours)."""

    def rand_vec(self, poses: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        """MetaWorld's reset vector that places the objects at ``poses``."""
        raise NotImplementedError

    def configure(self, mw: SawyerXYZEnv) -> None:
        """Adjust a freshly built MetaWorld env (called once)."""

    def place(self, mw: SawyerXYZEnv, poses: dict[str, NDArray[np.float64]]) -> None:
        """Put the objects at ``poses`` after MetaWorld's reset: fixes what the reset vector cannot say."""

    def is_success(self, mw: SawyerXYZEnv, gripper_command: float) -> bool:
        """Whether the task is solved in the current state (MetaWorld's test by default)."""
        obs = mw._get_obs()
        _, info = mw.evaluate_state(obs, np.array([0.0, 0.0, 0.0, gripper_command]))
        return bool(info["success"])
