"""DemoGen's bimanual task on robosuite's two-arm base: ``DemoGen/BimanualBasket-v0``.

In the spirit of the paper's Fruit-Basket: two Pandas side by side at one table (robosuite's
``TwoArmEnv`` in its ``"parallel"`` configuration), the **right** arm carries a basket to a
goal spot between the arms, the **left** arm picks an item and puts it into the basket.

* **Action** ``(16,)``: ``[left_ee_pose(7), left_gripper(1), right_ee_pose(7),
  right_gripper(1)]`` — per arm the absolute EE target of the single-arm backends
  (position, quaternion w, x, y, z, gripper command in [-1, 1], +1 closes). Each arm's
  target goes through its own :class:`~demogen_gym.envs.ik.PoseIK` (mink; the other arm's joints
  are held by the solver) to joint-position targets, which robosuite's absolute
  ``JOINT_POSITION`` controllers track, as in :mod:`demogen_gym.envs.robosuite_env`.
* **Observation**: ``agent_pos`` ``(16,)`` in the same layout (measured EE poses, gripper
  openings in [0, 1]) and the depth camera's ``depth`` (``rgb``, ``segmentation`` on
  request) for the point-cloud wrappers; labels 1 the basket, 2 the item, 0 the robots.
  Each arm is hidden up to its wrist (:func:`~demogen_gym.envs.rendering.hide_arm`), so
  what the camera sees of a robot moves rigidly with one EE.
* **Objects**: ``basket`` (robosuite's ``Bin``, 14 x 14 x 7 cm) and ``item`` (a 4 cm box),
  both randomised in x-y over an evaluation and a wider generation range.
* **Success**: the basket within :data:`GOAL_TOLERANCE` of :data:`GOAL_XY`, upright, and
  the item resting on its floor inside its walls.

World frame = robosuite's (table top at z = 0.8). robot0 is the right arm (base at
y = -0.25), robot1 the left one (y = +0.25), both facing +x; the EE frame is the single-arm
backend's (:data:`~demogen_gym.envs.robosuite_env.EE_FROM_SITE_QUAT`), so one quaternion
means one gripper attitude on either arm and on every other backend.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import mujoco
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.data.layout import BIMANUAL, Layout
from demogen_gym.envs.mujoco_task_env import CAMERA_NAME, MujocoTaskEnv
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.rendering import hide_arm
from demogen_gym.envs.robosuite_env import (
    _ROBOSUITE_KWARGS,
    _SITE_FROM_EE_QUAT,
    TABLE_TOP,
    RobosuiteObject,
    RobosuiteTask,
    _adopt_model,
    _controller_config,
    _finger_opening,
    _site_ee_pose,
)
from demogen_gym.envs.task import range_name
from demogen_gym.exceptions import InvalidPoseError
from demogen_gym.geometry.camera import MAX_DEPTH, CameraSpec
from demogen_gym.geometry.pointcloud import Bounds
from demogen_gym.geometry.pose import (
    POS,
    POSE_DIM,
    QUAT,
    TOP_DOWN_QUAT,
    quat_multiply,
    quat_to_matrix,
)
from demogen_gym.geometry.workspace import ObjectRange, Workspace

if TYPE_CHECKING:
    from demogen_gym.envs.ik import IKResult

__all__ = [
    "ARMS",
    "ARM_ACTION_DIM",
    "BASKET_SIZE",
    "BIMANUAL_DIM",
    "BimanualBasket",
    "BimanualBasketEnv",
    "BimanualState",
    "GOAL_TOLERANCE",
    "GOAL_XY",
    "ITEM_HALF",
    "WALL",
]

ARMS: tuple[str, ...] = BIMANUAL.arms
"""The arms, ``("left", "right")``, in the order of their halves of the action and of ``agent_pos``."""
ARM_ACTION_DIM = POSE_DIM + 1
"""One arm's part of the action: EE pose (7) + gripper (1)."""
BIMANUAL_DIM = BIMANUAL.dim
"""16: ``[left_ee_pose, left_gripper, right_ee_pose, right_gripper]`` (:data:`~demogen_gym.data.layout.BIMANUAL`)."""

