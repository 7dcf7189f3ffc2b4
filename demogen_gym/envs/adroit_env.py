"""DemoGen's dexterous-hand task on gymnasium-robotics' Adroit hand: ``DemoGen/AdroitRelocate-v0``.

:class:`AdroitRelocateEnv` builds gymnasium-robotics' ``AdroitHandRelocate`` scene (the
24-DoF Adroit/Shadow hand with wrist on a 6-DoF base: slides ARTx/y/z then hinges
ARRx/y/z) through ``mujoco.MjSpec``, adds DemoGen's depth camera and a visible goal
ball, and exposes the interface of the other DemoGen backends:

* **Action** ``(31,)``: the absolute *hand-base pose* ``[x, y, z, qw, qx, qy, qz]`` (the
  palm frame, below) followed by the 24 absolute hand joint targets (wrist WRJ1, WRJ0,
  then the fingers in gymnasium-robotics' actuator order, radians). The pose is converted
  in closed form to the six base joints' targets (:meth:`AdroitRelocateEnv.base_targets`)
  and clipped to their ranges (``info["action_clipped"]`` says when). This is the paper's
  dexterous-hand rule made concrete: generation transforms the base pose with the
  object, the finger joints are copied.
* **Observation**: ``agent_pos`` ``(31,)`` — the measured hand-base pose and the 24 hand
  joint angles — and the camera's ``depth`` (``rgb``, ``segmentation`` on request) for
  the point-cloud wrappers; labels: 1 the ball, 2 the goal marker, 0 the hand.
* **Objects**: ``ball`` (resting on the table) and ``goal`` (a floating marker the ball
  must be brought to; it has no collision). Success: the ball's centre within
  :data:`SUCCESS_DISTANCE` of the goal's.

The hand-base frame is rigid with the forearm (the body the six base joints move): placed
where the palm's grasp site ``S_grasp`` is with the wrist straight, and turned so that its
quaternion is ``(1, 0, 0, 0)`` with the base's hinges at 0 (the forearm's own quaternion
has w ~ 0 there, where the canonical w >= 0 sign would flip with every small turn).
Everything the camera sees of the robot moves rigidly with this frame or by the copied
finger joints, so no link is hidden (``show_arm`` changes nothing here).

Two changes to gymnasium-robotics' physics, both what a real arm's controller gives: the
base actuators become true position servos (gymnasium-robotics' ``gain 500, bias -200``
settle at 2.5x the command, sagging tens of centimetres under the hand's 4 kg), and the
forearm and hand are gravity-compensated. The finger and wrist servos are
gymnasium-robotics' own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import mujoco
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from demogen_gym.data import keys
from demogen_gym.data.layout import DEXTEROUS_HAND, Layout
from demogen_gym.envs.mujoco_task_env import CAMERA_NAME, MujocoTaskEnv
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.rendering import cheapen_visuals
from demogen_gym.envs.task import ObjectBodies, Task
from demogen_gym.exceptions import InvalidPoseError
from demogen_gym.geometry.camera import MAX_DEPTH, CameraSpec
from demogen_gym.geometry.pointcloud import Bounds
from demogen_gym.geometry.pose import POS, POSE_DIM, QUAT, canonical_quat, quat_conjugate, quat_multiply, quat_to_matrix
from demogen_gym.geometry.workspace import ObjectRange, Workspace

__all__ = [
    "ACTION_SIZE",
    "BALL_RADIUS",
    "BASE_JOINTS",
    "GOAL_BODY",
    "HAND_JOINTS",
    "AdroitState",
    "SUCCESS_DISTANCE",
    "AdroitRelocate",
    "AdroitRelocateEnv",
]

BASE_JOINTS = ("ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz")
"""The base's joints: three slides, then three hinges, all about the forearm's fixed axes."""
HAND_JOINTS = (
    ("WRJ1", "WRJ0")
    + tuple(f"{f}J{i}" for f in ("FF", "MF", "RF") for i in (3, 2, 1, 0))
    + ("LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0")
    + ("THJ4", "THJ3", "THJ2", "THJ1", "THJ0")
)
"""The 24 wrist and finger joints, in the order of gymnasium-robotics' actuators (and of our action)."""
ACTION_SIZE = POSE_DIM + len(HAND_JOINTS)
"""31: hand-base pose (7) + hand joint targets (24); ``agent_pos`` has the same layout."""

