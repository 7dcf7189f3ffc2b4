"""DemoGen tasks on robosuite's Panda, with the same observations and actions as the MetaWorld backend.

:class:`RobosuiteTaskEnv` wraps a robosuite manipulation env (``Lift``, ``Stack``) behind
the interface of :class:`~demogen_gym.envs.metaworld_env.MetaWorldTaskEnv`: observation
``agent_pos`` + metric ``depth`` (+ ``rgb``, ``segmentation``), action = absolute EE target
pose + gripper command. The target goes through :class:`~demogen_gym.envs.ik.PoseIK` (mink) to
joint-position targets, which robosuite's ``JOINT_POSITION`` controller (absolute input,
gravity-compensated PD) tracks. The depth camera is rendered by
:class:`~demogen_gym.envs.rendering.SceneRenderer` from a camera added to robosuite's
model, not by robosuite's camera observables, so depth, intrinsics and extrinsics follow
exactly the conventions of the MetaWorld backend.

World frame = robosuite's world frame (floor at z = 0, table top at z = 0.8, Panda base
at x = -0.56 facing +x). The EE frame sits at the Panda gripper's ``grip_site`` (between
the finger pads), turned by the fixed rotation :data:`EE_FROM_SITE_QUAT` so that one
quaternion means one gripper attitude in both backends: ``TOP_DOWN_QUAT`` of
:mod:`demogen_gym.envs.task` points the fingers straight down, closing along world y, on
the Panda as on MetaWorld's Sawyer. (The site's own top-down quaternion has w = 0, where
the canonical w >= 0 sign would flip with every small tilt.)
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import mujoco
import numpy as np
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.mujoco_task_env import CAMERA_NAME, MujocoTaskEnv
from demogen_gym.envs.obstacle_geoms import add_to_mjcf
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.registry import ENVS, ids_of_backend, register_envs
from demogen_gym.envs.rendering import HIDDEN_GROUP, cheapen_visuals
from demogen_gym.envs.task import Task
from demogen_gym.generation.obstacles import Shape
from demogen_gym.geometry.camera import CameraSpec
from demogen_gym.geometry.pointcloud import Bounds
from demogen_gym.geometry.pose import (
    POS,
    QUAT,
    TOP_DOWN_QUAT,
    canonical_quat,
    quat_conjugate,
    quat_multiply,
)
from demogen_gym.geometry.workspace import ObjectRange, Workspace

if TYPE_CHECKING:
    from demogen_gym.envs.ik import IKResult, PoseIK

__all__ = [
    "CAMERA_NAME",
    "INFO_IK_ERROR",
    "INFO_IK_ORIENTATION_ERROR",
    "INFO_IK_REACHED",
    "EE_FROM_SITE_QUAT",
    "ROBOSUITE_TASKS",
    "RobosuiteLift",
    "RobosuiteObject",
    "RobosuiteStack",
    "RobosuiteTask",
    "RobosuiteTaskEnv",
    "register_robosuite_envs",
]

INFO_IK_ERROR = keys.INFO_IK_ERROR
INFO_IK_ORIENTATION_ERROR = keys.INFO_IK_ORIENTATION_ERROR
INFO_IK_REACHED = keys.INFO_IK_REACHED

_SITE_TOP_DOWN_QUAT = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])
# The Panda grip site's world orientation with the fingers pointing down and closing along y (measured).
EE_FROM_SITE_QUAT: NDArray[np.float64] = quat_multiply(quat_conjugate(_SITE_TOP_DOWN_QUAT), TOP_DOWN_QUAT)
"""Rotation from the grip site's frame to the EE frame (``ee = site ⊗ EE_FROM_SITE_QUAT``)."""
_SITE_FROM_EE_QUAT = quat_conjugate(EE_FROM_SITE_QUAT)

TABLE_TOP = 0.8
"""Height (m) of the table top in robosuite's table-top tasks."""

