"""A real arm's twin from an installed robot description: robosuite's robot models, no task env.

:class:`~demogen_gym.robots.arm_simulation.SimulatedArm` executes the targets on the task env's own
arm; a user with a real arm has no task env, but an installed description of the arm. A
:class:`RobotModelArm` loads one of robosuite's robot models (``robosuite.models.robots``:
Panda, Sawyer, UR5e, IIWA, Kinova3, Jaco; :data:`ROBOTS`) with its default gripper into a bare
MuJoCo world (robosuite's ``MujocoWorldBase``: a floor-less world with gravity on, no table, no
mount, no objects) and executes the targets through a **controller model**:

* every control period (``control_period``, 0.05 s by default: the project's robosuite envs'
  20 Hz) the target EE pose goes through :class:`~demogen_gym.envs.ik.PoseIK` (mink; at most
  ``ik_iterations`` iterations, warm-started from the previous solution) to joint targets,
  as the robosuite envs do;
* the joints track them by a joint PD with gravity (and Coriolis) compensation, recomputed
  at every physics substep (``substeps`` of ``control_period / substeps`` s; 25 of 2 ms by
  default, robosuite's timestep): ``τ = M(q) (kp (q* − q) − kd q̇) + bias(q, q̇)`` with
  ``kd = 2 ζ √kp``, clipped to the model's torque limits — robosuite's ``JOINT_POSITION``
  controller, so a twin of a robosuite arm with the right gains is that arm's controller;
  ``kp`` and the damping ratio ``ζ`` are the fitted parameters (:func:`fit_robot_twin`);
* optionally ``latency`` control periods between a target's sending and its execution (the
  arm holds its start until the first arrives), as :class:`SimulatedArm` has.

The gripper follows ``grip`` through robosuite's own mapping (its ``format_action`` ramp, then
the actuator range); the fingers move nothing but themselves and the arm's dynamics.

Frames: the robot's base (robosuite's root body ``robot0_base``) sits at ``base_pose`` in the
data's world frame (a 7-vector; identity for data recorded in the base frame, as a real arm's
usually is), and that frame's z is up (gravity along −z). The EE is the gripper's grip site
(``gripper0_right_grip_site``, between the fingers: what the project's robosuite envs report),
turned by ``tool_quat`` into the data's EE frame (default: the robosuite envs' convention,
:data:`~demogen_gym.envs.robosuite_env.EE_FROM_SITE_QUAT`, under which ``TOP_DOWN_QUAT`` points
the fingers down; every robosuite gripper's grip site shares it). The arm starts at the
model's home configuration (robosuite's ``init_qpos``) moved by IK to ``initial_pose`` (the
source's first observed EE pose; :meth:`RobotModelArm.check_source` refuses a source the IK
cannot start at).

No MuJoCo object is pickled: a copy shipped to a Ray worker builds its own model on first use.
The joint targets of a target sequence depend only on it and the start (not on the gains or
the latency), so a fit solves its IK once and then only integrates the physics.

Usage: the generation config's ``arm_simulation = {robot = "Panda", base_pose = [...], fit = true}``
(``scripts/generate.py --config``); measured in ``benchmarks/robot_model_twin.py``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.arm_identification import ArmPredictor
from demogen_gym.generation.config_schema import ROBOT_MODELS
from demogen_gym.generation.source import GenerationError, SourceDemo

__all__ = [
    "DEFAULT_CONTROL_PERIOD",
    "DEFAULT_MAX_RESIDUAL",
    "FIT_EVALUATIONS",
    "ROBOTS",
    "RobotModelArm",
    "fit_robot_twin",
    "source_targets",
    "table_base_pose",
    "top_down_tool_quat",
    "twin_from_table",
]

ROBOTS = ROBOT_MODELS
"""robosuite's single-arm robot models a :class:`RobotModelArm` loads (each with its default gripper)."""
DEFAULT_CONTROL_PERIOD = 0.05
"""Seconds per target (the project's robosuite envs run at 20 Hz)."""
DEFAULT_MAX_RESIDUAL = 0.005
"""Mean EE residual (m) above which generation refuses a robot-model twin: the linear tracking
model it replaces errs by 4.6 mm (median) on PickCube (``arm_simulation`` module docstring), so
a twin further off than 5 mm is no better than what it costs to run."""
FIT_EVALUATIONS = 200
"""Most executions of the source :func:`fit_robot_twin` spends per latency."""
_SITE = "gripper0_right_grip_site"
_ROOT = "robot0_base"
_TIMESTEP = 0.002  # robosuite's physics timestep: the substep length aimed at
_START_ITERATIONS = 400  # IK iterations at most for the start configuration
_KP_RANGE = (1.0, 1e5)
_ZETA_RANGE = (0.05, 20.0)
_IDENTITY_POSE = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _robot_model(robot: str) -> Any:
    """The robot model ``robot`` of robosuite with its default gripper attached (no mount)."""
    from robosuite.models.grippers import gripper_factory
    from robosuite.models.robots import create_robot

    model = create_robot(robot, idn=0)
    model.update_joints()
    gripper = gripper_factory(model.default_gripper["right"], idn="0_right")
    model.add_gripper(gripper, model.eef_name["right"])
    return model, gripper