BALL_RADIUS = 0.035
"""Radius (m) of gymnasium-robotics' ball; its centre rests at this height on the table (z = 0)."""
GOAL_Z = 0.18
"""Height (m) of the goal's centre (gymnasium-robotics samples 0.15-0.35; fixed here, as resting heights are)."""
SUCCESS_DISTANCE = 0.05
"""Ball-centre-to-goal distance (m) under which the task is solved (gymnasium-robotics' tighter bonus radius)."""
GOAL_BODY = "demogen_goal"
"""The body DemoGen adds for the goal: a green ball without collision, so the camera sees the goal."""

_FOREARM = "forearm"
_GRASP_SITE = "S_grasp"
# Base servos: stiff enough that the ball's weight moves the palm by ~1 mm; the extra
# damping makes them about critically damped with the 4 kg forearm and hand.
_BASE_KP = (2000.0, 2000.0, 2000.0, 500.0, 500.0, 500.0)
_BASE_KV = (150.0, 150.0, 150.0, 30.0, 30.0, 30.0)
_BOUND = 2.0  # |position| bound (m) of the observed hand-base pose, as the other backends'
_JOINT_BOUND = float(2 * np.pi)


@dataclass(frozen=True, eq=False)
class AdroitState(PrivilegedState):
    """The privileged state of the Adroit hand: the common fields plus its joints.

    Attributes:
        hand_joints: the 24 measured wrist and finger joint angles (rad), in action order.
    """

    hand_joints: NDArray[np.float64]


class AdroitRelocate(Task):
    """Relocate: grasp the ball on the table and carry it to the floating goal.

    Ranges (x × y): ball 20 × 20 cm for evaluation, 26 × 26 cm for generation; goal the
    same, at 18 cm above the table. Footprints 3.5 cm (ball) and 1 cm (goal): the goal may
    be over the ball's range but not right above the ball.
    """

    env_id = "DemoGen/AdroitRelocate-v0"
    state_type = AdroitState
    objects: ClassVar[dict[str, ObjectBodies]] = {
        "ball": ObjectBodies("Object", ("Object",)),
        "goal": ObjectBodies(GOAL_BODY, (GOAL_BODY,)),
    }
    evaluation = Workspace(
        (
            ObjectRange("ball", (0.0, 0.05), (0.20, 0.20), BALL_RADIUS, radius=BALL_RADIUS),
            ObjectRange("goal", (0.0, 0.05), (0.20, 0.20), GOAL_Z, radius=0.01),
        )
    )
    generation = Workspace(
        (
            ObjectRange("ball", (0.0, 0.05), (0.26, 0.26), BALL_RADIUS, radius=BALL_RADIUS),
            ObjectRange("goal", (0.0, 0.05), (0.26, 0.26), GOAL_Z, radius=0.01),
        )
    )
    # The palm's reach with the base's joint ranges (targets beyond are clipped in joint space).
    reach_low = (-0.3, -0.6, -0.1)
    reach_high = (0.3, 0.4, 0.5)
    # The table top (0.9 x 0.9 m at z = 0) and 45 cm above it: the ball, the goal, the hand
    # and the front of the forearm.
    crop = Bounds((-0.45, -0.45, 0.008), (0.45, 0.45, 0.45))
    # Opposite the hand (which comes from -y), to its right and above the table.
    camera = CameraSpec(position=(0.45, 0.6, 0.55), lookat=(0.0, -0.05, 0.1), fovy=60.0)
    max_episode_steps = 250
    # In the grasp the palm frame is ~2 cm from the ball's centre, and the centre of the
    # ball's first-frame points lies ~1.5 cm towards the camera from it; with the ball on
    # the goal the palm is as near the goal. 7 cm leaves the approach from 12 cm above out.
    parse_distance = 0.07

    def is_success(self, sim: Any, gripper_command: float = 0.0) -> bool:
        """Whether the ball's centre is within :data:`SUCCESS_DISTANCE` of the goal's.

        Args:
            sim: the env's ``MjData``.
            gripper_command: unused (the hand need not let go).
        """
        return bool(np.linalg.norm(sim.body("Object").xpos - sim.body(GOAL_BODY).xpos) < SUCCESS_DISTANCE)