_ARM_JOINTS = tuple(f"robot0_joint{i}" for i in range(1, 8))
_FINGER_JOINTS = ("gripper0_right_finger_joint1", "gripper0_right_finger_joint2")
_EE_SITE = "gripper0_right_grip_site"
_FINGER_SPAN = 0.08
"""Panda finger separation (m) when fully open: each finger slides 4 cm."""


@dataclass(frozen=True)
class RobosuiteObject:
    """The MuJoCo elements behind one task object in robosuite's model.

    Attributes:
        pose_body: body whose world pose is the object's pose.
        joint: the object's free joint (placement writes its ``qpos``); None for an object
            fixed to the world (a peg), which placement moves by the body's model pose.
        label_bodies: bodies whose subtrees' geoms get the object's point label.
        half_size: box half-size (m) the object's geoms are set to; robosuite samples
            cube sizes at random, which would make the resting height vary.
    """

    pose_body: str
    joint: str | None
    label_bodies: tuple[str, ...]
    half_size: float | None = None


class RobosuiteTask(Task):
    """Base class of the robosuite task definitions (one subclass per task).

    Adds to :class:`~demogen_gym.envs.task.Task` what the robosuite env needs: the
    robosuite env to subclass and the world-fixed bodies to remove; the camera defaults
    to one opposite the robot, above robosuite's table.
    """

    robosuite_env: ClassVar[str]
    objects: ClassVar[dict[str, RobosuiteObject]]
    reach_low: ClassVar[tuple[float, float, float]] = (-0.35, -0.35, TABLE_TOP)
    reach_high: ClassVar[tuple[float, float, float]] = (0.35, 0.35, TABLE_TOP + 0.5)
    # Above the table top (0.8 x 0.8 m, top at z = 0.8); the top at 0.45 m above it keeps
    # gripper and wrist but drops most of the upper arm, as the MetaWorld crop does.
    crop: ClassVar[Bounds] = Bounds((-0.4, -0.4, TABLE_TOP + 0.008), (0.4, 0.4, TABLE_TOP + 0.45))
    # Opposite the robot, to its right and above the table, like the MetaWorld camera: sees
    # the workspace and the gripper from the side the arm does not cover.
    camera: ClassVar[CameraSpec] = CameraSpec(position=(0.5, 0.3, 1.25), lookat=(-0.08, 0.0, 0.87))
    max_episode_steps: ClassVar[int] = 150
    removed_bodies: ClassVar[tuple[str, ...]] = ()
    """World-fixed bodies of robosuite's scene that the task does not use (moved under the floor)."""

    def is_success(self, rs_env: Any, gripper_command: float = 0.0) -> bool:
        """Whether the task is solved now (robosuite's own ``_check_success``; the gripper command is unused)."""
        return bool(rs_env._check_success())


CUBE_HALF = 0.02
CUBE_YAW_LIMIT = (-np.pi, np.pi)
"""A free cube on the table may be turned any way."""


class RobosuiteLift(RobosuiteTask):
    """robosuite Lift: pick up the cube (4 cm). Ranges 30 x 30 cm (eval), 36 x 36 cm (gen), table centre.

    Success is robosuite's: the cube's centre 4 cm above the table top.
    """

    env_id = "DemoGen/RobosuiteLift-v0"
    robosuite_env = "Lift"
    objects = {"cube": RobosuiteObject("cube_main", "cube_joint0", ("cube_main",), CUBE_HALF)}
    # A free cube may be turned any way (generation's object_yaw widens yaw 0 up to it).
    evaluation = Workspace(
        (ObjectRange("cube", (0.0, 0.0), (0.30, 0.30), TABLE_TOP + CUBE_HALF, radius=0.03, yaw_limit=CUBE_YAW_LIMIT),)
    )
    generation = Workspace(
        (ObjectRange("cube", (0.0, 0.0), (0.36, 0.36), TABLE_TOP + CUBE_HALF, radius=0.03, yaw_limit=CUBE_YAW_LIMIT),)
    )
    max_episode_steps = 120