BASKET_SIZE = (0.14, 0.14, 0.07)
"""The basket's outer size (m): x, y, height."""
WALL = 0.01
"""Thickness (m) of the basket's walls and floor."""
ITEM_HALF = 0.02
"""Half-size (m) of the item, a cube."""
GOAL_XY = (0.0, 0.0)
"""Where the basket must be brought (x, y), between the two arms."""
GOAL_TOLERANCE = 0.03
"""How far (m, in x-y) the basket's centre may be from :data:`GOAL_XY`."""
BASKET_Z = TABLE_TOP + BASKET_SIZE[2] / 2
"""Height of the basket's body frame (its centre) resting on the table."""
ITEM_Z = TABLE_TOP + ITEM_HALF

_ROBOT_OF_ARM = {"right": 0, "left": 1}
_TABLE_SIZE = (0.8, 1.0, 0.05)
_BASE_Y = {"right": -0.25, "left": 0.25}


@dataclass(frozen=True, eq=False)
class BimanualState(PrivilegedState):
    """Privileged state of a two-arm task: each arm's EE pose and gripper opening.

    ``ee_pose`` and ``gripper_opening`` (the single-arm fields) are the left arm's, the
    first in the layout; the ``left_*`` / ``right_*`` fields name both.
    """

    left_ee_pose: NDArray[np.float64] | None = None
    right_ee_pose: NDArray[np.float64] | None = None
    left_gripper_opening: float = 0.0
    right_gripper_opening: float = 0.0


class BimanualBasket(RobosuiteTask):
    """Right arm: basket to the goal spot; left arm: item into the basket.

    Ranges (x-y, no yaw): basket 16 x 16 cm (evaluation) / 20 x 20 cm (generation) in front
    of the right arm; item the same in front of the left arm. The basket starts at least
    12 cm from the goal, so its carry is always a motion.

    Attributes:
        arm_reach: per arm, the ``(low, high)`` box of its EE targets; the task's
            ``reach_low`` / ``reach_high`` are their union.
    """

    env_id = "DemoGen/BimanualBasket-v0"
    robosuite_env = "_DemoGenBimanualBasket"
    objects = {
        "basket": RobosuiteObject("basket_root", "basket_joint0", ("basket_root",)),
        "item": RobosuiteObject("item_main", "item_joint0", ("item_main",), ITEM_HALF),
    }
    evaluation = Workspace(
        (
            ObjectRange("basket", (0.05, -0.22), (0.16, 0.16), BASKET_Z, radius=0.1),
            ObjectRange("item", (0.05, 0.24), (0.16, 0.16), ITEM_Z, radius=0.03),
        )
    )
    generation = Workspace(
        (
            ObjectRange("basket", (0.05, -0.22), (0.20, 0.20), BASKET_Z, radius=0.1),
            ObjectRange("item", (0.05, 0.24), (0.20, 0.20), ITEM_Z, radius=0.03),
        )
    )
    arm_reach: ClassVar[dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]]] = {
        "left": ((-0.35, -0.15, TABLE_TOP), (0.35, 0.5, TABLE_TOP + 0.5)),
        "right": ((-0.35, -0.5, TABLE_TOP), (0.35, 0.15, TABLE_TOP + 0.5)),
    }
    reach_low = (-0.35, -0.5, TABLE_TOP)
    reach_high = (0.35, 0.5, TABLE_TOP + 0.5)
    crop = Bounds((-0.4, -0.5, TABLE_TOP + 0.008), (0.4, 0.5, TABLE_TOP + 0.45))
    # In front of both robots, above the far edge of the table, looking back at them: sees
    # both grippers, the basket's inside and the item.
    camera = CameraSpec(position=(0.75, 0.0, 1.45), lookat=(-0.1, 0.0, 0.88), fovy=60.0)
    max_episode_steps = 250
    parse_distance = 0.06
    parse_metric = "nearest"
    state_type = BimanualState