def table_base_pose(robot: str = "Panda", table_length: float = 0.8) -> tuple[float, ...]:
    """Where robosuite mounts ``robot`` for a table arena: its base's world pose 7-vector.

    robosuite's own rule (what its ``Lift``, ``Stack`` and ``NutAssembly`` do): the robot's
    default mount is added, the mount's bottom placed at ``base_xpos_offset["table"](table_length)``
    (``table_length`` 0.8 m: those tasks' default table), and the base sits ``bottom_offset``
    above it, unrotated. Read from the robot model's constants, not from any task env's state.
    """
    from robosuite.models.bases import robot_base_factory
    from robosuite.models.robots import create_robot

    model = create_robot(robot, idn=0)
    model.add_base(robot_base_factory(model.default_base, idn=0))
    offset = model.base_xpos_offset["table"]
    at = np.asarray(offset(table_length) if callable(offset) else offset, float)
    return (*(at - model.bottom_offset).tolist(), 1.0, 0.0, 0.0, 0.0)


class _Simulation:
    """The compiled bare world of one robot model, its IK, and what the controller indexes."""

    def __init__(
        self, robot: str, base_pose: NDArray[np.float64], substeps: int, period: float, ik_iterations: int
    ) -> None:
        import mujoco
        from robosuite.models import MujocoWorldBase

        from demogen_gym.envs.ik import PoseIK

        model, gripper = _robot_model(robot)
        root = model._elements["root_body"]
        root.set("pos", " ".join(f"{v:.9g}" for v in base_pose[:3]))
        root.set("quat", " ".join(f"{v:.9g}" for v in base_pose[3:]))
        world = MujocoWorldBase()
        world.merge(model)
        try:
            self.model = world.get_model(mode="mujoco")
        except ValueError:  # a mesh too thin for a solid's inertia (Sawyer's head, MuJoCo >= 3.2)
            for mesh in world.asset.iter("mesh"):  # every body has its explicit inertial: unchanged
                mesh.set("inertia", "shell")
            self.model = world.get_model(mode="mujoco")
        m = self.model
        m.opt.timestep = period / substeps
        self.substeps = substeps
        self.data = mujoco.MjData(m)
        arm = [j for j in model.arm_joints if j.startswith("robot0_")] or list(model.joints)
        self.arm_joints = tuple(arm)
        self.qpos = np.array([int(m.joint(j).qposadr[0]) for j in arm])
        self.dofs = np.array([int(m.joint(j).dofadr[0]) for j in arm])
        joint_ids = [m.joint(j).id for j in arm]
        actuators = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
        self.arm_actuators = np.array([actuators[j] for j in joint_ids])
        self.finger_actuators = np.setdiff1d(np.arange(m.nu), self.arm_actuators)
        self.torque_low, self.torque_high = m.actuator_ctrlrange[self.arm_actuators].T.copy()
        low, high = m.actuator_ctrlrange[self.finger_actuators].T
        self.finger_bias, self.finger_weight = 0.5 * (high + low), 0.5 * (high - low)
        self.finger_step = np.asarray(gripper.format_action(np.ones(gripper.dof)), float)  # one period closing
        self.home = m.qpos0.copy()
        self.home[self.qpos] = model.init_qpos
        fingers = [int(m.joint(j).qposadr[0]) for j in model.grippers[model.eef_name["right"]].joints]
        self.home[fingers] = gripper.init_qpos
        self.ik = PoseIK(m, _SITE, "site", arm, max_iterations=ik_iterations)
        self._vector = np.zeros(m.nv)
        self._product = np.zeros(m.nv)

    def site_pose(self) -> NDArray[np.float64]:
        return self.ik.frame_pose(self.data)