CUBE_A_HALF = 0.02
CUBE_B_HALF = 0.025
_STACK_YAW = {"yaw_limit": (-np.pi, np.pi)}
"""Both cubes are free and may be turned any way."""


class RobosuiteStack(RobosuiteTask):
    """robosuite Stack: put cube A (4 cm) on cube B (5 cm). Each 20 x 30 cm (eval), 24 x 36 cm (gen).

    Success is robosuite's: A lifted, resting on B and released.
    """

    env_id = "DemoGen/RobosuiteStack-v0"
    robosuite_env = "Stack"
    objects = {
        "cube_a": RobosuiteObject("cubeA_main", "cubeA_joint0", ("cubeA_main",), CUBE_A_HALF),
        "cube_b": RobosuiteObject("cubeB_main", "cubeB_joint0", ("cubeB_main",), CUBE_B_HALF),
    }
    evaluation = Workspace(
        (
            ObjectRange("cube_a", (-0.1, 0.0), (0.20, 0.30), TABLE_TOP + CUBE_A_HALF, radius=0.04, **_STACK_YAW),
            ObjectRange("cube_b", (0.1, 0.0), (0.20, 0.30), TABLE_TOP + CUBE_B_HALF, radius=0.04, **_STACK_YAW),
        )
    )
    generation = Workspace(
        (
            ObjectRange("cube_a", (-0.1, 0.0), (0.24, 0.36), TABLE_TOP + CUBE_A_HALF, radius=0.04, **_STACK_YAW),
            ObjectRange("cube_b", (0.1, 0.0), (0.24, 0.36), TABLE_TOP + CUBE_B_HALF, radius=0.04, **_STACK_YAW),
        )
    )
    max_episode_steps = 200


NUT_TABLE_TOP = 0.82
"""Table-top height (m) of robosuite's NutAssembly scene (2 cm above the other tasks')."""
NUT_HANDLE_OFFSET = 0.054
"""Distance (m) from the square nut's centre to its handle's centre, along the nut's x axis."""
NUT_REST_Z = NUT_TABLE_TOP + 0.01
"""Height of the square nut's centre lying flat on the table (the ring is 2 cm thick)."""
_HANDLE_LEFT = (float(np.sqrt(0.5)), 0.0, 0.0, float(np.sqrt(0.5)))
# Nominal nut orientation: yawed 90° so the handle points to +y, across the robot's reach
# rather than away from it (pointing +x put the placement beyond the Panda's reach).
PEG_Z = 0.85
"""Height of the square peg's body frame (its 20 cm box's centre; robosuite's fixed value)."""
PEG_TOP = PEG_Z + 0.1
"""Height of the square peg's top (13 cm above the table)."""


