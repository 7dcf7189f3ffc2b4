"""What every MuJoCo-backed DemoGen task env shares, whatever drives its arm.

:class:`MujocoTaskEnv` holds the parts of the observation, action and reset contract that
do not depend on the backend: the constructor (task, object ranges, camera, renderer,
spaces, reach box, labels), the camera attributes, object poses, reset-option parsing,
absolute-action parsing and the rendered observation. The MetaWorld env (mocap) and the
robosuite env (IK + joint control) subclass it and add only how the simulation is built
(:meth:`MujocoTaskEnv._build_simulation`, :meth:`MujocoTaskEnv._finish_build`), how the
arm is moved and how objects are placed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.error import ResetNeeded
from numpy.typing import ArrayLike, NDArray

from demogen_gym.data import keys
from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.envs.rebuild import RebuildOnPickle
from demogen_gym.envs.rendering import SceneRenderer, geom_label_table, hide_arm
from demogen_gym.envs.spaces import action_space, observation_space, parse_action
from demogen_gym.envs.task import Task, range_name
from demogen_gym.exceptions import InvalidPoseError, UnknownObjectError, WorkspaceError
from demogen_gym.geometry.camera import MAX_DEPTH, CameraSpec, mujoco_to_opencv
from demogen_gym.geometry.pose import (
    POS,
    QUAT,
    TOP_DOWN_QUAT,
    canonical_quat,
    matrix_to_pose,
    normalize_quat,
    pose_to_matrix,
)

__all__ = ["CAMERA_NAME", "MujocoTaskEnv"]

CAMERA_NAME = "demogen_camera"
"""The camera DemoGen adds to every backend's model."""
_REST_TOL = 1e-3
"""How far below its resting height (m) a moved object may be placed (the workspace's z tolerance)."""
_JOINT_DOFS = {
    int(mujoco.mjtJoint.mjJNT_FREE): 6,
    int(mujoco.mjtJoint.mjJNT_BALL): 3,
    int(mujoco.mjtJoint.mjJNT_SLIDE): 1,
    int(mujoco.mjtJoint.mjJNT_HINGE): 1,
}


def _descends_from(model: mujoco.MjModel, body: int, root: int) -> bool:
    """Whether ``body`` is ``root`` or lies in its subtree."""
    while body not in (root, 0):
        body = int(model.body_parentid[body])
    return body == root