def _robosuite_class() -> type:
    """The robosuite two-arm env with the basket, the item and DemoGen's camera (built on first use)."""
    from robosuite.environments.base import REGISTERED_ENVS

    if BimanualBasket.robosuite_env in REGISTERED_ENVS:
        return REGISTERED_ENVS[BimanualBasket.robosuite_env]
    from robosuite.environments.manipulation.two_arm_env import TwoArmEnv
    from robosuite.models.arenas import TableArena
    from robosuite.models.objects import BoxObject
    from robosuite.models.objects.composite.bin import Bin
    from robosuite.models.tasks import ManipulationTask

    class _DemoGenBimanualBasket(TwoArmEnv):  # the metaclass registers it under this name
        def __init__(self, camera: CameraSpec, **kwargs: Any) -> None:
            self._camera = camera
            self.table_full_size = _TABLE_SIZE
            self.table_offset = np.array((0.0, 0.0, TABLE_TOP))
            super().__init__(**kwargs)

        def _load_model(self) -> None:
            super()._load_model()
            for arm, robot_index in _ROBOT_OF_ARM.items():
                robot = self.robots[robot_index]
                xpos = np.array(robot.robot_model.base_xpos_offset["table"](_TABLE_SIZE[0]))
                robot.robot_model.set_base_xpos(xpos + np.array((0.0, _BASE_Y[arm], 0.0)))
            arena = TableArena(table_full_size=_TABLE_SIZE, table_offset=self.table_offset)
            arena.set_origin([0, 0, 0])
            # A light basket (about 0.2 kg): one gripper holding one wall carries it level.
            self.basket = Bin("basket", bin_size=BASKET_SIZE, wall_thickness=WALL, transparent_walls=False, density=300)
            self.item = BoxObject("item", size=[ITEM_HALF] * 3, rgba=[0.95, 0.75, 0.1, 1.0])
            self.model = ManipulationTask(
                mujoco_arena=arena,
                mujoco_robots=[r.robot_model for r in self.robots],
                mujoco_objects=[self.basket, self.item],
            )
            cam = self._camera
            self.model.worldbody.append(
                ET.Element(
                    "camera",
                    name=CAMERA_NAME,
                    pos=" ".join(f"{v:.6f}" for v in cam.position),
                    quat=" ".join(f"{v:.9f}" for v in cam.quat_mujoco),
                    fovy=f"{cam.fovy}",
                )
            )

        def reward(self, action: Any = None) -> float:
            return float(self._check_success())

        def _check_success(self) -> bool:
            data = self.sim.data._data
            model = self.sim.model._model
            basket = model.body("basket_root").id
            item = model.body("item_main").id
            return basket_success(data.xpos[basket], data.xquat[basket], data.xpos[item])

    return _DemoGenBimanualBasket


def basket_success(basket_pos: NDArray, basket_quat: NDArray, item_pos: NDArray) -> bool:
    """Whether the basket is at the goal, upright, with the item resting inside it.

    Args:
        basket_pos: the basket's centre (world, m).
        basket_quat: its orientation (w, x, y, z).
        item_pos: the item's centre.
    """
    rot = quat_to_matrix(basket_quat)
    at_goal = float(np.linalg.norm(np.asarray(basket_pos[:2]) - GOAL_XY)) <= GOAL_TOLERANCE
    upright = rot[2, 2] >= np.cos(np.deg2rad(15.0))
    local = rot.T @ (np.asarray(item_pos) - np.asarray(basket_pos))
    inner = BASKET_SIZE[0] / 2 - WALL
    inside = bool(np.all(np.abs(local[:2]) <= inner - ITEM_HALF + 0.01))
    # Resting on the floor (floor top at -h/2 + wall in the basket's frame), 1 cm of slack.
    floor = -BASKET_SIZE[2] / 2 + WALL
    resting = local[2] <= floor + ITEM_HALF + 0.01
    return bool(at_goal and upright and inside and resting)


