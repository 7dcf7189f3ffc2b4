"""A real arm with a fixed RGB-D camera as a Gymnasium env with the sim envs' spaces.

:class:`RealRobotEnv` talks to the hardware through a
:class:`~demogen_gym.envs.robot_driver.RobotDriver` (five methods, written once per arm;
see ``docs/real_robot.md``) and serves the same raw observation as the sim task env
(:class:`~demogen_gym.envs.metaworld_env.MetaWorldTaskEnv`): ``agent_pos`` and the depth
image (plus ``rgb`` and the first frame's ``segmentation``), with the same spaces
(:mod:`demogen_gym.envs.spaces`), so the same point-cloud wrappers, policies and recording
code run on both. :func:`make_real_robot_env` adds the paper's real-world observation
pipeline (crop, DBSCAN outlier removal, FPS to 1024 points).

The module is split by concern: the driver protocol and its records live in
:mod:`demogen_gym.envs.robot_driver`, the first-frame labelling (masks or boxes -> labels)
in :mod:`demogen_gym.envs.object_labels`; their public names are re-exported here.

What differs from the sim, on purpose:

* Safety: a target outside the configured safety box (or farther than
  ``max_translation`` from the measured EE) is refused with :class:`SafetyError` and
  nothing is sent, where the sim clips. Any failure while the robot moves stops it.
* A :class:`DriverError` during :meth:`RealRobotEnv.step` stops the robot and ends the
  episode: ``truncated=True`` and ``info["driver_error"]`` holds the message; the
  observation is the last one read. Stepping again needs a :meth:`RealRobotEnv.reset`.
  :func:`make_real_robot_env` puts :class:`StopOnFault` outermost, so that a failure in any
  wrapper (e.g. a frame with no valid depth, which leaves the point-cloud stack nothing to
  sample) ends the episode the same way.
* Object labels exist only for the first frame (DemoGen's real-world setting: the objects
  are segmented once, by hand or by a segmenter, in the first image); later frames'
  ``segmentation`` is all zeros. They come from 2-D masks or 3-D boxes, see
  :meth:`RealRobotEnv.reset`.
* ``info["is_success"]`` comes from an optional ``success_fn`` (default False: the
  operator judges) and ``info["object_poses"]`` from an optional ``pose_fn``.

Example:
    >>> from demogen_gym.envs.replay_driver import ReplayDriver, load_recording
    >>> recording = load_recording("pick_cube.npz")  # doctest: +SKIP
    >>> env = make_real_robot_env(ReplayDriver(recording), **recording.env_kwargs())  # doctest: +SKIP
    >>> obs, info = env.reset(seed=0, options={"masks": {"cube": cube_mask}})  # doctest: +SKIP
    >>> obs["point_cloud"].shape  # doctest: +SKIP
    (1024, 3)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from numpy.typing import ArrayLike, NDArray

from demogen_gym.data import keys
from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.envs.factory import point_cloud_stack
from demogen_gym.envs.object_labels import (
    ObjectBoxes,
    ObjectMasks,
    check_boxes,
    check_names,
    labels_from_boxes,
    labels_from_masks,
    labels_from_prompts,
)
from demogen_gym.envs.registry import register_envs
from demogen_gym.envs.robot_driver import (
    RGBDFrame,
    RobotDriver,
    RobotState,
    agent_pos_of,
    check_driver,
    checked_depth,
    checked_rgb,
    resolve_driver,
    sanitise_depth,
)
from demogen_gym.envs.spaces import action_space, observation_space, parse_action
from demogen_gym.exceptions import DriverError, InvalidPoseError, SafetyError, UnknownObjectError
from demogen_gym.geometry.camera import MAX_DEPTH
from demogen_gym.geometry.pointcloud import Bounds
from demogen_gym.geometry.pose import POS, POSE_DIM, QUAT, canonical_quat

__all__ = [
    "REAL_ROBOT_ENV_ID",
    "DriverError",
    "SafetyError",
    "RGBDFrame",
    "RobotState",
    "RobotDriver",
    "ObjectMasks",
    "ObjectBoxes",
    "RealRobotEnv",
    "StopOnFault",
    "make_real_robot_env",
    "register_real_robot_env",
    "OPT_MASKS",
    "OPT_BOXES",
    "INFO_DRIVER_ERROR",
    "MAX_DEPTH",
]

REAL_ROBOT_ENV_ID = keys.REAL_ROBOT_ENV_ID

# Option and info keys of this env (defined with all other keys in demogen_gym.data.keys).
OPT_MASKS = keys.OPT_MASKS
OPT_BOXES = keys.OPT_BOXES
OPT_PROMPTS = keys.OPT_PROMPTS
INFO_DRIVER_ERROR = keys.INFO_DRIVER_ERROR

# Targets within this of the safety box count as inside: float32 actions cannot hit a
# float64 bound exactly, and 1 um is far below any arm's repeatability.
_BOUNDS_SLACK = 1e-6


def _renamed(new: Any, old: Any, new_name: str, old_name: str) -> Any:
    """The value of a keyword renamed from ``old_name`` to ``new_name`` (the old one still works, with a warning)."""
    if old is None:
        return new
    if new is not None:
        raise TypeError(f"give {new_name} or its deprecated name {old_name}, not both")
    warnings.warn(f"{old_name} is deprecated, use {new_name}", DeprecationWarning, stacklevel=3)
    return old


class RealRobotEnv(gym.Env):
    """A real arm and a fixed RGB-D camera, with the sim task env's observation and action.

    Observation (``Dict``): ``agent_pos`` ``(8,)`` float32 (EE position, quaternion w,x,y,z,
    gripper opening in [0, 1]), ``depth`` ``(H, W)`` float32 metres in ``[0, MAX_DEPTH]``
    (sensor holes become ``MAX_DEPTH``, i.e. no point); with ``rgb=True`` also ``rgb``
    ``(H, W, 3)`` uint8; with labels also ``segmentation`` ``(H, W)`` int32 (k for
    ``object_names[k - 1]``, first frame only, zeros afterwards).

    Action: ``Box(8,)`` float32 — absolute EE target position (bounds = the safety
    box), quaternion (normalised; all zeros keeps the previous orientation target), gripper
    command in [-1, 1] (+1 closes; clipped).

    Info: ``is_success`` (``success_fn(frame, state)``, False without one),
    ``object_poses`` (see :meth:`reset`), ``action_clipped`` (always False: targets are
    refused, not clipped); on steps also ``ee_target`` (the target sent) and, when the
    driver failed, ``driver_error``.

    Args:
        driver: the hardware (or a :class:`~demogen_gym.envs.replay_driver.ReplayDriver`).
        object_names: the task's objects, in label order.
        safety_low: lowest x, y, z an EE target may have (m, world frame); required.
        safety_high: highest x, y, z an EE target may have; required.
        image_size: ``(width, height)`` of the camera images (as ``camera_resolution`` in
            datasets); required.
        masks_fn: ``frame -> {name: (H, W) bool}``, called on each episode's first frame
            (e.g. a segmenter, or a GUI where the operator clicks the objects).
        boxes: ``{name: (low, high)}`` world boxes; the first frame's points inside get the
            object's label. Use either ``masks_fn`` or ``boxes``.
        labels: add ``segmentation``; by default when ``masks_fn`` or ``boxes`` is given.
            With neither, each reset must pass ``masks`` or ``boxes`` in its options.
        rgb: add ``rgb`` to the observation.
        intrinsics: 3x3 K of the camera; read from the driver's first frame if None.
        extrinsics: 4x4 world-from-camera (OpenCV axes); read from the driver if None.
        success_fn: ``(frame, state) -> bool`` success test of each step's state.
        pose_fn: ``(frame, state) -> {name: 7-vector}`` object pose estimator.
        max_translation: refuse targets farther than this (m) from the measured EE
            position; None allows any target inside the safety box.
        terminate_on_success: end the episode at the first successful step.
        render_mode: ``"rgb_array"`` or ``"depth_array"``: :meth:`render` returns the last frame.
        workspace_low: deprecated name of ``safety_low``.
        workspace_high: deprecated name of ``safety_high``.
        max_stale_frames: how many reads in a row may return a frame no newer than the last (a
            camera that dropped a frame: the step is observed from the frame before, and
            ``info["stale_frames"]`` counts them); one more stops the robot as a driver fault
            does (the stream is frozen). The default, 5, is a quarter second at 20 Hz: a camera
            that drops one frame in 20 at random freezes that long once in ~10^8 reads. A frame
            older than the last, or without a finite timestamp, stops it at once.
        min_valid_depth: the least fraction of depth pixels with a reading (finite, > 0, within
            ``MAX_DEPTH``) a frame may have; a frame with fewer (a covered or failing sensor, or
            depth in millimetres) stops the robot as a driver fault does.

    Attributes:
        safety_box: the :class:`~demogen_gym.geometry.pointcloud.Bounds` EE targets must lie in.

    Raises:
        TypeError: ``driver`` lacks a method of the protocol.
        ValueError: on inconsistent arguments (named in the message).
        DriverError: if the camera parameters are read from the driver and it fails.
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 10}
    action_layout: ClassVar[Layout] = SINGLE_ARM
    """The parts of an action: the driver's protocol is one EE pose and one gripper."""
    agent_pos_layout: ClassVar[Layout] = SINGLE_ARM
    """The parts of ``agent_pos``."""

    def __init__(
        self,
        driver: RobotDriver,
        object_names: Sequence[str],
        safety_low: Sequence[float] | None = None,
        safety_high: Sequence[float] | None = None,
        image_size: tuple[int, int] | None = None,
        masks_fn: Callable[[RGBDFrame], ObjectMasks] | None = None,
        boxes: ObjectBoxes | None = None,
        labels: bool | None = None,
        rgb: bool = False,
        intrinsics: ArrayLike | None = None,
        extrinsics: ArrayLike | None = None,
        success_fn: Callable[[RGBDFrame, RobotState], bool] | None = None,
        pose_fn: Callable[[RGBDFrame, RobotState], Mapping[str, ArrayLike]] | None = None,
        max_translation: float | None = None,
        terminate_on_success: bool = True,
        render_mode: str | None = None,
        workspace_low: Sequence[float] | None = None,
        workspace_high: Sequence[float] | None = None,
        max_stale_frames: int = 5,
        min_valid_depth: float = 0.1,
    ) -> None:
        check_driver(driver)
        safety_low = _renamed(safety_low, workspace_low, "safety_low", "workspace_low")
        safety_high = _renamed(safety_high, workspace_high, "safety_high", "workspace_high")
        absent = [
            n
            for n, v in (("safety_low", safety_low), ("safety_high", safety_high), ("image_size", image_size))
            if v is None
        ]
        if absent:
            raise TypeError(f"RealRobotEnv needs {absent}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        names = tuple(object_names)
        if len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise ValueError(f"object_names must be distinct non-empty strings, got {names}")
        if masks_fn is not None and boxes is not None:
            raise ValueError("give either masks_fn or boxes, not both")
        width, height = (int(v) for v in image_size)
        if width <= 0 or height <= 0:
            raise ValueError(f"image_size must be a positive (width, height), got {image_size}")
        self.safety_box = Bounds(tuple(map(float, safety_low)), tuple(map(float, safety_high)))
        if max_translation is not None and max_translation <= 0:
            raise ValueError(f"max_translation must be positive or None, got {max_translation}")
        if isinstance(max_stale_frames, bool) or not isinstance(max_stale_frames, int) or max_stale_frames < 0:
            raise ValueError(f"max_stale_frames must be a non-negative integer, got {max_stale_frames!r}")
        if not (isinstance(min_valid_depth, (int, float)) and 0.0 <= min_valid_depth <= 1.0):
            raise ValueError(f"min_valid_depth must be a fraction in [0, 1], got {min_valid_depth!r}")
        self.max_stale_frames = max_stale_frames
        self.min_valid_depth = float(min_valid_depth)

        self.driver = driver
        self._object_names = names
        self.image_size = (width, height)
        self.masks_fn = masks_fn
        self.boxes = check_boxes(boxes, names) if boxes is not None else None
        self._labels = (masks_fn is not None or boxes is not None) if labels is None else bool(labels)
        if not self._labels and (masks_fn is not None or boxes is not None):
            raise ValueError("labels=False, but masks_fn or boxes was given")
        self._rgb = rgb
        self.success_fn = success_fn
        self.pose_fn = pose_fn
        self.max_translation = max_translation
        self.terminate_on_success = terminate_on_success
        self.render_mode = render_mode

        if intrinsics is None or extrinsics is None:
            frame = driver.read_frame()
            intrinsics = frame.intrinsics if intrinsics is None else intrinsics
            extrinsics = frame.extrinsics if extrinsics is None else extrinsics
        self._K = np.array(intrinsics, dtype=np.float64)
        self._T = np.array(extrinsics, dtype=np.float64)
        if self._K.shape != (3, 3) or self._T.shape != (4, 4):
            raise ValueError(f"intrinsics must be 3x3 and extrinsics 4x4, got {self._K.shape} and {self._T.shape}")
        R = self._T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise ValueError(f"extrinsics rotation is not a proper rotation matrix: {R.tolist()}")

        labels = len(names) if self._labels else None
        self.observation_space = observation_space(height, width, rgb, labels, self.agent_pos_layout)
        self.action_space = action_space(self.safety_box.low, self.safety_box.high, self.action_layout)

        self._frame: RGBDFrame | None = None
        self._obs: dict[str, NDArray] | None = None
        self._object_poses: dict[str, NDArray[np.float64]] = {}
        self._target_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._needs_reset = True
        self._closed = False
        self._stamp = -math.inf  # the newest frame's timestamp this episode
        self._stale = 0  # reads in a row that returned no newer frame

    # --- public properties ---------------------------------------------------------
    @property
    def workspace(self) -> Bounds:
        """Deprecated name of :attr:`safety_box` ("workspace" names the sim's object ranges)."""
        warnings.warn("RealRobotEnv.workspace is deprecated, use safety_box", DeprecationWarning, stacklevel=2)
        return self.safety_box

    @property
    def object_names(self) -> tuple[str, ...]:
        """The task's objects; point label k is ``object_names[k - 1]``."""
        return self._object_names

    @property
    def camera_intrinsics(self) -> NDArray[np.float64]:
        """3x3 pinhole K of the depth camera."""
        return self._K.copy()

    @property
    def camera_extrinsics(self) -> NDArray[np.float64]:
        """4x4 world-from-camera transform (OpenCV axes)."""
        return self._T.copy()

    # --- gym API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        """Bring the robot home and read the first frame, labelling the objects in it.

        Options (all optional):

        * ``"masks"``: ``{name: (H, W) bool}`` — the objects' pixels in this episode's first
          RGB frame; they become ``segmentation`` label k for ``object_names[k - 1]``.
        * ``"boxes"``: ``{name: (low, high)}`` — world boxes; the first frame's points
          inside get the label. Overrides the constructor's ``masks_fn`` / ``boxes``.
        * ``"prompts"``: ``{name: xyz}`` — one world point on each object (a click); the table
          plane is removed and the object is the surface the point lands on
          (:func:`~demogen_gym.envs.object_labels.labels_from_prompts`, within the safety box).
        * ``"object_poses"``: ``{name: 7-vector}`` — where the operator placed the objects;
          reported as ``info["object_poses"]`` at reset (a ``pose_fn`` estimate otherwise,
          or ``{}``). Step infos report ``pose_fn`` estimates, or ``{}`` without one: the
          env cannot see the objects move.

        Every object must get a mask (or box); where masks overlap the later object in
        ``object_names`` wins.

        Raises:
            ValueError: on unknown options, object names or malformed masks/boxes/poses.
            DriverError: the driver failed (the robot has been stopped).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        masks = options.pop(OPT_MASKS, None)
        boxes = options.pop(OPT_BOXES, None)
        prompts = options.pop(OPT_PROMPTS, None)
        poses = options.pop(keys.OPT_OBJECT_POSES, None)
        if options:
            supported = [OPT_MASKS, OPT_BOXES, OPT_PROMPTS, keys.OPT_OBJECT_POSES]
            raise ValueError(f"unknown reset options {sorted(options)}; supported: {supported}")
        if sum(x is not None for x in (masks, boxes, prompts)) > 1:
            raise ValueError(f"give one of {OPT_MASKS!r}, {OPT_BOXES!r}, {OPT_PROMPTS!r} in the reset options")
        if not self._labels and (masks is not None or boxes is not None or prompts is not None):
            raise ValueError(
                f"this env was built without labels; {OPT_MASKS!r}/{OPT_BOXES!r}/{OPT_PROMPTS!r} need labels=True"
            )
        if prompts is not None:
            check_names(prompts, self._object_names, "prompts")
        # Everything the caller gave is checked before the robot moves.
        given_poses = self._check_poses(poses) if poses is not None else None
        given_labels = labels_from_masks(masks, self._object_names, self.image_size) if masks is not None else None
        boxes = check_boxes(boxes, self._object_names) if boxes is not None else self.boxes
        if self._labels and given_labels is None and boxes is None and prompts is None and self.masks_fn is None:
            raise ValueError(
                f"this env labels the first frame but has no masks_fn or boxes: pass options={{{OPT_MASKS!r}: ...}} "
                f"or {{{OPT_BOXES!r}: ...}} to reset"
            )

        self._needs_reset = True
        try:
            self.driver.reset()
            frame, state = self.driver.read_frame(), self.driver.read_state()
            self._stamp, self._stale = -math.inf, 0  # a reset may restart the driver's clock
            obs = self._observe(frame, state, first=True)
            if self._labels:
                if prompts is not None:
                    given_labels = labels_from_prompts(
                        obs[keys.DEPTH], self._K, self._T, prompts, self._object_names, self.safety_box
                    )
                if given_labels is None and boxes is None:
                    given_labels = labels_from_masks(self.masks_fn(frame), self._object_names, self.image_size)
                if given_labels is None:
                    given_labels = labels_from_boxes(obs[keys.DEPTH], self._K, self._T, boxes, self._object_names)
                obs[keys.SEGMENTATION] = given_labels
            self._object_poses = given_poses if given_poses is not None else self._estimate_poses(frame, state)
            info = self._info(frame, state)
        except BaseException:
            # Whatever went wrong (driver fault, a bad mask from masks_fn, Ctrl-C), the arm must not keep moving.
            self._stop_quietly()
            raise
        self._frame, self._obs = frame, obs
        self._target_quat = obs[keys.AGENT_POS][QUAT].astype(np.float64)
        self._needs_reset = False
        return self._copy(obs), info

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        """Send one absolute EE target, then read the resulting frame and state.

        Raises:
            InvalidPoseError: the action is malformed (nothing is sent).
            SafetyError: the target is outside the safety box or too far (nothing is sent).
            ResetNeeded: no episode is running (never reset, or ended by a driver error).
        """
        if self._needs_reset or self._obs is None:
            raise ResetNeeded("call reset() before step(): no episode is running (or a driver error ended it)")
        target, gripper = self._check_action(action)
        try:
            self.driver.send_target(target, gripper)
            frame, state = self.driver.read_frame(), self.driver.read_state()
            obs = self._observe(frame, state, first=False)
            if self.pose_fn is not None:
                self._object_poses = self._estimate_poses(frame, state)
            else:
                self._object_poses = {}
            info = self._info(frame, state)
        except DriverError as err:
            stop_error = self._stop_quietly()
            self._needs_reset = True
            message = f"{type(err).__name__}: {err}" + (f" (and stop() failed: {stop_error})" if stop_error else "")
            info = {
                keys.IS_SUCCESS: False,
                keys.OBJECT_POSES: dict(self._object_poses),
                keys.ACTION_CLIPPED: False,
                keys.EE_TARGET: target,
                INFO_DRIVER_ERROR: message,
            }
            return self._copy(self._obs), 0.0, False, True, info
        except BaseException:
            self._stop_quietly()
            self._needs_reset = True
            raise
        self._frame, self._obs = frame, obs
        info[keys.EE_TARGET] = target
        success = info[keys.IS_SUCCESS]
        return self._copy(obs), float(success), bool(success and self.terminate_on_success), False, info

    def render(self) -> NDArray | None:
        """The last frame's colour (``"rgb_array"``) or depth (``"depth_array"``) image."""
        if self.render_mode is None or self._frame is None:
            return None
        if self.render_mode == "depth_array":
            return sanitise_depth(self._frame.depth)
        return np.array(self._frame.rgb, dtype=np.uint8)

    def close(self) -> None:
        """Stop the robot (once). The driver's own connection is the driver owner's to close."""
        if self._closed:
            return
        self._closed = True
        error = self._stop_quietly()
        if error:
            warnings.warn(f"driver.stop() failed while closing the env: {error}", RuntimeWarning, stacklevel=2)

    # --- helpers ------------------------------------------------------------------
    def _stop_quietly(self) -> str | None:
        """Call ``driver.stop()``; return its error message instead of raising over another error."""
        try:
            self.driver.stop()
        except Exception as err:  # reported by the caller: a failing stop must not hide the error that led to it
            return f"{type(err).__name__}: {err}"
        return None

    def _check_action(self, action: Any) -> tuple[NDArray[np.float64], float]:
        target = parse_action(action)
        pos = target.position
        low = self.action_space.low[POS].astype(np.float64) - _BOUNDS_SLACK
        high = self.action_space.high[POS].astype(np.float64) + _BOUNDS_SLACK
        if np.any(pos < low) or np.any(pos > high):
            axes = [f"{'xyz'[i]} = {pos[i]:.4f}" for i in range(3) if not low[i] <= pos[i] <= high[i]]
            raise SafetyError(
                f"target position {pos.round(4).tolist()} refused: {', '.join(axes)} outside the safety box "
                f"low {list(self.safety_box.low)}, high {list(self.safety_box.high)}; nothing was sent to the robot"
            )
        if self.max_translation is not None:
            current = self._obs[keys.AGENT_POS][POS].astype(np.float64)
            distance = float(np.linalg.norm(pos - current))
            if distance > self.max_translation:
                raise SafetyError(
                    f"target position {pos.round(4).tolist()} refused: {distance:.4f} m from the measured EE "
                    f"{current.round(4).tolist()}, more than max_translation = {self.max_translation} m; "
                    "nothing was sent to the robot"
                )
        self._target_quat = target.orientation(self._target_quat)  # all zeros keeps it, as in the sim
        return np.concatenate([pos, self._target_quat]), target.gripper

    def _observe(self, frame: RGBDFrame, state: RobotState, first: bool) -> dict[str, NDArray]:
        """The observation of one frame and state; raises DriverError on malformed driver data."""
        depth = checked_depth(frame, state, self.image_size, self._K, self._T)
        if first and not np.any(depth < MAX_DEPTH):
            raise DriverError(
                f"the first depth image has no pixel closer than {MAX_DEPTH} m: is the camera streaming, "
                "and is depth in metres (not millimetres)?"
            )
        valid = float(np.mean(depth < MAX_DEPTH))
        if valid < self.min_valid_depth:
            raw = np.asarray(frame.depth, np.float64)
            raw = raw[np.isfinite(raw) & (raw > 0)]
            why = (
                f"its median reading is {np.median(raw):.4g}: depth in millimetres? report metres"
                if len(raw) and np.median(raw) > MAX_DEPTH
                else "a covered, saturated or failing sensor"
            )
            raise DriverError(
                f"the depth frame has a reading on {valid:.1%} of its pixels (min_valid_depth = "
                f"{self.min_valid_depth:.0%}): {why}"
            )
        self._check_timestamp(frame)
        obs: dict[str, NDArray] = {keys.AGENT_POS: agent_pos_of(state), keys.DEPTH: depth}
        if self._rgb:
            obs[keys.RGB] = checked_rgb(frame, self.image_size)
        if self._labels:
            width, height = self.image_size
            obs[keys.SEGMENTATION] = np.zeros((height, width), np.int32)
        return obs

    def _check_timestamp(self, frame: RGBDFrame) -> None:
        """Count a frame no newer than the last as stale; refuse a frozen stream, a clock that runs back or none."""
        try:
            stamp = float(frame.timestamp)
        except (TypeError, ValueError):
            stamp = math.nan
        if not math.isfinite(stamp):
            raise DriverError(f"the frame's timestamp is {frame.timestamp!r}: frames must carry a finite capture time")
        if stamp < self._stamp:
            raise DriverError(
                f"the frame's timestamp {stamp:.6g} s is older than the last frame's ({self._stamp:.6g} s): "
                "the camera stream runs backwards or frames arrive out of order"
            )
        if stamp == self._stamp:
            self._stale += 1
            if self._stale > self.max_stale_frames:
                raise DriverError(
                    f"no new camera frame for {self._stale} reads (timestamp {stamp:.6g} s; max_stale_frames = "
                    f"{self.max_stale_frames}): the stream is frozen; targets would be computed from an old view"
                )
        else:
            self._stamp, self._stale = stamp, 0

    def _check_poses(self, poses: Any) -> dict[str, NDArray[np.float64]]:
        if not isinstance(poses, Mapping):
            raise ValueError(f"{keys.OPT_OBJECT_POSES} must map object names to 7-vectors, got {type(poses).__name__}")
        unknown = sorted(set(poses) - set(self._object_names))
        if unknown:
            raise UnknownObjectError(
                f"{keys.OPT_OBJECT_POSES}: unknown object {unknown[0]!r}; object_names are {list(self._object_names)}"
            )
        out = {}
        for name, pose in poses.items():
            p = np.asarray(pose, dtype=np.float64).reshape(-1)
            if p.shape != (POSE_DIM,) or not np.all(np.isfinite(p)):
                raise InvalidPoseError(
                    f"object {name!r}: pose must be a finite 7-vector, got {np.asarray(pose).tolist()}"
                )
            out[name] = np.concatenate([p[POS], canonical_quat(p[QUAT])])
        return out

    def _estimate_poses(self, frame: RGBDFrame, state: RobotState) -> dict[str, NDArray[np.float64]]:
        if self.pose_fn is None:
            return {}
        return self._check_poses(self.pose_fn(frame, state))

    def _info(self, frame: RGBDFrame, state: RobotState) -> dict[str, Any]:
        success = bool(self.success_fn(frame, state)) if self.success_fn is not None else False
        return {
            keys.IS_SUCCESS: success,
            keys.OBJECT_POSES: dict(self._object_poses),
            keys.ACTION_CLIPPED: False,
            keys.INFO_STALE_FRAMES: self._stale,
        }

    @staticmethod
    def _copy(obs: dict[str, NDArray]) -> dict[str, NDArray]:
        # A returned observation must not alias the env's copy (the error path returns it again).
        return {k: v.copy() for k, v in obs.items()}


class StopOnFault(gym.Wrapper):
    """Outermost wrapper of the real-robot stack: any failure during a step stops the robot.

    An exception from any wrapper below (or the env) while an episode runs calls
    ``driver.stop()``, ends the episode with ``truncated=True`` and ``info["driver_error"]``
    (the observation is the last good one), and makes the next :meth:`step` raise
    :class:`ResetNeeded`. Refused targets (:class:`SafetyError`, :class:`InvalidPoseError`:
    nothing was sent) are raised as before and the episode goes on.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._last_obs: Any = None

    def _halt(self) -> str | None:
        base = self.env.unwrapped
        base._needs_reset = True
        return base._stop_quietly()

    def reset(self, **kwargs: Any) -> tuple[Any, dict]:
        self._last_obs = None
        try:
            obs, info = self.env.reset(**kwargs)
        except BaseException:
            self._halt()
            raise
        self._last_obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        if self._last_obs is None or self.env.unwrapped._needs_reset:
            raise ResetNeeded("call reset() before step(): no episode is running (or a fault ended it)")
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        except (SafetyError, InvalidPoseError):
            raise  # refused before anything was sent
        except Exception as err:
            stop_error = self._halt()
            message = f"{type(err).__name__}: {err}" + (f" (and stop() failed: {stop_error})" if stop_error else "")
            base = self.env.unwrapped
            info = {
                keys.IS_SUCCESS: False,
                keys.OBJECT_POSES: dict(base._object_poses),
                keys.ACTION_CLIPPED: False,
                keys.EE_TARGET: np.asarray(action, np.float64).reshape(-1)[:POSE_DIM],
                INFO_DRIVER_ERROR: message,
            }
            return self._last_obs, 0.0, False, True, info
        except BaseException:  # Ctrl-C while the arm moves: stop it, then let the interrupt through
            self._halt()
            raise
        if INFO_DRIVER_ERROR not in info:
            self._last_obs = obs
        return obs, reward, terminated, truncated, info


def make_real_robot_env(
    driver: RobotDriver | str,
    *,
    driver_kwargs: Mapping[str, Any] | None = None,
    num_points: int = 1024,
    crop: tuple[Sequence[float], Sequence[float]] | None = None,
    dbscan: bool = True,
    **env_kwargs: Any,
) -> gym.Env:
    """A :class:`RealRobotEnv` with the paper's real-world point-cloud pipeline.

    Depth → world-frame cloud → crop → DBSCAN outlier removal → FPS to ``num_points``
    (the paper's real-world setting: 1024 points, DBSCAN on), with :class:`StopOnFault`
    outermost. The entry point of ``DemoGen/RealRobot-v0``.

    Args:
        driver: a :class:`~demogen_gym.envs.robot_driver.RobotDriver`, or ``"module:factory"``
            naming a callable that returns one (called with ``driver_kwargs``) — a string
            keeps ``env.spec.kwargs`` JSON-serialisable, so datasets can record how the env
            was built.
        driver_kwargs: keyword arguments of the driver factory.
        num_points: points per observation after FPS.
        crop: ``(low, high)`` point-cloud crop (m); the safety box by default. Set its low
            z just above the table so that the table is removed.
        dbscan: remove outliers (flying pixels, sensor noise) with DBSCAN.
        **env_kwargs: :class:`RealRobotEnv`'s keyword arguments (``object_names``,
            ``safety_low``, ``safety_high``, ``image_size``, ...).

    Returns:
        The wrapped env; ``env.unwrapped`` is the :class:`RealRobotEnv`.
    """
    env = RealRobotEnv(resolve_driver(driver, driver_kwargs), **env_kwargs)
    # Passed explicitly: point_cloud_stack's default is the sim task's crop, which a real env has not.
    if crop is None:
        crop = (env.safety_box.low, env.safety_box.high)
    return StopOnFault(point_cloud_stack(env, num_points=num_points, crop=crop, dbscan=dbscan))


def register_real_robot_env() -> None:
    """Register ``DemoGen/RealRobot-v0`` with Gymnasium (a no-op if it already is).

    ``gym.make("DemoGen/RealRobot-v0", driver=..., object_names=..., safety_low=...,
    safety_high=..., image_size=...)`` then calls :func:`make_real_robot_env`. The id
    has no step limit; pass ``max_episode_steps`` to ``gym.make``.
    """
    register_envs((REAL_ROBOT_ENV_ID,))