class MujocoTaskEnv(RebuildOnPickle, gym.Env):
    """Base of the MuJoCo task envs: one constructor, backend hooks.

    A backend subclass sets :attr:`hidden_arm` and implements :meth:`_build_simulation`
    (build the simulator with :data:`CAMERA_NAME` in its model; return its model and
    data), :meth:`_finish_build` (what the backend needs once the renderer and spaces
    exist), ``ee_pose``, ``gripper_opening``, ``privileged_state``, ``reset``, ``step``
    and ``close``.

    Pickling or copying an env (``pickle.dumps``, ``copy.deepcopy``) gives a fresh env made
    with the same arguments (:class:`~demogen_gym.envs.rebuild.RebuildOnPickle`): reset it,
    and it gives the original's observations for the same seed.

    Args:
        task: the task record (objects, ranges, crop, reach box, camera, success test).
        ranges: ``"evaluation"`` (default) or ``"generation"``: which of the task's
            two object ranges resets sample from.
        camera: the depth camera's placement and resolution (the task's by default).
        rgb: also render colour.
        labels: also render per-pixel object labels.
        terminate_on_success: end the episode at the first successful step.
        render_mode: ``"rgb_array"`` or ``"depth_array"`` for :meth:`render`.
        show_arm: let the camera see the arm's links before the wrist (hidden by default:
            see :func:`~demogen_gym.envs.rendering.hide_arm`).
        obstacles: static obstacle shapes added to the scene — a ``.json``/``.toml`` path or a
            list of shape tables (:func:`~demogen_gym.generation.obstacles.load_obstacles`);
            every step's info then counts their contacts with the robot or an object
            (``info[keys.INFO_OBSTACLE_CONTACTS]``, 0 without obstacles).
        workspace: the former name of ``ranges`` (still accepted).

    Attributes:
        task: the task record.
        obstacles: the obstacle shapes in the scene (empty without).
        range_name: ``"evaluation"`` or ``"generation"``, the object ranges in use.
        workspace: the :class:`~demogen_gym.geometry.workspace.Workspace` (object ranges) resets
            sample from and validate against.
        camera: the :class:`~demogen_gym.geometry.camera.CameraSpec` of the depth camera.
        render_observations: when False, observations carry no image (depth at its
            maximum, i.e. no valid point) — for rollouts that only need the privileged
            state. Settable at any time.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 80}
    _episode_over = False  # set by a terminating step, cleared by reset
    hidden_arm: ClassVar[tuple[str, str]]
    """``(base, wrist)`` for :func:`~demogen_gym.envs.rendering.hide_arm`: the links hidden unless ``show_arm``."""
    action_layout: ClassVar[Layout] = SINGLE_ARM
    """The parts of an action (the collector stores it with the dataset)."""
    agent_pos_layout: ClassVar[Layout] = SINGLE_ARM
    """The parts of ``agent_pos``."""

    def __init__(
        self,
        task: Task,
        ranges: str | None = None,
        camera: CameraSpec | None = None,
        rgb: bool = False,
        labels: bool = False,
        terminate_on_success: bool = True,
        render_mode: str | None = None,
        show_arm: bool = False,
        obstacles: str | Sequence[Mapping[str, Any]] | None = None,
        workspace: str | None = None,
    ) -> None:
        from demogen_gym.envs.obstacle_geoms import ContactCounter
        from demogen_gym.generation.obstacles import load_obstacles

        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.obstacles = load_obstacles(obstacles)  # before the build: backends add them to their model
        self.task = task
        self.range_name = range_name(ranges, workspace)
        self.workspace = task.workspace(self.range_name)
        self.camera = camera or task.camera
        self.render_mode = render_mode
        self._rgb = rgb
        self._labels = labels
        self.terminate_on_success = terminate_on_success
        self.render_observations = True

        self.model, self.data = self._build_simulation()
        self._obstacle_contacts = ContactCounter(self.model) if self.obstacles else None
        self.show_arm = show_arm
        if not show_arm:
            hide_arm(self.model, *self.hidden_arm)
        geom_labels = geom_label_table(self.model, [o.label_bodies for o in task.objects.values()])
        self._renderer: SceneRenderer | None = SceneRenderer(
            self.model, CAMERA_NAME, self.camera.width, self.camera.height, geom_labels, name=task.env_id
        )
        self._pose_body_ids = {name: self.model.body(o.pose_body).id for name, o in task.objects.items()}
        self._reach_low = np.asarray(task.reach_low, dtype=np.float64)
        self._reach_high = np.asarray(task.reach_high, dtype=np.float64)
        self._set_spaces(len(task.objects))
        self._gripper_command = -1.0
        self._target_quat = np.asarray(TOP_DOWN_QUAT)
        self._finish_build()

    @property
    def workspace_name(self) -> str:
        """The former name of :attr:`range_name`."""
        return self.range_name

    def _build_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        """Build the backend's simulator for ``self.task`` and ``self.camera``; return its model and data.

        The model must have the camera :data:`CAMERA_NAME` and an offscreen buffer as large
        as the camera's image. Called once, before the renderer and the spaces exist.
        """
        raise NotImplementedError

    def _finish_build(self) -> None:
        """Backend set-up that needs the renderer, the object body ids or the spaces (none by default)."""

    def _obstacle_step_start(self) -> None:
        """Start counting a step's obstacle contacts (also at reset, so that it reports 0)."""
        if self._obstacle_contacts is not None:
            self._obstacle_contacts.start_step()

    def _obstacle_substep(self) -> None:
        """Record the obstacle contacts after one physics substep."""
        if self._obstacle_contacts is not None:
            self._obstacle_contacts.observe(self.data)

    @property
    def obstacle_contacts(self) -> int:
        """Contacts of the last step between an obstacle and the robot or an object (0 without obstacles)."""
        return 0 if self._obstacle_contacts is None else self._obstacle_contacts.count

    def _check_running(self) -> None:
        """Raise :class:`~gymnasium.error.ResetNeeded` for a step after the episode terminated (as the real robot)."""
        if self._episode_over:
            raise ResetNeeded("the episode has terminated: call reset() before step()")

    def _end_step(self, terminated: bool) -> bool:
        self._episode_over = bool(terminated)
        return self._episode_over

    def _set_spaces(self, num_objects: int) -> None:
        """The observation and action spaces every backend shares (after ``_reach_low/high``)."""
        labels = num_objects if self._labels else None
        self.observation_space = observation_space(
            self.camera.height, self.camera.width, self._rgb, labels, self.agent_pos_layout
        )
        self.action_space = action_space(self._reach_low, self._reach_high, self.action_layout)

    @property
    def object_names(self) -> tuple[str, ...]:
        """The task's objects; point label k is ``object_names[k - 1]``."""
        return self.task.object_names

    @property
    def camera_intrinsics(self) -> NDArray[np.float64]:
        """3x3 pinhole K of the depth camera."""
        return self.camera.intrinsics

    @property
    def camera_extrinsics(self) -> NDArray[np.float64]:
        """4x4 world-from-camera transform (OpenCV axes), read from the compiled model."""
        cam = self.data.cam(CAMERA_NAME)
        return mujoco_to_opencv(cam.xmat.reshape(3, 3), cam.xpos)

    def object_poses(self) -> dict[str, NDArray[np.float64]]:
        """World pose 7-vector of every object's reference body."""
        return {
            name: np.concatenate([self.data.xpos[b], canonical_quat(self.data.xquat[b])])
            for name, b in self._pose_body_ids.items()
        }

    def move_object(self, name: str, pose: ArrayLike) -> None:
        """Teleport object ``name`` to the world pose ``pose`` in the middle of an episode.

        The disturbance of the paper's ADR: the object is displaced between two steps, its
        velocities zeroed, and the next observation shows it at its new place. A free-jointed
        object (a cube) has its joint's ``qpos`` written; an object fixed to the world (the
        button box, the toaster, the drawer case) has the model pose of its topmost jointless
        body moved, so the parts jointed to it (the button, the lever) move with it and keep
        their joint state.

        Args:
            name: one of :attr:`object_names`.
            pose: ``[x, y, z, qw, qx, qy, qz]`` of the object's reference body; the quaternion is
                normalised. It must lie over the table (the task's crop box in x, y) and not below
                the object's resting height.

        Raises:
            UnknownObjectError: ``name`` is not one of the task's objects.
            InvalidPoseError: ``pose`` is not 7 finite numbers with a non-zero quaternion.
            WorkspaceError: the pose is off the table or sunk into it, or the object's body can
                be neither teleported nor moved with its fixed parent.
        """
        if name not in self._pose_body_ids:
            raise UnknownObjectError(
                f"move_object: unknown object {name!r}; this task's objects are {list(self.object_names)}"
            )
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.shape != (7,) or not np.all(np.isfinite(p)):
            raise InvalidPoseError(
                f"move_object({name!r}): pose must be 7 finite numbers [x, y, z, qw, qx, qy, qz], "
                f"got {np.asarray(pose).tolist()}"
            )
        p[QUAT] = normalize_quat(p[QUAT])
        self._check_physical(name, p)
        b = self._pose_body_ids[name]
        m = self.model
        if m.body_jntnum[b] == 1 and m.jnt_type[m.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE:
            j = m.body_jntadr[b]
            self.data.qpos[m.jnt_qposadr[j] : m.jnt_qposadr[j] + 7] = p
            self.data.qvel[m.jnt_dofadr[j] : m.jnt_dofadr[j] + 6] = 0.0
        else:
            root = b  # the topmost jointless ancestor: the body the object's placement moves
            while m.body_jntnum[root] == 0 and m.body_parentid[root] != 0:
                root = int(m.body_parentid[root])
            if m.body_jntnum[root] != 0:
                raise WorkspaceError(
                    f"move_object({name!r}): body {m.body(b).name!r} is jointed to the robot or another "
                    "body; only free-jointed or world-fixed objects can be moved"
                )
            # new root pose = new body pose · (body pose in the root's frame)
            world_from_body = pose_to_matrix(np.concatenate([self.data.xpos[b], self.data.xquat[b]]))
            world_from_root = pose_to_matrix(np.concatenate([self.data.xpos[root], self.data.xquat[root]]))
            new_root = matrix_to_pose(pose_to_matrix(p) @ np.linalg.inv(world_from_body) @ world_from_root)
            m.body_pos[root] = new_root[POS]
            m.body_quat[root] = new_root[QUAT]
            # The parts jointed to the object (button, lever) keep their joint positions, at rest.
            for j in range(m.njnt):
                if _descends_from(m, int(m.jnt_bodyid[j]), root):
                    dof, ndof = m.jnt_dofadr[j], _JOINT_DOFS[int(m.jnt_type[j])]
                    self.data.qvel[dof : dof + ndof] = 0.0
        mujoco.mj_forward(m, self.data)

    def _check_physical(self, name: str, p: NDArray[np.float64]) -> None:
        """Raise :class:`WorkspaceError` if ``p`` puts object ``name`` off the table or into it."""
        low, high = np.asarray(self.task.crop.low), np.asarray(self.task.crop.high)
        for axis, i in (("x", 0), ("y", 1)):
            if not low[i] <= p[i] <= high[i]:
                raise WorkspaceError(
                    f"move_object({name!r}): {axis} = {p[i]:.4f} is off the table; "
                    f"expected [{low[i]:.4f}, {high[i]:.4f}]"
                )
        rest = self.workspace.range_of(name).z
        if not rest - _REST_TOL <= p[2] <= high[2]:
            raise WorkspaceError(
                f"move_object({name!r}): z = {p[2]:.4f} must lie between the resting height "
                f"{rest:.4f} and the top of the workspace {high[2]:.4f}"
            )

    def _reset_poses(self, options: dict[str, Any] | None) -> dict[str, NDArray[np.float64]]:
        """The episode's object poses: the requested ones (validated), the rest sampled.

        ``options[keys.OPT_CHECK_RANGE] = False`` holds the requested poses only to being
        physical (resting height, upright, yaw within each object's ``yaw_limit``, no
        overlap), not to the workspace's x-y and yaw ranges: for evaluations away from them.
        """
        options = dict(options or {})
        requested = options.pop(keys.OPT_OBJECT_POSES, None) or {}
        check_range = options.pop(keys.OPT_CHECK_RANGE, True)
        if options:
            raise ValueError(
                f"unknown reset options {sorted(options)}; supported: "
                f"['{keys.OPT_OBJECT_POSES}', '{keys.OPT_CHECK_RANGE}']"
            )
        if not isinstance(check_range, bool | np.bool_):
            raise ValueError(f"reset option {keys.OPT_CHECK_RANGE!r} must be True or False, got {check_range!r}")
        if not self.obstacles:
            return self.workspace.sample(self.np_random, fixed=requested, check_range=bool(check_range))
        from demogen_gym.generation.obstacles import overlapping_obstacle

        # Sampled objects are kept off the obstacles (requested poses are the caller's).
        for _ in range(100):
            poses = self.workspace.sample(self.np_random, fixed=requested, check_range=bool(check_range))
            free = [n for n in poses if n not in requested]
            radius = {n: self.workspace.range_of(n).radius for n in free}
            if all(overlapping_obstacle(self.obstacles, poses[n], radius[n]) is None for n in free):
                return poses
        raise WorkspaceError(f"found no placement of {free} clear of the obstacles {self.obstacles} in 100 tries")

    def _parse_action(self, action: Any) -> tuple[NDArray[np.float64], bool]:
        """Validate an action; store its orientation and gripper targets.

        Returns:
            The EE target position clipped to the reachable box, and whether it was clipped.
        """
        target = parse_action(action)
        pos = np.clip(target.position, self._reach_low, self._reach_high)
        self._target_quat = target.orientation(self._target_quat)
        self._gripper_command = target.gripper
        return pos, bool(np.any(pos != target.position))

    def _step_result(self, info: dict[str, Any]) -> tuple[dict[str, NDArray], float, bool, bool, dict[str, Any]]:
        """What ``step`` returns once the backend has advanced the simulation and filled ``info``.

        Every backend ends its step the same way (reward 1 on success, termination at success
        when asked, never truncated here: the TimeLimit wrapper does that).
        """
        success = info[keys.IS_SUCCESS]
        terminated = self._end_step(success and self.terminate_on_success)
        return self._observe(), float(success), terminated, False, info

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._close_backend()

    def _close_backend(self) -> None:
        """Release the backend's simulator (a hook: MetaWorld, robosuite, Adroit each close their own)."""

    def render(self) -> NDArray | None:
        if self._renderer is None or self.render_mode is None:
            return None
        if self.render_mode == "depth_array":
            return self._renderer.depth(self.data)
        return self._renderer.rgb(self.data)

    def _observe(self) -> dict[str, NDArray]:
        if self._renderer is None:
            raise RuntimeError("env is closed")
        h, w = self.camera.height, self.camera.width
        if not self.render_observations:
            depth = np.full((h, w), MAX_DEPTH, np.float32)
            labels = np.zeros((h, w), np.int32) if self._labels else None
        elif self._labels:
            depth, labels = self._renderer.depth_and_labels(self.data)
        else:
            depth, labels = self._renderer.depth(self.data), None
        obs: dict[str, NDArray] = {
            keys.AGENT_POS: np.concatenate([self.ee_pose(), [self.gripper_opening()]]).astype(np.float32),
            keys.DEPTH: np.minimum(depth, MAX_DEPTH),
        }
        if self._rgb:
            obs[keys.RGB] = self._renderer.rgb(self.data) if self.render_observations else np.zeros((h, w, 3), np.uint8)
        if labels is not None:
            obs[keys.SEGMENTATION] = labels
        return obs