class _TwoArmControlLoop:
    """robosuite's control loop for one step of two robots, less what DemoGen does not use.

    The two-robot case of :class:`~demogen_gym.envs.robosuite_env._ControlLoop` (same
    reasoning, same arithmetic): the first physics substep is robosuite's own
    ``_pre_action``; the others recompute only each arm's joint-PD torques (the gripper
    commands stay in ``ctrl``). robosuite's observables, reward and ``done`` are not updated.
    """

    def __init__(self, rs: Any) -> None:
        self._rs = rs
        model = rs.sim.model._model
        self._arms = [r.arms[0] for r in rs.robots]
        self._actuators = [
            np.asarray(r._ref_actuators_indexes_dict[a]) for r, a in zip(rs.robots, self._arms, strict=True)
        ]
        self._low = [model.actuator_ctrlrange[a, 0] for a in self._actuators]
        self._high = [model.actuator_ctrlrange[a, 1] for a in self._actuators]
        self._substeps = int(round(rs.control_timestep / rs.model_timestep))
        self._full_mass = np.zeros((model.nv, model.nv))

    def step(self, action: NDArray[np.float64]) -> None:
        """Advance one control step under robosuite's action (per robot: 7 joint targets, gripper)."""
        rs = self._rs
        model, data = rs.sim.model._model, rs.sim.data._data
        controllers = [r.part_controllers[a] for r, a in zip(rs.robots, self._arms, strict=True)]  # rebuilt by resets
        rs.timestep += 1
        gains: list[tuple[NDArray, NDArray, NDArray]] = []
        for i in range(self._substeps):
            mujoco.mj_step1(model, data)
            if i == 0:
                rs._pre_action(action, policy_step=True)
                gains = [(np.array(c.goal_qpos), np.array(c.kp), c.kd) for c in controllers]
            else:
                mujoco.mj_fullM(model, self._full_mass, data.qM)
                arms = zip(controllers, gains, self._actuators, self._low, self._high, strict=True)
                for c, (goal, kp, kd), act, low, high in arms:
                    qpos_index, qvel_index = c.qpos_index, c.qvel_index
                    mass_matrix = self._full_mass[qvel_index, :][:, qvel_index]
                    desired = (goal - data.qpos[qpos_index]) * kp + (-data.qvel[qvel_index]) * kd
                    torques = np.dot(mass_matrix, desired) + data.qfrc_bias[qvel_index]
                    c.torques = torques
                    data.ctrl[act] = np.minimum(np.maximum(torques, low), high)
            mujoco.mj_step2(model, data)
        rs.cur_time += rs.control_timestep