def _relocate_subclass(camera: CameraSpec) -> type:
    """A subclass of gymnasium-robotics' relocate env whose model is edited through MjSpec.

    The edits: our camera, the visible goal ball, true position servos on the base, and
    gravity compensation of the forearm and hand. gymnasium-robotics' own constructor then
    sets its wrist and finger actuator gains on the compiled model, as for its own env.
    """
    from gymnasium_robotics.envs.adroit_hand.adroit_relocate import AdroitHandRelocateEnv

    def _initialize_simulation(self: Any) -> tuple[mujoco.MjModel, mujoco.MjData]:
        spec = mujoco.MjSpec.from_file(self.fullpath)
        spec.worldbody.add_camera(
            name=CAMERA_NAME, pos=list(camera.position), quat=list(camera.quat_mujoco), fovy=camera.fovy
        )
        goal = spec.worldbody.add_body(name=GOAL_BODY, pos=[0.0, 0.0, GOAL_Z])
        goal.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[BALL_RADIUS, 0, 0],
            rgba=[0.1, 0.8, 0.2, 1.0],
            contype=0,
            conaffinity=0,
        )
        # A real arm's controller compensates gravity: without it the base servos sag
        # under the 4 kg forearm and hand, and the fingers droop.
        stack = [spec.body(_FOREARM)]
        while stack:
            body = stack.pop()
            body.gravcomp = 1.0
            stack.extend(body.bodies)
        for joint, kp, kv in zip(BASE_JOINTS, _BASE_KP, _BASE_KV, strict=True):
            act = spec.actuator(f"A_{joint}")
            act.gainprm[0] = kp
            act.biasprm[:3] = [0.0, -kp, -kv]
            act.ctrlrange = spec.joint(joint).range  # the command is the joint target itself
        model = spec.compile()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, camera.width, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, camera.height, self.height)
        cheapen_visuals(model)
        return model, mujoco.MjData(model)

    base = AdroitHandRelocateEnv
    return type(f"DemoGen{base.__name__}", (base,), {"_initialize_simulation": _initialize_simulation})