class RobosuiteNutAssembly(RobosuiteTask):
    """robosuite NutAssemblySquare: put the square nut over the square peg.

    Two objects, both placed per episode: the nut (x-y 16 x 16 cm, yaw ±30° about a handle
    pointing +y for evaluation; 20 x 20 cm, ±36° for generation) and the peg (16 x 16 / 20 x 20 cm, no yaw; robosuite
    fixes it, the task moves it by its model pose). The round nut and round peg of
    robosuite's scene are removed. The peg's 6.75 mm clearance each side of the nut's hole
    makes the placement the precision stage; the nut's yaw makes the grasp an orientation
    adaptation. Success is robosuite's: the nut's centre within 3 cm of the peg's axis,
    below 5 cm above the table (robosuite's table top here is at 0.82 m), and the gripper
    away from it.
    """

    env_id = "DemoGen/RobosuiteNutAssembly-v0"
    robosuite_env = "NutAssemblySquare"
    objects = {
        "nut": RobosuiteObject("SquareNut_main", "SquareNut_joint0", ("SquareNut_main",)),
        "peg": RobosuiteObject("peg1", None, ("peg1",)),
    }
    evaluation = Workspace(
        (
            ObjectRange("nut", (-0.10, 0.10), (0.16, 0.16), NUT_REST_Z, _HANDLE_LEFT, (-np.pi / 6, np.pi / 6), 0.09),
            ObjectRange("peg", (0.06, -0.10), (0.16, 0.16), PEG_Z, radius=0.03),
        )
    )
    generation = Workspace(
        (
            ObjectRange("nut", (-0.10, 0.10), (0.20, 0.20), NUT_REST_Z, _HANDLE_LEFT, (-np.pi / 5, np.pi / 5), 0.09),
            ObjectRange("peg", (0.06, -0.10), (0.20, 0.20), PEG_Z, radius=0.03),
        )
    )
    removed_bodies = ("peg2",)
    # The handle is 5.4 cm from the ring's centre, the grasp is 5 cm above the peg's top:
    # nearest first-frame points, not centres, say when the EE is at each object.
    parse_distance = 0.07
    parse_metric = "nearest"
    reach_low = (-0.35, -0.35, NUT_TABLE_TOP)
    crop = Bounds((-0.4, -0.4, NUT_TABLE_TOP + 0.008), (0.4, 0.4, NUT_TABLE_TOP + 0.45))
    max_episode_steps = 250


# A view of the one table (demogen_gym.envs.registry): its robosuite rows name classes of this module.
ROBOSUITE_TASKS: dict[str, type[RobosuiteTask]] = {
    env_id: globals()[ENVS[env_id].task.split(":")[1]]  # type: ignore[union-attr]
    for env_id in ids_of_backend("robosuite")
}
"""The robosuite task classes by env id."""


# What every robosuite env of this package is built with: no robosuite cameras or renderers
# (we render ourselves: the SceneRenderer of MujocoTaskEnv is the env's only GL context, freed
# in its own context whenever the env goes, which robosuite's MjRenderContext.__del__ does not
# do); no hard reset, so the model — and the renderer and IK built on it — live as long as the
# env; no joint noise at reset (it draws from numpy's global RNG, which breaks seeding); no
# episode end of robosuite's own (the wrappers' TimeLimit decides).
_ROBOSUITE_KWARGS: dict[str, Any] = {
    "has_renderer": False,
    "has_offscreen_renderer": False,
    "use_camera_obs": False,
    "hard_reset": False,
    "initialization_noise": None,
    "ignore_done": True,
    "horizon": 10**9,
}


def _adopt_model(rs: Any, camera: CameraSpec) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The raw MuJoCo model and data of robosuite env ``rs``, readied for this package's camera.

    The offscreen buffer fits the camera; the visuals are cheapened; only robosuite's visual
    meshes (group 1) are drawn, as a real camera sees them, not the coarser collision geoms
    (group 0) nor its EE-target markers (group 2). Geom groups only matter to rendering;
    physics uses contype/conaffinity.
    """
    model: mujoco.MjModel = rs.sim.model._model
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, camera.width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, camera.height)
    cheapen_visuals(model)
    model.geom_group[model.geom_group != 1] = HIDDEN_GROUP
    return model, rs.sim.data._data


def _site_ee_pose(ik: PoseIK, data: mujoco.MjData) -> NDArray[np.float64]:
    """The EE pose 7-vector of a Panda grip site: its position, the EE frame's orientation."""
    site = ik.frame_pose(data)
    return np.concatenate([site[POS], canonical_quat(quat_multiply(site[QUAT], EE_FROM_SITE_QUAT))])


def _finger_opening(data: mujoco.MjData, finger_adr: Sequence[int]) -> float:
    """A Panda gripper's finger separation normalised to [0, 1] (1 = fully open)."""
    q1, q2 = data.qpos[finger_adr]
    return float(np.clip((q1 - q2) / _FINGER_SPAN, 0.0, 1.0))


