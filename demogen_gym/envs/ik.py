"""Absolute EE-pose inverse kinematics on mink, for any MuJoCo arm driven by joint targets.

:class:`PoseIK` turns a target EE pose 7-vector (world frame, quaternion w, x, y, z) into
joint-position targets for the controlled joints, iterating mink's differential IK (a
damped QP with joint limits, solver ``"daqp"``) a bounded number of times per call. Every
solve returns an :class:`IKResult` that says whether the target was reached and by how
much it was missed, so that an unreachable target is reported rather than silently
replaced by the nearest reachable pose.

Example:
    >>> import mujoco
    >>> xml = '''<mujoco><worldbody><body name="l1"><joint name="j1" axis="0 0 1" range="-170 170"/>
    ...   <geom type="capsule" size=".02" fromto="0 0 0 .3 0 0"/><body name="l2" pos=".3 0 0">
    ...   <joint name="j2" axis="0 0 1" range="-170 170"/><geom type="capsule" size=".02" fromto="0 0 0 .3 0 0"/>
    ...   <site name="ee" pos=".3 0 0"/></body></body></worldbody></mujoco>'''
    >>> model = mujoco.MjModel.from_xml_string(xml)
    >>> ik = PoseIK(model, "ee", "site", ["j1", "j2"], orientation_cost=0.0)
    >>> result = ik.solve(mujoco.MjData(model), [0.3, 0.3, 0.0, 1.0, 0.0, 0.0, 0.0])
    >>> bool(result.reached)
    True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mink
import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import InvalidPoseError
from demogen_gym.geometry.pose import POS, POSE_DIM, QUAT, canonical_quat, normalize_quat, quat_angle

__all__ = ["IKResult", "PoseIK"]

_FRAME_TYPES = ("site", "body")


@dataclass(frozen=True)
class IKResult:
    """The outcome of one IK solve.

    Attributes:
        joint_targets: positions of the controlled joints (rad or m), in the order given
            to :class:`PoseIK`; the best configuration found even when the target was missed.
        position_error: distance (m) between the target and the EE of ``joint_targets``.
        orientation_error: angle (rad) between the target and that EE orientation.
        reached: both errors within the solver's tolerances.
        iterations: QP iterations used.
    """

    joint_targets: NDArray[np.float64]
    position_error: float
    orientation_error: float
    reached: bool
    iterations: int


class _FreezeTask(mink.Task):
    """Penalises motion of the dofs the IK must not move (other arms, fingers, free objects).

    mink solves over every dof of the model; a heavy zero-velocity task keeps the
    uncontrolled ones still without building a second, arm-only model.
    """

    def __init__(self, nv: int, dofs: NDArray[np.int64], cost: float) -> None:
        super().__init__(cost=np.full(len(dofs), cost), gain=1.0)
        self._jacobian = np.zeros((len(dofs), nv))
        self._jacobian[np.arange(len(dofs)), dofs] = 1.0

    def compute_error(self, configuration: mink.Configuration) -> NDArray[np.float64]:
        return np.zeros(self._jacobian.shape[0])

    def compute_jacobian(self, configuration: mink.Configuration) -> NDArray[np.float64]:
        return self._jacobian


class PoseIK:
    """Absolute EE-pose IK for the joints of one arm.

    Args:
        model: the compiled model (it is not modified; the solver keeps its own ``MjData``).
        frame: name of the EE site or body.
        frame_type: ``"site"`` or ``"body"``.
        joints: names of the controlled hinge or slide joints, in the order of the returned
            targets.
        max_iterations: QP iterations per :meth:`solve` at most.
        position_tolerance: position error (m) under which the target counts as reached.
        orientation_tolerance: orientation error (rad) under which it counts as reached.
        orientation_cost: weight of the orientation error relative to position (1 = 1 rad
            weighs as 1 m); 0 solves for position only (then orientation never blocks
            ``reached``).
        damping: Levenberg-Marquardt damping of the QP (keeps steps bounded near singularities).
        solver: QP solver name passed to mink (``"daqp"`` is the one installed with mink 0.0.13).

    Raises:
        ValueError: for an unknown frame type, frame or joint, or a joint that is not a
            hinge or slide.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        frame: str,
        frame_type: str,
        joints: Sequence[str],
        max_iterations: int = 30,
        position_tolerance: float = 1e-3,
        orientation_tolerance: float = np.deg2rad(0.5),
        orientation_cost: float = 1.0,
        damping: float = 1e-3,
        solver: str = "daqp",
    ) -> None:
        if frame_type not in _FRAME_TYPES:
            raise ValueError(f"frame_type must be one of {_FRAME_TYPES}, got {frame_type!r}")
        try:
            (model.site if frame_type == "site" else model.body)(frame)
        except KeyError:
            raise ValueError(f"model has no {frame_type} named {frame!r}") from None
        if max_iterations < 1:
            raise ValueError(f"max_iterations must be at least 1, got {max_iterations}")
        self.model = model
        self.frame, self.frame_type = frame, frame_type
        self.joints = tuple(joints)
        self.max_iterations = max_iterations
        self.position_tolerance = position_tolerance
        self.orientation_tolerance = orientation_tolerance
        self.solver = solver
        self.damping = damping
        qpos_adr, dof_adr = [], []
        for name in self.joints:
            try:
                jnt = model.joint(name)
            except KeyError:
                raise ValueError(f"model has no joint named {name!r}") from None
            if int(jnt.type[0]) not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                raise ValueError(f"joint {name!r} is not a hinge or slide joint")
            qpos_adr.append(int(jnt.qposadr[0]))
            dof_adr.append(int(jnt.dofadr[0]))
        self._qpos_adr = np.asarray(qpos_adr)
        ids = [model.joint(n).id for n in self.joints]
        self._limited = model.jnt_limited[ids].astype(bool)
        self._low, self._high = model.jnt_range[ids].T.copy()
        self._keep = np.ones(model.nq, bool)
        self._keep[self._qpos_adr] = False
        frozen = np.setdiff1d(np.arange(model.nv), dof_adr)
        self._config = mink.Configuration(model)
        self._frame_task = mink.FrameTask(
            frame, frame_type, position_cost=1.0, orientation_cost=orientation_cost, lm_damping=1.0
        )
        self._check_orientation = orientation_cost > 0.0
        self._tasks: list[mink.Task] = [self._frame_task]
        if len(frozen):
            self._tasks.append(_FreezeTask(model.nv, frozen, cost=1e3))
        self._limits = [mink.ConfigurationLimit(model)]

    @property
    def qpos_addresses(self) -> NDArray[np.int64]:
        """``qpos`` indices of the controlled joints (in the order of the targets)."""
        return self._qpos_adr.copy()

    def frame_pose(self, data: mujoco.MjData) -> NDArray[np.float64]:
        """World pose 7-vector of the EE frame in ``data`` (its kinematics must be current)."""
        if self.frame_type == "site":
            s = data.site(self.frame)
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, s.xmat)
            return np.concatenate([s.xpos, canonical_quat(quat)])
        b = data.body(self.frame)
        return np.concatenate([b.xpos, canonical_quat(b.xquat)])

    def solve(self, data: mujoco.MjData, target: ArrayLike, initial: ArrayLike | None = None) -> IKResult:
        """Joint targets that put the EE frame at ``target``.

        Args:
            data: the current simulator state (read, not written); joints that are not
                controlled keep their values from it.
            target: EE pose 7-vector ``(x, y, z, qw, qx, qy, qz)`` in the world frame.
            initial: controlled-joint values to start from (e.g. the previous solution, so
                that successive targets give a smooth joint path); the current ones by default.

        Returns:
            The best joint targets found and whether they reach the target.

        Raises:
            InvalidPoseError: if ``target`` is not 7 finite numbers with a non-zero quaternion.
        """
        t = np.asarray(target, dtype=np.float64).reshape(-1)
        if t.shape != (POSE_DIM,) or not np.all(np.isfinite(t)):
            raise InvalidPoseError(f"IK target must be 7 finite numbers [x, y, z, qw, qx, qy, qz], got {t.tolist()}")
        t[QUAT] = normalize_quat(t[QUAT])
        q = data.qpos.copy()
        if initial is not None:
            q[self._qpos_adr] = np.asarray(initial, dtype=np.float64)
        # Start strictly inside the limits: a start outside makes the limit QP infeasible.
        arm = q[self._qpos_adr]
        q[self._qpos_adr] = np.where(self._limited, np.clip(arm, self._low + 1e-6, self._high - 1e-6), arm)
        frozen_q = q.copy()
        self._config.update(q)
        self._frame_task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3(t[QUAT]), t[POS]))
        iterations = 0
        pos_err, ori_err = self._errors(t)
        for iterations in range(1, self.max_iterations + 1):
            if self._within(pos_err, ori_err):
                iterations -= 1
                break
            try:
                vel = mink.solve_ik(
                    self._config, self._tasks, 1.0, self.solver, damping=self.damping, limits=self._limits
                )
            except mink.NoSolutionFound:
                break
            self._config.integrate_inplace(vel, 1.0)
            # Uncontrolled joints stay exactly where the simulator has them.
            qn = self._config.q.copy()
            qn[self._keep] = frozen_q[self._keep]
            self._config.update(qn)
            pos_err, ori_err = self._errors(t)
        joint_targets = self._config.q[self._qpos_adr].copy()
        return IKResult(joint_targets, pos_err, ori_err, self._within(pos_err, ori_err), iterations)

    def _errors(self, target: NDArray[np.float64]) -> tuple[float, float]:
        pose = self.frame_pose(self._config.data)
        return float(np.linalg.norm(pose[POS] - target[POS])), float(quat_angle(pose[QUAT], target[QUAT]))

    def _within(self, pos_err: float, ori_err: float) -> bool:
        ori_ok = ori_err <= self.orientation_tolerance or not self._check_orientation
        return pos_err <= self.position_tolerance and ori_ok