class BimanualBasketEnv(MujocoTaskEnv):
    """The two-arm basket task with 16-D absolute EE-pose actions.

    Observation (``Dict``): ``agent_pos`` ``(16,)`` float32 (per arm, left then right: EE
    position, EE quaternion w, x, y, z, gripper opening in [0, 1]) and ``depth`` ``(H, W)``
    float32 metres; ``rgb`` and ``segmentation`` on request.

    Action: ``Box(16,)`` float32, per arm (left then right) the EE target position (clipped
    to that arm's reachable box; ``info["action_clipped"]`` says when either is), target
    quaternion (normalised; all zeros keeps the previous one) and gripper command in
    [-1, 1] (+1 closes).

    Info: ``is_success``, ``object_poses``, ``action_clipped``, ``ee_target`` ``(16,)``
    after a step, and the IK outcome per arm: ``ik_error``, ``ik_orientation_error`` and
    ``ik_reached`` are the worse of the two arms; ``{arm}_ik_error`` etc. each arm's.

    Args:
        task: the task record (a :class:`BimanualBasket`).
        ranges: ``"evaluation"`` (default) or ``"generation"`` object ranges.
        camera: the depth camera (the task's by default).
        rgb: also render colour.
        labels: also render per-pixel object labels.
        terminate_on_success: end the episode at the first successful step.
        render_mode: ``"rgb_array"`` or ``"depth_array"`` for :meth:`render`.
        control_freq: control steps per simulated second.
        kp: stiffness of the joint-position controllers.
        ik_iterations: IK iterations per arm and step at most.
        show_arm: let the camera see both arms' links before the wrist.

    Attributes:
        ik: ``{arm: PoseIK}``, each mapping that arm's grip-site targets to its joint targets.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 20}
    task: BimanualBasket
    action_layout: ClassVar[Layout] = BIMANUAL
    """The parts of an action: per arm (left, right) ``ee_pose`` and ``gripper``."""
    agent_pos_layout: ClassVar[Layout] = BIMANUAL
    """The parts of ``agent_pos``, the same."""
    hidden_arm = ("robot0_base", "robot0_link7")  # the right arm; the left one is hidden in _finish_build

    def __init__(
        self,
        task: BimanualBasket | None = None,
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
        workspace: str | None = None,
    ) -> None:
        self.metadata = {**self.metadata, "render_fps": control_freq}
        self._control_freq = control_freq
        self._kp = kp
        self._ik_iterations = ik_iterations
        super().__init__(
            task or BimanualBasket(),
            range_name(ranges, workspace),
            camera,
            rgb,
            labels,
            terminate_on_success,
            render_mode,
            show_arm,
        )

    # --- construction ------------------------------------------------------------------
    def _build_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        cfg = _controller_config(self._kp)
        # Built and readied as the single-arm backend's (see _ROBOSUITE_KWARGS and _adopt_model).
        self._rs = _robosuite_class()(
            camera=self.camera,
            robots=["Panda", "Panda"],
            env_configuration="parallel",
            controller_configs=[cfg, copy.deepcopy(cfg)],
            control_freq=self._control_freq,
            **_ROBOSUITE_KWARGS,
        )
        return _adopt_model(self._rs, self.camera)

    def _set_spaces(self, num_objects: int) -> None:
        h, w = self.camera.height, self.camera.width
        obs_spaces: dict[str, spaces.Space] = {
            keys.AGENT_POS: spaces.Box(*self.agent_pos_layout.bounds(), dtype=np.float32),
            keys.DEPTH: spaces.Box(0.0, MAX_DEPTH, (h, w), np.float32),
        }
        if self._rgb:
            obs_spaces[keys.RGB] = spaces.Box(0, 255, (h, w, 3), np.uint8)
        if self._labels:
            obs_spaces[keys.SEGMENTATION] = spaces.Box(0, num_objects, (h, w), np.int32)
        self.observation_space = spaces.Dict(obs_spaces)
        low, high = self.action_layout.action_bounds(self.task.reach_low, self.task.reach_high)
        for arm in ARMS:  # each arm's own reach box
            position = self.action_layout.pose_part(arm).position
            low[position], high[position] = self.task.arm_reach[arm]
        self.action_space = spaces.Box(low, high, dtype=np.float32)

    def _finish_build(self) -> None:
        from demogen_gym.envs.ik import PoseIK  # here: the module must import for registration without mink

        if not self.show_arm:
            hide_arm(self.model, "robot1_base", "robot1_link7")
        self.ik = {}
        self._site = {}
        self._finger_adr = {}
        for arm, r in _ROBOT_OF_ARM.items():
            site = f"gripper{r}_right_grip_site"
            joints = [f"robot{r}_joint{i}" for i in range(1, 8)]
            self.ik[arm] = PoseIK(self.model, site, "site", joints, max_iterations=self._ik_iterations)
            self._site[arm] = site
            self._finger_adr[arm] = [
                int(self.model.joint(f"gripper{r}_right_finger_joint{i}").qposadr[0]) for i in (1, 2)
            ]
        self._object_qpos = {n: int(self.model.joint(o.joint).qposadr[0]) for n, o in self.task.objects.items()}
        self._object_qvel = {n: int(self.model.joint(o.joint).dofadr[0]) for n, o in self.task.objects.items()}
        self._reach = {arm: tuple(np.asarray(b, np.float64) for b in self.task.arm_reach[arm]) for arm in ARMS}
        self._arm_quat = {arm: np.asarray(TOP_DOWN_QUAT) for arm in ARMS}
        self._arm_gripper = {arm: -1.0 for arm in ARMS}
        self._joint_targets: dict[str, NDArray[np.float64] | None] = {arm: None for arm in ARMS}
        self._control_loop = _TwoArmControlLoop(self._rs)

    # --- state readers -------------------------------------------------------------------
    def arm_ee_pose(self, arm: str) -> NDArray[np.float64]:
        """The EE pose 7-vector of ``arm`` (``"left"`` or ``"right"``) in the world frame."""
        return _site_ee_pose(self.ik[arm], self.data)

    def arm_gripper_opening(self, arm: str) -> float:
        """The finger separation of ``arm`` normalised to [0, 1] (1 = fully open)."""
        return _finger_opening(self.data, self._finger_adr[arm])

    def ee_pose(self) -> NDArray[np.float64]:
        """The left arm's EE pose (the first in the layout); :meth:`arm_ee_pose` reads either."""
        return self.arm_ee_pose("left")

    def gripper_opening(self) -> float:
        """The left gripper's opening; :meth:`arm_gripper_opening` reads either."""
        return self.arm_gripper_opening("left")

    def agent_pos(self) -> NDArray[np.float32]:
        """``(16,)`` per arm (left, right): EE pose then gripper opening."""
        return np.concatenate([np.append(self.arm_ee_pose(a), self.arm_gripper_opening(a)) for a in ARMS]).astype(
            np.float32
        )

    def privileged_state(self) -> BimanualState:
        """Object poses and both arms' EE poses and gripper openings."""
        left, right = self.arm_ee_pose("left"), self.arm_ee_pose("right")
        lg, rg = self.arm_gripper_opening("left"), self.arm_gripper_opening("right")
        return BimanualState(
            object_poses=self.object_poses(),
            ee_pose=left,
            gripper_opening=lg,
            left_ee_pose=left,
            right_ee_pose=right,
            left_gripper_opening=lg,
            right_gripper_opening=rg,
        )

    # --- gym API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._episode_over = False
        poses = self._reset_poses(options)
        self._rs.reset()
        for name, pose in poses.items():
            a, v = self._object_qpos[name], self._object_qvel[name]
            self.data.qpos[a : a + 7] = pose
            self.data.qvel[v : v + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)
        for arm in ARMS:
            self._arm_quat[arm] = np.asarray(TOP_DOWN_QUAT)
            self._arm_gripper[arm] = -1.0
            self._joint_targets[arm] = None
        info = self._info(clipped=False)
        info.update(self._ik_info({}))
        return self._observe(), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        self._check_running()
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (BIMANUAL_DIM,):
            raise InvalidPoseError(
                f"action must have {BIMANUAL_DIM} entries [left_ee_pose(7), left_gripper, right_ee_pose(7), "
                f"right_gripper], got shape {np.shape(action)}"
            )
        if not np.all(np.isfinite(a)):
            raise InvalidPoseError(f"action has non-finite entries: {a.tolist()}")
        targets, results, clipped = [], {}, False
        rs_action = []
        # robosuite's action is per robot in robot order: robot0 (right) first.
        for arm in ARMS:
            pose = a[self.action_layout.pose_part(arm).slice]
            gripper = a[self.action_layout.hand_part(arm).slice][0]  # type: ignore[union-attr]
            low, high = self._reach[arm]
            pos = np.clip(pose[POS], low, high)
            clipped = clipped or bool(np.any(pos != pose[POS]))
            norm = np.linalg.norm(pose[QUAT])
            if norm > 1e-6:  # a zero quaternion keeps the previous orientation target
                self._arm_quat[arm] = pose[QUAT] / norm
            self._arm_gripper[arm] = float(np.clip(gripper, -1.0, 1.0))
            site_target = np.concatenate([pos, quat_multiply(self._arm_quat[arm], _SITE_FROM_EE_QUAT)])
            result: IKResult = self.ik[arm].solve(self.data, site_target, initial=self._joint_targets[arm])
            self._joint_targets[arm] = result.joint_targets
            results[arm] = result
            targets.append(np.concatenate([pos, self._arm_quat[arm], [self._arm_gripper[arm]]]))
        for arm in sorted(ARMS, key=_ROBOT_OF_ARM.__getitem__):
            rs_action += [*results[arm].joint_targets, self._arm_gripper[arm]]
        self._control_loop.step(np.asarray(rs_action))
        info = self._info(clipped=clipped)
        info[keys.EE_TARGET] = np.concatenate(targets)
        info.update(self._ik_info(results))
        return self._step_result(info)

    def _close_backend(self) -> None:
        self._rs.close()

    # --- helpers -------------------------------------------------------------------------------
    def _observe(self) -> dict[str, NDArray]:
        obs = super()._observe()  # the base writes the single-arm agent_pos; replaced by both arms'
        obs[keys.AGENT_POS] = self.agent_pos()
        return obs

    def _info(self, clipped: bool) -> dict[str, Any]:
        return {
            keys.IS_SUCCESS: bool(self._rs._check_success()),
            keys.OBJECT_POSES: self.object_poses(),
            keys.ACTION_CLIPPED: clipped,
            keys.INFO_OBSTACLE_CONTACTS: 0,
        }

    @staticmethod
    def _ik_info(results: Mapping[str, IKResult]) -> dict[str, Any]:
        """Per-arm IK outcome (0, 0, True at reset) and the worse of the two under the single-arm keys."""
        info: dict[str, Any] = {}
        for arm in ARMS:
            r = results.get(arm)
            info[f"{arm}_{keys.INFO_IK_ERROR}"] = 0.0 if r is None else r.position_error
            info[f"{arm}_{keys.INFO_IK_ORIENTATION_ERROR}"] = 0.0 if r is None else r.orientation_error
            info[f"{arm}_{keys.INFO_IK_REACHED}"] = True if r is None else bool(r.reached)
        info[keys.INFO_IK_ERROR] = max(info[f"{a}_{keys.INFO_IK_ERROR}"] for a in ARMS)
        info[keys.INFO_IK_ORIENTATION_ERROR] = max(info[f"{a}_{keys.INFO_IK_ORIENTATION_ERROR}"] for a in ARMS)
        info[keys.INFO_IK_REACHED] = all(info[f"{a}_{keys.INFO_IK_REACHED}"] for a in ARMS)
        return info