def _controller_config(kp: float) -> dict[str, Any]:
    """The BASIC composite config of robosuite with an absolute joint-position arm controller."""
    from robosuite.controllers import load_composite_controller_config

    cfg = load_composite_controller_config(controller="BASIC", robot="Panda")
    gripper = cfg["body_parts"]["right"].get("gripper", {"type": "GRIP"})
    # Input and output ranges wide open: the targets are absolute joint angles that the
    # IK already keeps inside the joint limits; robosuite would otherwise clip them to [-1, 1].
    cfg["body_parts"]["right"] = {
        "type": "JOINT_POSITION",
        "input_type": "absolute",
        "input_max": 2 * np.pi,
        "input_min": -2 * np.pi,
        "output_max": 2 * np.pi,
        "output_min": -2 * np.pi,
        "kp": kp,
        "damping_ratio": 1.0,
        "impedance_mode": "fixed",
        "kp_limits": [0, 1000],
        "damping_ratio_limits": [0, 10],
        "qpos_limits": None,
        "interpolation": None,
        "ramp_ratio": 0.2,
        "gripper": gripper,
    }
    return cfg


def _robosuite_subclass(task: RobosuiteTask, camera: CameraSpec, obstacles: tuple[Shape, ...] = ()) -> type:
    """A subclass of the task's robosuite env whose model has our camera, fixed-size objects and obstacles."""
    from robosuite.environments.base import REGISTERED_ENVS

    base = REGISTERED_ENVS[task.robosuite_env]

    def _load_model(self: Any) -> None:
        base._load_model(self)
        self.model.worldbody.append(
            ET.Element(
                "camera",
                name=CAMERA_NAME,
                pos=" ".join(f"{v:.6f}" for v in camera.position),
                quat=" ".join(f"{v:.9f}" for v in camera.quat_mujoco),
                fovy=f"{camera.fovy}",
            )
        )
        for obj in task.objects.values():
            if obj.half_size is None:
                continue
            body = self.model.worldbody.find(f".//body[@name='{obj.pose_body}']")
            for geom in body.iter("geom"):
                if geom.get("type", "box") == "box":
                    geom.set("size", " ".join([f"{obj.half_size}"] * 3))
        add_to_mjcf(self.model.worldbody, self.model.asset, obstacles, group=1)  # group 1: rendered

    # The metaclass registers every subclass by name; a private name keeps robosuite's own.
    return type(f"_DemoGen{base.__name__}", (base,), {"_load_model": _load_model})