def _quat_multiply(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    from demogen_gym.geometry.pose import quat_multiply

    return np.asarray(quat_multiply(a, b), float)


def _default_tool_quat() -> tuple[float, ...]:
    from demogen_gym.envs.robosuite_env import EE_FROM_SITE_QUAT

    return tuple(float(v) for v in EE_FROM_SITE_QUAT)


@dataclass(eq=False)  # holds a MuJoCo model: equal only to itself
class RobotModelArm(ArmPredictor):
    """A robot model's arm under a controller model, alone in a bare world (see the module docstring).

    Targets are single-arm EE poses in the data's world frame (position, w-x-y-z quaternion)
    and a gripper command ``grip`` (1 closed, 0 open).

    Attributes:
        robot: one of :data:`ROBOTS`.
        base_pose: the robot base's pose 7-vector in the data's world frame.
        initial_pose: the EE pose 7-vector the arm starts at (the source's first observed
            one), reached by IK from the model's home configuration; None: the home itself.
        control_period: seconds per target.
        substeps: physics steps per control period (0: ``control_period / 2 ms``, rounded).
        kp: the joint PD's stiffness (1/s², the PD is scaled by the arm's mass matrix).
        damping_ratio: its damping ratio ζ (``kd = 2 ζ √kp``).
        latency: control periods between a target's sending and its execution.
        tool_quat: the data's EE frame in the grip site's frame (w, x, y, z); None: the
            project's robosuite convention.
        ik_iterations: IK iterations per target at most (the robosuite envs' 20).
        reach_position: reach (m) of the source's position residual (infinite: kept whole).
        reach_rotation: the same for its orientation residual.
        env_id: "" (the twin is of no env; generation checks the source's start instead).
    """

    robot: str = "Panda"
    base_pose: tuple[float, ...] = _IDENTITY_POSE
    initial_pose: tuple[float, ...] | None = None
    control_period: float = DEFAULT_CONTROL_PERIOD
    substeps: int = 0
    kp: float = 300.0
    damping_ratio: float = 1.0
    latency: int = 0
    tool_quat: tuple[float, ...] | None = None
    ik_iterations: int = 20
    reach_position: float = math.inf
    reach_rotation: float = math.inf
    env_id: str = ""
    _sim: Any = field(default=None, init=False, repr=False)
    _start: Any = field(default=None, init=False, repr=False)
    _cache: dict[bytes, NDArray[np.float64]] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.robot not in ROBOTS:
            raise ConfigError(f"arm_simulation.robot must be one of {list(ROBOTS)}, got {self.robot!r}")
        self.base_pose = _pose(self.base_pose, "base_pose")
        if self.initial_pose is not None:
            self.initial_pose = _pose(self.initial_pose, "initial_pose")
        if self.tool_quat is None:
            self.tool_quat = _default_tool_quat()
        quat = np.asarray(self.tool_quat, float)
        if quat.shape != (4,) or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-9:
            raise ConfigError(f"arm_simulation.tool_quat must be 4 finite numbers (w, x, y, z), got {self.tool_quat!r}")
        self.tool_quat = tuple((quat / np.linalg.norm(quat)).tolist())
        for name in ("control_period", "kp", "damping_ratio"):
            value = getattr(self, name)
            if not (
                isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0
            ):
                raise ConfigError(f"arm_simulation.{name} must be a positive number, got {value!r}")
        for name in ("latency", "substeps"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ConfigError(f"arm_simulation.{name} must be a non-negative integer, got {value!r}")
        if self.substeps == 0:
            self.substeps = max(1, round(self.control_period / _TIMESTEP))

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.update(_sim=None, _start=None, _cache={})
        return state

    # --- the model ---------------------------------------------------------------------------
    def _simulation(self) -> _Simulation:
        if self._sim is None:
            self._sim = _Simulation(
                self.robot, np.asarray(self.base_pose), self.substeps, self.control_period, self.ik_iterations
            )
        return self._sim

    def _site_target(self, pose: NDArray[np.float64]) -> NDArray[np.float64]:
        from demogen_gym.geometry.pose import quat_conjugate

        tool = np.asarray(self.tool_quat)
        return np.concatenate([pose[:3], _quat_multiply(pose[3:7], np.asarray(quat_conjugate(tool)))])

    def _ee_pose(self, site: NDArray[np.float64]) -> NDArray[np.float64]:
        from demogen_gym.geometry.pose import canonical_quat

        return np.concatenate([site[:3], canonical_quat(_quat_multiply(site[3:], np.asarray(self.tool_quat)))])

    def start(self) -> tuple[NDArray[np.float64], float]:
        """The start configuration (``qpos``) and how far (m) its EE lies from ``initial_pose`` (0 without one)."""
        if self._start is None:
            import mujoco

            sim = self._simulation()
            q = sim.home.copy()
            gap = 0.0
            if self.initial_pose is not None:
                sim.data.qpos[:] = q
                target = self._site_target(np.asarray(self.initial_pose))
                initial = q[sim.qpos]
                for _ in range(_START_ITERATIONS // sim.ik.max_iterations):
                    result = sim.ik.solve(sim.data, target, initial=initial)
                    initial = result.joint_targets
                    if result.reached:
                        break
                q[sim.qpos] = result.joint_targets
                gap = result.position_error
            sim.data.qpos[:] = q
            mujoco.mj_forward(sim.model, sim.data)
            self._start = (q, float(gap))
        return self._start[0].copy(), self._start[1]

    def joint_targets(self, positions: NDArray[np.float64], quats: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(T, n)`` joint targets of EE targets ``(T, 3)``, ``(T, 4)``: IK warm-started along the sequence."""
        positions, quats = np.asarray(positions, float), np.asarray(quats, float)
        key = positions.tobytes() + quats.tobytes()
        if key not in self._cache:
            sim = self._simulation()
            q, _ = self.start()
            sim.data.qpos[:] = q
            previous = q[sim.qpos]
            out = np.empty((len(positions), len(sim.qpos)))
            for t, (p, r) in enumerate(zip(positions, quats, strict=True)):
                previous = sim.ik.solve(
                    sim.data, self._site_target(np.concatenate([p, r])), initial=previous
                ).joint_targets
                out[t] = previous
            if len(self._cache) > 4:
                self._cache.clear()
            self._cache[key] = out
        return self._cache[key]

    def execute(self, joint_targets: NDArray[np.float64], grip: NDArray[np.float64]) -> NDArray[np.float64]:
        """EE poses ``(T, 7)`` before each of the joint targets ``(T, n)`` (with ``grip`` ``(T,)``), from the start."""
        import mujoco

        sim = self._simulation()
        m, d = sim.model, sim.data
        q0, _ = self.start()
        d.qpos[:] = q0
        d.qvel[:] = 0.0
        d.act[:] = 0.0
        d.ctrl[:] = 0.0
        d.time = 0.0
        mujoco.mj_forward(m, d)
        n = len(joint_targets)
        closing = np.where(np.asarray(grip, float) > 0.5, 1.0, -1.0)
        if self.latency:
            joint_targets = np.concatenate(
                [np.tile(q0[sim.qpos], (self.latency, 1)), joint_targets[: n - self.latency]]
            )
            closing = np.concatenate([np.full(self.latency, -1.0), closing[: n - self.latency]])
        kp, kd = float(self.kp), 2.0 * math.sqrt(self.kp) * float(self.damping_ratio)
        qa, dofs, acts = sim.qpos, sim.dofs, sim.arm_actuators
        low, high = sim.torque_low, sim.torque_high
        vector, product = sim._vector, sim._product
        vector[:] = 0.0
        finger = np.zeros_like(sim.finger_step)
        poses = np.empty((n, 7))
        for t in range(n):
            poses[t] = self._ee_pose(sim.site_pose())
            goal = joint_targets[t]
            finger = np.clip(finger + sim.finger_step * closing[t], -1.0, 1.0)
            d.ctrl[sim.finger_actuators] = sim.finger_bias + sim.finger_weight * finger
            for _ in range(sim.substeps):
                mujoco.mj_step1(m, d)
                vector[dofs] = (goal - d.qpos[qa]) * kp - d.qvel[dofs] * kd
                mujoco.mj_mulM(m, d, product, vector)
                d.ctrl[acts] = np.minimum(np.maximum(product[dofs] + d.qfrc_bias[dofs], low), high)
                mujoco.mj_step2(m, d)
        return poses

    # --- ArmPredictor ------------------------------------------------------------------------
    def predict(
        self, positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Observed EE positions ``(T, 3)`` and orientations ``(T, 4)`` of one target sequence, executed."""
        poses = self.execute(self.joint_targets(positions, quats), grip)
        return poses[:, :3], poses[:, 3:]

    def check_source(self, first_pose: NDArray[np.float64], where: str) -> None:
        """Refuse a source whose first observed EE position the arm cannot start at.

        Raises:
            ConfigError: naming ``where`` (the source), the distance and the tolerance.
        """
        import mujoco

        from demogen_gym.robots.arm_simulation import RESET_TOLERANCE

        arm = self if self.initial_pose is not None else replace(self, initial_pose=tuple(first_pose[:7]))
        q, _ = arm.start()
        sim = arm._simulation()
        sim.data.qpos[:] = q
        mujoco.mj_forward(sim.model, sim.data)
        gap = float(np.linalg.norm(sim.site_pose()[:3] - np.asarray(first_pose, float)[:3]))
        if gap > RESET_TOLERANCE:
            raise ConfigError(
                f"arm_simulation: {where} starts {gap * 1000:.1f} mm from the nearest pose the {self.robot} model "
                f"at base_pose {list(np.round(self.base_pose, 4))} reaches (at most {RESET_TOLERANCE * 1000:.0f} mm): "
                "the twin would not start where the source did"
            )

    def close(self) -> None:
        """Drop the model (a later prediction builds a new one)."""
        self._sim, self._start = None, None
        self._cache.clear()


def _pose(value: Any, name: str) -> tuple[float, ...]:
    pose = np.asarray(value, float) if isinstance(value, list | tuple | np.ndarray) else np.full(1, np.nan)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)) or np.linalg.norm(pose[3:]) < 1e-9:
        raise ConfigError(f"arm_simulation.{name} must be 7 finite numbers [x, y, z, qw, qx, qy, qz], got {value!r}")
    pose[3:] /= np.linalg.norm(pose[3:])
    return tuple(pose.tolist())


def source_targets(source: SourceDemo) -> tuple[NDArray[np.float64], ...]:
    """The source's target positions ``(T, 3)``, quaternions ``(T, 4)``, grip ``(T,)``, observed EE ``(T, 7)``."""
    from demogen_gym.generation.action_adaptation import arm_columns

    action_pose, proprio_pose = arm_columns(source.action_layout)[0], arm_columns(source.agent_pos_layout)[0]
    a = np.asarray(source.actions, float)
    p = np.asarray(source.agent_pos, float)
    seen = np.concatenate([p[:, proprio_pose.position], p[:, proprio_pose.quaternion]], axis=1)
    grip = source.action_layout.closed(a, action_pose.arm).astype(float)
    return a[:, action_pose.position], a[:, action_pose.quaternion], grip, seen


def fit_robot_twin(
    arm: RobotModelArm,
    source: SourceDemo,
    latencies: Sequence[int] | None = None,
    max_evaluations: int = FIT_EVALUATIONS,
) -> tuple[RobotModelArm, float]:
    """The controller model's gains (and latency) fitted to the one source.

    The source is an execution of known targets by the real arm: the twin executing the same
    targets from the source's first pose should observe the same EE. Nelder-Mead (scipy) over
    ``log2 kp`` and ``log2 ζ`` from the arm's own values (first steps ×1.4 each way; ``kp``
    kept in [1, 1e5], ``ζ`` in [0.05, 20]) minimises the mean distance between the twin's EE
    position and the source's observed one over its frames; the IK is solved once (it does not
    depend on the gains), each evaluation is one integration of the physics (robosuite's
    Panda, 25 substeps a period: ~0.1 s for 100 targets).

    Args:
        arm: the twin as it starts (``initial_pose`` None: set to the source's first pose).
        source: the one source.
        latencies: the control latencies (periods) to try, each with its own fit, the best
            kept (default: the arm's own only).
        max_evaluations: executions per latency at most.

    Returns:
        The fitted arm and its mean EE position error on the source (m).
    """
    from scipy.optimize import minimize

    positions, quats, grip, seen = source_targets(source)
    if arm.initial_pose is None:
        arm = replace(arm, initial_pose=tuple(seen[0]))
    joint_targets = arm.joint_targets(positions, quats)
    x0 = np.log2([arm.kp, arm.damping_ratio])
    best: tuple[RobotModelArm, float] | None = None
    for k in [arm.latency] if latencies is None else [int(k) for k in latencies]:
        candidate = replace(arm, latency=k)
        candidate._sim, candidate._start = arm._simulation(), arm._start  # one model, one start for all

        def gains(x: NDArray[np.float64]) -> tuple[float, float]:
            return float(np.clip(2.0 ** x[0], *_KP_RANGE)), float(np.clip(2.0 ** x[1], *_ZETA_RANGE))

        def error(x: NDArray[np.float64], candidate: RobotModelArm = candidate) -> float:
            candidate.kp, candidate.damping_ratio = gains(x)
            e = float(np.linalg.norm(candidate.execute(joint_targets, grip)[:, :3] - seen[:, :3], axis=1).mean())
            return e if math.isfinite(e) else 1.0

        simplex = np.vstack([x0, x0 + 0.5 * np.eye(2)])
        result = minimize(
            error,
            x0,
            method="Nelder-Mead",
            options={"initial_simplex": simplex, "xatol": 0.01, "fatol": 1e-6, "maxfev": max_evaluations},
        )
        kp, zeta = gains(result.x)
        fitted = replace(arm, kp=kp, damping_ratio=zeta, latency=k)
        if best is None or float(result.fun) < best[1]:
            best = (fitted, float(result.fun))
    assert best is not None
    return best


def top_down_tool_quat(first_quat: Sequence[float]) -> tuple[float, ...]:
    """The ``tool_quat`` under which the EE orientation ``first_quat`` means the fingers pointing down.

    For data whose EE frame is not the project's (the DemoGen release's real demos start at the
    identity orientation): the source's first attitude is taken to be the gripper straight
    down, closing along the world y (the project's ``TOP_DOWN_QUAT``). An assumption about
    the data, stated where it is used; ``first_quat`` ``TOP_DOWN_QUAT`` gives the default.
    """
    from demogen_gym.envs.robosuite_env import EE_FROM_SITE_QUAT
    from demogen_gym.geometry.pose import TOP_DOWN_QUAT, quat_conjugate

    down = _quat_multiply(np.asarray(EE_FROM_SITE_QUAT), np.asarray(quat_conjugate(np.asarray(TOP_DOWN_QUAT))))
    quat = _quat_multiply(down, np.asarray(first_quat, float))
    return tuple((quat / np.linalg.norm(quat)).tolist())


def twin_from_table(table: Mapping[str, Any], source: SourceDemo, where: str) -> RobotModelArm:
    """The generation config's ``arm_simulation = {robot = ...}`` table as a fitted, checked twin.

    The twin starts at the source's first observed EE pose; with ``fit = true`` its gains (and
    with ``fit_latency = K`` its latency, 0 to K periods) are fitted to the source
    (:func:`fit_robot_twin`). Its mean EE residual on the source, fitted or not, above
    ``max_residual`` (default :data:`DEFAULT_MAX_RESIDUAL`) refuses generation: a twin that
    misses the one execution it was fitted on would put the synthetic arm where no arm is.

    Keys (checked by the config schema): ``robot``, ``base_pose`` (identity), ``control_period``
    (:data:`DEFAULT_CONTROL_PERIOD`), ``kp`` (300), ``damping_ratio`` (1), ``latency`` (0),
    ``tool_quat`` (``"project"``; ``"first_top_down"``: :func:`top_down_tool_quat` of the
    source's first orientation; or ``[qw, qx, qy, qz]``), ``fit``, ``fit_latency``,
    ``max_residual`` (m).

    Raises:
        ConfigError: a source the model cannot start at (:meth:`RobotModelArm.check_source`).
        GenerationError: a residual above ``max_residual`` (one line, with both).
    """
    positions, quats, grip, seen = source_targets(source)
    tool = table.get("tool_quat", "project")
    arm = RobotModelArm(
        table["robot"],
        base_pose=tuple(table.get("base_pose", _IDENTITY_POSE)),
        initial_pose=tuple(seen[0]),
        control_period=float(table.get("control_period", DEFAULT_CONTROL_PERIOD)),
        kp=float(table.get("kp", 300.0)),
        damping_ratio=float(table.get("damping_ratio", 1.0)),
        latency=table.get("latency", 0),
        tool_quat=(
            None if tool == "project" else top_down_tool_quat(seen[0, 3:]) if tool == "first_top_down" else tuple(tool)
        ),
    )
    arm.check_source(seen[0], where)  # out of the model's reach: before any fit
    if table.get("fit"):
        latencies = range(table["fit_latency"] + 1) if "fit_latency" in table else None
        arm, error = fit_robot_twin(arm, source, latencies=latencies)
        print(
            f"arm_simulation: {arm.robot} twin fitted to {where} episode {source.index}: kp {arm.kp:.4g}, "
            f"damping ratio {arm.damping_ratio:.3g}, latency {arm.latency} ({error * 1e3:.2f} mm mean)"
        )
    else:
        error = float(np.linalg.norm(arm.predict(positions, quats, grip)[0] - seen[:, :3], axis=1).mean())
    limit = float(table.get("max_residual", DEFAULT_MAX_RESIDUAL))
    if error > limit:
        raise GenerationError(
            f"arm_simulation: the {arm.robot} twin{' (fitted)' if table.get('fit') else ''} misses {where} by "
            f"{error * 1e3:.2f} mm (mean EE residual) > max_residual {limit * 1e3:.2f} mm: refusing to generate with it"
        )
    return arm
