"""The DemoGen tasks on MetaWorld's Sawyer, with absolute EE-pose actions.

:class:`MetaWorldTaskEnv` is the unwrapped env behind every ``DemoGen/<Task>-v0`` id.
Its observation is the raw sensor data — ``agent_pos`` and the camera's depth image
(plus colour and per-pixel labels when asked); the point-cloud wrappers in
``demogen_gym.wrappers`` turn that into the DemoGen observation. Its action is the
absolute EE target pose (see :mod:`demogen_gym.geometry.pose`): the target drives MetaWorld's
mocap body, which is MetaWorld's own IK.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.mujoco_task_env import CAMERA_NAME, MujocoTaskEnv
from demogen_gym.envs.obstacle_geoms import add_to_spec
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.rendering import cheapen_visuals
from demogen_gym.envs.task import SawyerTask
from demogen_gym.generation.obstacles import Shape
from demogen_gym.geometry.camera import CameraSpec
from demogen_gym.geometry.pose import (
    TOP_DOWN_QUAT,
    canonical_quat,
    quat_to_matrix,
)

__all__ = ["MetaWorldTaskEnv", "CAMERA_NAME"]


def _metaworld_subclass(task: SawyerTask, camera: CameraSpec, obstacles: tuple[Shape, ...] = ()) -> type:
    """A subclass of the task's MetaWorld env that builds its model through MjSpec.

    MjSpec lets the task edit MetaWorld's scene (a cube instead of a puck, a second cube,
    a smaller button) and lets us add our camera and static obstacles without copying
    MetaWorld's XML files.
    """
    base = task.metaworld_env

    def _initialize_simulation(self: Any) -> tuple[mujoco.MjModel, mujoco.MjData]:
        spec = mujoco.MjSpec.from_file(self.fullpath)
        task.edit_spec(spec)
        add_to_spec(spec, obstacles)
        spec.worldbody.add_camera(
            name=CAMERA_NAME, pos=list(camera.position), quat=list(camera.quat_mujoco), fovy=camera.fovy
        )
        model = spec.compile()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, camera.width, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, camera.height, self.height)
        cheapen_visuals(model)
        return model, mujoco.MjData(model)

    return type(f"DemoGen{base.__name__}", (base,), {"_initialize_simulation": _initialize_simulation})


class MetaWorldTaskEnv(MujocoTaskEnv):
    """A DemoGen task on MetaWorld's Sawyer with absolute EE-pose actions.

    Observation (``Dict``): ``agent_pos`` ``(8,)`` float32 (EE position, EE quaternion
    w,x,y,z, gripper opening in [0, 1]) and ``depth`` ``(H, W)`` float32 metres; with
    ``rgb=True`` also ``rgb`` ``(H, W, 3)`` uint8, with ``labels=True`` also
    ``segmentation`` ``(H, W)`` int32 (0 robot/other, k for ``object_names[k - 1]``).

    Action: ``Box(8,)`` float32 — EE target position (clipped to the reachable box,
    ``info["action_clipped"]`` says when), target quaternion (normalised), gripper
    command in [-1, 1] (+1 closes).

    Info (always): ``is_success`` (bool), ``object_poses`` ({name: 7-vector}),
    ``action_clipped`` (bool).

    Reset options: ``{"object_poses": {name: [x, y, z, qw, qx, qy, qz]}}`` places the named
    objects exactly there; the rest are sampled from the workspace. Unknown names and
    poses out of range raise ``ValueError`` naming the object, value and range.

    Example:
        >>> import gymnasium as gym, demogen_gym
        >>> env = gym.make("DemoGen/PickCube-v0")
        >>> obs, info = env.reset(seed=0)
        >>> sorted(obs), obs["point_cloud"].shape
        (['agent_pos', 'point_cloud'], (512, 3))
        >>> env.close()

    Args:
        task: the task definition.
        ranges: ``"evaluation"`` (default) or ``"generation"``: which of the task's object ranges
            (``workspace``, its former name, still works).
        camera: the depth camera's placement and resolution.
        rgb: also render colour.
        labels: also render per-pixel object labels.
        terminate_on_success: end the episode at the first successful step.
        render_mode: ``"rgb_array"`` for :meth:`render` images from the camera.
        show_arm: let the camera see the Sawyer's links before its last wrist link (by
            default only that link, the hand and the fingers are seen — the parts
            segment-and-transform can move correctly; see
            :func:`~demogen_gym.envs.rendering.hide_arm`).

    Attributes:
        render_observations: when False, observations carry no image (depth at its
            maximum, i.e. no valid point) — for rollouts that only need the privileged
            state (experts' success rates, open-loop replays), where rendering is ~90 % of
            the cost of a step. Settable at any time.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 80}

    task: SawyerTask
    hidden_arm = ("base", "right_l6")

    def _build_simulation(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        cls = _metaworld_subclass(self.task, self.camera, self.obstacles)
        self._mw = cls(width=self.camera.width, height=self.camera.height)
        self._mw._set_task_called = True  # we place objects ourselves, not via set_task
        self._mw._partially_observable = False
        self._mw._freeze_rand_vec = True
        self._mw.max_path_length = 10**9
        self._mw.hand_init_pos = np.asarray(self.task.hand_init, dtype=np.float64)
        self.task.configure(self._mw)
        return self._mw.model, self._mw.data

    def _finish_build(self) -> None:
        self._hand_id = self.model.body("hand").id
        # The EE frame is the hand body moved to the fingertip centre (what touches the
        # objects), with the hand's orientation. Measured once at the rest pose.
        self._mw._reset_hand()
        mujoco.mj_forward(self.model, self.data)
        R = self.data.xmat[self._hand_id].reshape(3, 3)
        self.tcp_offset = R.T @ (np.asarray(self._mw.tcp_center) - self.data.xpos[self._hand_id])

    # --- state readers --------------------------------------------------------------
    def ee_pose(self) -> NDArray[np.float64]:
        """Current EE pose 7-vector (fingertip centre, hand orientation)."""
        R = self.data.xmat[self._hand_id].reshape(3, 3)
        pos = self.data.xpos[self._hand_id] + R @ self.tcp_offset
        return np.concatenate([pos, canonical_quat(self.data.xquat[self._hand_id])])

    def gripper_opening(self) -> float:
        """Finger separation normalised to [0, 1] (1 = fully open), as MetaWorld defines it."""
        right, left = self.data.body("rightclaw").xpos, self.data.body("leftclaw").xpos
        return float(np.clip(np.linalg.norm(right - left) / 0.1, 0.0, 1.0))

    def privileged_state(self) -> PrivilegedState:
        """Simulator state for scripted experts: object poses, EE pose, the task's fields (its ``state_type``)."""
        return self.task.state_type(
            object_poses=self.object_poses(),
            ee_pose=self.ee_pose(),
            gripper_opening=self.gripper_opening(),
            **self.task.privileged_state(self._mw),
        )

    # --- gym API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._episode_over = False
        poses = self._reset_poses(options)
        self._mw._last_rand_vec = self.task.rand_vec(poses)
        self._mw.reset()
        self.task.place(self._mw, poses)
        mujoco.mj_forward(self.model, self.data)
        self._obstacle_step_start()
        self._gripper_command = -1.0
        self._target_quat = np.asarray(TOP_DOWN_QUAT)
        return self._observe(), self._info(clipped=False)

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        self._check_running()
        pos, clipped = self._parse_action(action)
        R = quat_to_matrix(self._target_quat)
        self.data.mocap_pos[0] = pos - R @ self.tcp_offset
        self.data.mocap_quat[0] = self._target_quat
        ctrl = [self._gripper_command, -self._gripper_command]
        if self._obstacle_contacts is None:
            self._mw.do_simulation(ctrl, n_frames=self._mw.frame_skip)
        else:
            # Substep by substep, to count a touch that is over by the end of the step
            # (the same physics: mj_step with nstep=n is n single steps).
            self._obstacle_step_start()
            for _ in range(self._mw.frame_skip):
                self._mw.do_simulation(ctrl, n_frames=1)
                self._obstacle_substep()
        mujoco.mj_forward(self.model, self.data)
        info = self._info(clipped=clipped)
        info[keys.EE_TARGET] = np.concatenate([pos, self._target_quat])
        return self._step_result(info)

    def _close_backend(self) -> None:
        self._mw.close()

    # --- helpers ------------------------------------------------------------------
    def _info(self, clipped: bool) -> dict[str, Any]:
        return {
            keys.IS_SUCCESS: self.task.is_success(self._mw, self._gripper_command),
            keys.OBJECT_POSES: self.object_poses(),
            keys.ACTION_CLIPPED: clipped,
            keys.INFO_OBSTACLE_CONTACTS: self.obstacle_contacts,
        }