class AdroitRelocateEnv(MujocoTaskEnv):
    """``DemoGen/AdroitRelocate-v0``'s unwrapped env: hand-base pose + finger joint actions.

    Observation (``Dict``): ``agent_pos`` ``(31,)`` float32 (hand-base position,
    quaternion w,x,y,z, the 24 hand joint angles) and ``depth`` ``(H, W)`` float32
    metres; with ``rgb=True`` also ``rgb``, with ``labels=True`` also ``segmentation``
    (0 hand/other, 1 ball, 2 goal).

    Action: ``Box(31,)`` float32 — hand-base target position (clipped to the reach box),
    target quaternion (normalised; all zeros keeps the previous one), 24 hand joint
    targets (clipped to their actuators' ranges). ``info["action_clipped"]`` says whether
    any part was clipped, the base's joint ranges included.

    Info (always): ``is_success``, ``object_poses`` ({name: 7-vector}), ``action_clipped``;
    after a step also ``ee_target`` (the hand-base target pose actually commanded).

    Reset options: ``{"object_poses": {"ball": [...], "goal": [...]}}`` and
    ``check_range`` as in the other backends.

    Example:
        >>> import gymnasium as gym, demogen_gym
        >>> env = gym.make("DemoGen/AdroitRelocate-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs["agent_pos"].shape, obs["point_cloud"].shape
        ((31,), (512, 3))
        >>> env.close()

    Args:
        task: the task record (:class:`AdroitRelocate` by default).
        ranges: ``"evaluation"`` (default) or ``"generation"`` object ranges.
        camera: the depth camera (the task's by default).
        rgb: also render colour.
        labels: also render per-pixel object labels.
        terminate_on_success: end the episode at the first successful step.
        render_mode: ``"rgb_array"`` or ``"depth_array"`` for :meth:`render`.
        show_arm: accepted for the common interface; nothing is hidden on this robot.
        workspace: the former name of ``ranges`` (still accepted).
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 100}
    # Every robot body moves rigidly with the base pose or by copied joints: hide nothing.
    hidden_arm = (_FOREARM, _FOREARM)
    frame_skip = 5
    """Physics steps (2 ms) per env step: gymnasium-robotics' 100 Hz control."""
    action_layout: ClassVar[Layout] = DEXTEROUS_HAND(len(HAND_JOINTS))
    """``hand_pose`` [0:7] (transformed with the object by generation), ``finger_joints`` [7:31] (copied)."""
    agent_pos_layout: ClassVar[Layout] = DEXTEROUS_HAND(len(HAND_JOINTS))
    """The same parts, measured."""

    def __init__(
        self,
        task: Task | None = None,
        ranges: str | None = None,
        camera: CameraSpec | None = None,
        rgb: bool = False,
        labels: bool = False,
        terminate_on_success: bool = True,
        render_mode: str | None = None,
        show_arm: bool = False,
        workspace: str | None = None,
    ) -> None:
        super().__init__(
            task or AdroitRelocate(),
            ranges,
            camera,
            rgb,
            labels,
            terminate_on_success,
            render_mode,
            show_arm,
            workspace=workspace,
        )

    # --- construction hooks ----------------------------------------------------------
    def _build_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        self._adroit = _relocate_subclass(self.camera)(width=self.camera.width, height=self.camera.height)
        return self._adroit.model, self._adroit.data

    def _finish_build(self) -> None:
        m = self.model
        self._forearm = m.body(_FOREARM).id
        self._hand_qpos = np.array([m.joint(j).qposadr[0] for j in HAND_JOINTS])
        # The finger joints (all but the wrist's two) and where each rests open (0, inside its range).
        finger_range = m.jnt_range[[m.joint(j).id for j in HAND_JOINTS[2:]]]
        self._finger_span = finger_range[:, 1] - finger_range[:, 0]
        self._finger_open = np.clip(0.0, finger_range[:, 0], finger_range[:, 1])
        self._base_act = np.array([m.actuator(f"A_{j}").id for j in BASE_JOINTS])
        self._hand_act = np.array([m.actuator(f"A_{j}").id for j in HAND_JOINTS])
        self._base_low, self._base_high = m.jnt_range[[m.joint(j).id for j in BASE_JOINTS]].T
        self._ball = m.body("Object").id
        self._goal = m.body(GOAL_BODY).id
        self._target_site = m.site("target").id
        # The forearm's pose with every joint at 0 (its model pose) and the palm frame in it.
        mujoco.mj_resetData(m, self.data)
        mujoco.mj_forward(m, self.data)
        self._rest_rotation = self.data.xmat[self._forearm].reshape(3, 3).copy()
        self._rest_position = self.data.xpos[self._forearm].copy()
        self.palm_offset = self._rest_rotation.T @ (self.data.site(_GRASP_SITE).xpos - self._rest_position)
        """The palm frame's origin in the forearm's frame (m)."""
        self._rest_quat = self.data.xquat[self._forearm].copy()
        self._reset_targets()

    def _set_spaces(self, num_objects: int) -> None:
        h, w = self.camera.height, self.camera.width
        n = len(HAND_JOINTS)
        agent_low = np.concatenate([np.full(3, -_BOUND), -np.ones(4), np.full(n, -_JOINT_BOUND)])
        agent_high = np.concatenate([np.full(3, _BOUND), np.ones(4), np.full(n, _JOINT_BOUND)])
        obs_spaces: dict[str, spaces.Space] = {
            keys.AGENT_POS: spaces.Box(agent_low.astype(np.float32), agent_high.astype(np.float32), dtype=np.float32),
            keys.DEPTH: spaces.Box(0.0, MAX_DEPTH, (h, w), np.float32),
        }
        if self._rgb:
            obs_spaces[keys.RGB] = spaces.Box(0, 255, (h, w, 3), np.uint8)
        if self._labels:
            obs_spaces[keys.SEGMENTATION] = spaces.Box(0, num_objects, (h, w), np.int32)
        self.observation_space = spaces.Dict(obs_spaces)
        ctrl = self.model.actuator_ctrlrange[[self.model.actuator(f"A_{j}").id for j in HAND_JOINTS]]
        low = np.concatenate([self._reach_low, -np.ones(4), ctrl[:, 0]]).astype(np.float32)
        high = np.concatenate([self._reach_high, np.ones(4), ctrl[:, 1]]).astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)

    def _reset_targets(self) -> None:
        self._base_target = np.zeros(len(BASE_JOINTS))
        self._hand_target = np.zeros(len(HAND_JOINTS))
        self._target_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._gripper_command = 0.0

    # --- kinematics -----------------------------------------------------------------
    def base_targets(self, pose: NDArray[np.float64]) -> NDArray[np.float64]:
        """The six base joint positions that put the hand-base frame at ``pose`` (unclipped).

        The slides translate along the forearm's rest axes, then the hinges turn about its
        x, y and z axes in turn (intrinsic X-Y-Z angles), all about the forearm's origin.
        """
        R = quat_to_matrix(pose[QUAT]) @ self._rest_rotation  # the forearm's orientation
        origin = pose[POS] - R @ self.palm_offset
        slides = self._rest_rotation.T @ (origin - self._rest_position)
        hinges = Rotation.from_matrix(self._rest_rotation.T @ R).as_euler("XYZ")
        return np.concatenate([slides, hinges])

    def ee_pose(self) -> NDArray[np.float64]:
        """The measured hand-base pose 7-vector (palm frame, rigid with the forearm)."""
        R = self.data.xmat[self._forearm].reshape(3, 3)
        pos = self.data.xpos[self._forearm] + R @ self.palm_offset
        quat = quat_multiply(self.data.xquat[self._forearm], quat_conjugate(self._rest_quat))
        return np.concatenate([pos, canonical_quat(quat)])

    def hand_joints(self) -> NDArray[np.float64]:
        """The 24 measured wrist and finger joint angles (rad), in action order."""
        return self.data.qpos[self._hand_qpos].copy()

    def gripper_opening(self) -> float:
        """How open the hand is, in [0, 1]: 1 minus the mean flexion of the finger joints over their ranges."""
        flexion = np.abs(self.data.qpos[self._hand_qpos[2:]] - self._finger_open) / self._finger_span
        return float(np.clip(1.0 - flexion.mean(), 0.0, 1.0))

    def privileged_state(self) -> AdroitState:
        """Simulator state for scripted experts: object poses, hand-base pose, hand openness, hand joints."""
        return AdroitState(
            object_poses=self.object_poses(),
            ee_pose=self.ee_pose(),
            gripper_opening=self.gripper_opening(),
            hand_joints=self.hand_joints(),
        )

    # --- gym API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._episode_over = False
        poses = self._reset_poses(options)
        mujoco.mj_resetData(self.model, self.data)
        # As gymnasium-robotics places them: the ball by its body's model position (its six
        # joints at 0), the goal by its marker body (and gymnasium-robotics' target site).
        self.model.body_pos[self._ball] = poses["ball"][POS]
        self.model.body_quat[self._ball] = poses["ball"][QUAT]
        self.model.body_pos[self._goal] = poses["goal"][POS]
        self.model.site_pos[self._target_site] = poses["goal"][POS]
        mujoco.mj_forward(self.model, self.data)
        self._reset_targets()
        return self._observe(), self._info(clipped=False)

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        self._check_running()
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (ACTION_SIZE,) or not np.all(np.isfinite(a)):
            raise InvalidPoseError(
                f"action must be {ACTION_SIZE} finite numbers [x, y, z, qw, qx, qy, qz, 24 hand joint targets], "
                f"got shape {np.shape(action)}" + ("" if a.shape != (ACTION_SIZE,) else " with non-finite entries")
            )
        pos = np.clip(a[POS], self._reach_low, self._reach_high)
        norm = np.linalg.norm(a[QUAT])
        if norm > 1e-6:  # a zero quaternion keeps the previous orientation target
            self._target_quat = a[QUAT] / norm
        raw_base = self.base_targets(np.concatenate([pos, self._target_quat]))
        self._base_target = np.clip(raw_base, self._base_low, self._base_high)
        ctrl_range = self.model.actuator_ctrlrange[self._hand_act]
        self._hand_target = np.clip(a[POSE_DIM:], ctrl_range[:, 0], ctrl_range[:, 1])
        clipped = bool(
            np.any(pos != a[POS])
            or np.any(np.abs(self._base_target - raw_base) > 1e-9)
            or np.any(self._hand_target != a[POSE_DIM:])
        )
        self.data.ctrl[self._base_act] = self._base_target
        self.data.ctrl[self._hand_act] = self._hand_target
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        mujoco.mj_forward(self.model, self.data)
        info = self._info(clipped=clipped)
        info[keys.EE_TARGET] = np.concatenate([pos, self._target_quat])
        return self._step_result(info)

    def _close_backend(self) -> None:
        self._adroit.close()

    # --- helpers ------------------------------------------------------------------
    def _observe(self) -> dict[str, NDArray]:
        obs = super()._observe()
        obs[keys.AGENT_POS] = np.concatenate([self.ee_pose(), self.hand_joints()]).astype(np.float32)
        return obs

    def _info(self, clipped: bool) -> dict[str, Any]:
        return {
            keys.IS_SUCCESS: self.task.is_success(self.data),
            keys.OBJECT_POSES: self.object_poses(),
            keys.ACTION_CLIPPED: clipped,
        }