class _ControlLoop:
    """robosuite's control loop for one env step, less what DemoGen does not use.

    ``robosuite``'s ``step`` runs, for each of its 25 physics substeps, the composite
    controller's Python (origin poses, EE Jacobians, velocities, the mass matrix of the
    gripper, action-limit arrays rebuilt three times), updates every observable, and at
    the end computes a reward and an observation dict: 55 % of a Lift step (profiled), though
    the env reads none of it. Here the first substep is robosuite's own (``_pre_action``
    with ``policy_step=True``: goals, proprioceptive buffers, both parts' controls); the
    others compute only what changes there, the arm's torques, with robosuite's
    arithmetic operation for operation (the gripper's command is constant within a step,
    and already in ``ctrl``). The physics is bit for bit that of ``robosuite``'s ``step``
    (tested); robosuite's observables, reward and ``done`` are not updated.

    Only for the configuration it reproduces (one robot, robosuite's lite physics, an
    absolute fixed-impedance joint-position arm and a simple gripper, neither
    interpolated, no viewer): :meth:`applies` says whether ``rs`` has it.
    """

    def __init__(self, rs: Any) -> None:
        self._rs = rs
        robot = rs.robots[0]
        self._arm_name = robot.arms[0]
        self._actuators = np.asarray(robot._ref_actuators_indexes_dict[self._arm_name])
        model = rs.sim.model._model
        self._low = model.actuator_ctrlrange[self._actuators, 0]
        self._high = model.actuator_ctrlrange[self._actuators, 1]
        self._substeps = int(rs.control_timestep / rs.model_timestep)
        self._full_mass = np.zeros((model.nv, model.nv))

    @staticmethod
    def applies(rs: Any) -> bool:
        """Whether ``rs`` is configured as this loop assumes (else use ``rs.step``)."""
        from robosuite.controllers.parts.generic.joint_pos import JointPositionController
        from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController

        if len(rs.robots) != 1 or not rs.lite_physics or rs.viewer is not None or rs.has_renderer:
            return False
        robot = rs.robots[0]
        parts = robot.part_controllers
        if len(robot.arms) != 1 or set(parts) != {robot.arms[0], robot.get_gripper_name(robot.arms[0])}:
            return False
        arm, gripper = parts[robot.arms[0]], parts[robot.get_gripper_name(robot.arms[0])]
        return (
            type(arm) is JointPositionController
            and arm.input_type == "absolute"
            and arm.impedance_mode == "fixed"
            and arm.interpolator is None
            and type(gripper) is SimpleGripController
            and gripper.interpolator is None
            and all(robot._enabled_parts.get(name, False) for name in parts)
        )

    def step(self, action: NDArray[np.float64], after_substep: Callable[[], None] | None = None) -> None:
        """Advance the simulation by one control step under ``action`` (arm joint targets, gripper).

        ``after_substep`` is called after every physics substep (the obstacle contact count).
        """
        rs = self._rs
        # Looked up every step: robosuite's reset builds new controllers.
        arm = rs.robots[0].part_controllers[self._arm_name]
        model, data = rs.sim.model._model, rs.sim.data._data
        qpos_index, qvel_index = arm.qpos_index, arm.qvel_index
        full_mass, actuators, low, high = self._full_mass, self._actuators, self._low, self._high
        rs.timestep += 1
        for i in range(self._substeps):
            mujoco.mj_step1(model, data)
            if i == 0:
                rs._pre_action(action, policy_step=True)
                goal, kp, kd = np.array(arm.goal_qpos), np.array(arm.kp), arm.kd  # fixed within the step
            else:
                # JointPositionController.update + run_controller in the same operations (so
                # the same rounding): PD on the joint error, times the arm's mass matrix, plus
                # the bias forces; then robot.control's clip to ctrlrange. The mass matrix is
                # indexed as robosuite does: that gives a Fortran-ordered block, and np.dot
                # rounds differently on a C-ordered one.
                mujoco.mj_fullM(model, full_mass, data.qM)
                mass_matrix = full_mass[qvel_index, :][:, qvel_index]
                desired_torque = (goal - data.qpos[qpos_index]) * kp + (-data.qvel[qvel_index]) * kd
                torques = np.dot(mass_matrix, desired_torque) + data.qfrc_bias[qvel_index]
                arm.torques = torques
                data.ctrl[actuators] = np.minimum(np.maximum(torques, low), high)  # np.clip, less its overhead
            mujoco.mj_step2(model, data)
            if after_substep is not None:
                after_substep()
        rs.cur_time += rs.control_timestep


class RobosuiteTaskEnv(MujocoTaskEnv):
    """A DemoGen task on robosuite's Panda with absolute EE-pose actions.

    Observation (``Dict``): ``agent_pos`` ``(8,)`` float32 (EE position, EE quaternion
    w,x,y,z, gripper opening in [0, 1]) and ``depth`` ``(H, W)`` float32 metres; with
    ``rgb=True`` also ``rgb`` ``(H, W, 3)`` uint8, with ``labels=True`` also
    ``segmentation`` ``(H, W)`` int32 (0 robot/other, k for ``object_names[k - 1]``).

    Action: ``Box(8,)`` float32 — EE target position (clipped to the reachable box,
    ``info["action_clipped"]`` says when), target quaternion (normalised; all zeros keeps
    the previous one), gripper command in [-1, 1] (+1 closes).

    Info (always): ``is_success`` (bool, robosuite's ``_check_success``), ``object_poses``
    ({name: 7-vector}), ``action_clipped`` (bool), ``ik_error`` (m), ``ik_orientation_error``
    (rad) and ``ik_reached`` (bool) of the last IK solve (0, 0, True at reset).

    Reset options: ``{"object_poses": {name: [x, y, z, qw, qx, qy, qz]}}`` as in the MetaWorld
    backend, validated by the task's workspace.

    Args:
        task: the task definition.
        ranges: ``"evaluation"`` (default) or ``"generation"``: which of the task's object ranges.
        camera: the depth camera's placement and resolution (the task's by default).
        rgb: also render colour.
        labels: also render per-pixel object labels.
        terminate_on_success: end the episode at the first successful step.
        render_mode: ``"rgb_array"`` or ``"depth_array"`` for :meth:`render`.
        control_freq: control steps per simulated second.
        kp: stiffness of robosuite's joint-position controller.
        ik_iterations: IK iterations per step at most.
        show_arm: let the camera see the Panda's links before link 7 (by default only
            link 7, the hand and the fingers are seen; see
            :func:`~demogen_gym.envs.rendering.hide_arm`).
        obstacles: static obstacle shapes (see :class:`~demogen_gym.envs.mujoco_task_env.MujocoTaskEnv`).
        workspace: the former name of ``ranges`` (still accepted).

    Attributes:
        render_observations: when False, observations carry no image (depth at its
            maximum) — for rollouts that only need the privileged state.
        ik: the :class:`~demogen_gym.envs.ik.PoseIK` that maps grip-site targets to joint targets.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 20}

    task: RobosuiteTask
    hidden_arm = ("robot0_base", "robot0_link7")

    def __init__(
        self,
        task: RobosuiteTask,
        ranges: str | None = None,
        camera: CameraSpec | None = None,
        rgb: bool = False,
        labels: bool = False,
        terminate_on_success: bool = True,
        render_mode: str | None = None,
        control_freq: int = 20,
        kp: float = 300.0,
        ik_iterations: int = 20,
        show_arm: bool = False,
        obstacles: str | Sequence[Mapping[str, Any]] | None = None,
        workspace: str | None = None,
    ) -> None:
        self.metadata = {**self.metadata, "render_fps": control_freq}
        self._control_freq = control_freq
        self._kp = kp
        self._ik_iterations = ik_iterations
        super().__init__(
            task, ranges, camera, rgb, labels, terminate_on_success, render_mode, show_arm, obstacles, workspace
        )

    def _build_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        cls = _robosuite_subclass(self.task, self.camera, self.obstacles)
        self._rs = cls(
            robots="Panda",
            controller_configs=_controller_config(self._kp),
            use_object_obs=False,
            reward_shaping=False,
            control_freq=self._control_freq,
            **_ROBOSUITE_KWARGS,
        )
        return _adopt_model(self._rs, self.camera)

    def _finish_build(self) -> None:
        # Imported here: this module must import (for registration) without mink installed.
        from demogen_gym.envs.ik import PoseIK

        task = self.task
        self.ik = PoseIK(self.model, _EE_SITE, "site", _ARM_JOINTS, max_iterations=self._ik_iterations)
        self._site_id = self.model.site(_EE_SITE).id
        self._finger_adr = [int(self.model.joint(j).qposadr[0]) for j in _FINGER_JOINTS]
        free = {name: o for name, o in task.objects.items() if o.joint is not None}
        self._object_qpos = {name: int(self.model.joint(o.joint).qposadr[0]) for name, o in free.items()}
        self._object_qvel = {name: int(self.model.joint(o.joint).dofadr[0]) for name, o in free.items()}
        for name, o in task.objects.items():
            if o.joint is None and self.model.body(o.pose_body).parentid[0] != 0:
                raise ValueError(f"object {name!r}: body {o.pose_body!r} has no joint and is not a child of the world")
        for body in task.removed_bodies:
            # Under the floor: out of the camera's view and the crop; world-fixed bodies do not collide.
            self.model.body_pos[self.model.body(body).id] = (0.0, 0.0, -1.0)
        self._control_loop = _ControlLoop(self._rs) if _ControlLoop.applies(self._rs) else None
        self._joint_targets: NDArray[np.float64] | None = None

    # --- state readers --------------------------------------------------------------
    def ee_pose(self) -> NDArray[np.float64]:
        """Current EE pose 7-vector in the world frame (grip site position, EE-frame orientation)."""
        return _site_ee_pose(self.ik, self.data)

    def gripper_opening(self) -> float:
        """Finger separation normalised to [0, 1] (1 = fully open)."""
        return _finger_opening(self.data, self._finger_adr)

    def privileged_state(self) -> PrivilegedState:
        """Simulator state for scripted experts: object poses, EE pose, gripper opening (the task's ``state_type``)."""
        return self.task.state_type(
            object_poses=self.object_poses(),
            ee_pose=self.ee_pose(),
            gripper_opening=self.gripper_opening(),
            **self.task.privileged_state(self._rs),
        )

    # --- gym API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._episode_over = False
        poses = self._reset_poses(options)
        self._rs.reset()
        for name, pose in poses.items():
            if name not in self._object_qpos:  # world-fixed: the model pose is the pose
                b = self._pose_body_ids[name]
                self.model.body_pos[b] = pose[POS]
                self.model.body_quat[b] = pose[QUAT]
                continue
            a, v = self._object_qpos[name], self._object_qvel[name]
            self.data.qpos[a : a + 7] = pose
            self.data.qvel[v : v + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._target_quat = np.asarray(TOP_DOWN_QUAT)
        self._joint_targets = None
        self._gripper_command = -1.0
        self._obstacle_step_start()
        info = self._info(clipped=False)
        info.update({INFO_IK_ERROR: 0.0, INFO_IK_ORIENTATION_ERROR: 0.0, INFO_IK_REACHED: True})
        return self._observe(), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        self._check_running()
        pos, clipped = self._parse_action(action)
        target = np.concatenate([pos, self._target_quat])
        site_target = np.concatenate([pos, quat_multiply(self._target_quat, _SITE_FROM_EE_QUAT)])
        # The orientation error is the same for site and EE frames (one fixed rotation apart).
        # Warm-started from the previous solution: successive targets give a smooth joint
        # path, and the arm's tracking lag does not feed back into the targets.
        result: IKResult = self.ik.solve(self.data, site_target, initial=self._joint_targets)
        self._joint_targets = result.joint_targets
        rs_action = np.concatenate([result.joint_targets, [self._gripper_command]])
        if self._control_loop is not None:
            self._obstacle_step_start()
            self._control_loop.step(rs_action, after_substep=self._obstacle_substep)
        else:
            self._obstacle_step_start()  # robosuite's own loop: the contacts at the step's end only
            self._rs.step(rs_action)
            self._obstacle_substep()
        info = self._info(clipped=clipped)
        info[keys.EE_TARGET] = target
        info[INFO_IK_ERROR] = result.position_error
        info[INFO_IK_ORIENTATION_ERROR] = result.orientation_error
        info[INFO_IK_REACHED] = result.reached
        return self._step_result(info)

    def _close_backend(self) -> None:
        self._rs.close()

    # --- helpers ------------------------------------------------------------------
    def _info(self, clipped: bool) -> dict[str, Any]:
        return {
            keys.IS_SUCCESS: self.task.is_success(self._rs),
            keys.OBJECT_POSES: self.object_poses(),
            keys.ACTION_CLIPPED: clipped,
            keys.INFO_OBSTACLE_CONTACTS: self.obstacle_contacts,
        }


def register_robosuite_envs() -> None:
    """Register the ``DemoGen/Robosuite*-v0`` ids (idempotent; package import already does)."""
    register_envs(ids_of_backend("robosuite"))
