"""A :class:`~demogen_gym.envs.real_robot.RobotDriver` that plays a recorded episode back.

:func:`demogen_gym.experts.sim_recording.record_sim_episode` runs a sim task with its scripted
expert and saves what a real robot's driver would report at every step — the camera's RGB-D frame with its intrinsics
and extrinsics, the EE pose and gripper opening — and the actions, into one ``.npz``.
:class:`ReplayDriver` serves that file through the driver protocol, so the whole
real-robot stack (env, safety checks, point-cloud pipeline, recording) can be exercised,
and a new setup dry-run, without hardware.

File layout (``np.savez_compressed``; ``T`` actions, ``T + 1`` frames, ``K`` objects):

=======================  ===============  ==============================================
key                      shape            meaning
=======================  ===============  ==============================================
``rgb``                  (T+1, H, W, 3)   uint8 colour frames
``depth``                (T+1, H, W)      float32 depth, metres
``intrinsics``           (3, 3)           pinhole K
``extrinsics``           (4, 4)           world-from-camera, OpenCV axes
``timestamps``           (T+1,)           sim time of each frame (s)
``ee_pose``              (T+1, 7)         EE pose (x, y, z, qw, qx, qy, qz), world frame
``gripper_opening``      (T+1,)           0 closed .. 1 open
``agent_pos``            (T+1, 8)         the sim's own ``agent_pos`` observation
``actions``              (T, 8)           the actions taken after frame t
``is_success``           (T+1,)           the sim's success flag at each frame
``object_poses``         (T+1, K, 7)      object poses at each frame
``first_segmentation``   (H, W)           the sim's labels of frame 0 (k = object k)
``workspace_low/high``   (3,)             the sim task's reachable box (its action bounds)
``crop_low/high``        (3,)             the sim task's point-cloud crop
``object_names``         (K,)             str
``env_id``, ``seed``     ()               where the episode came from
=======================  ===============  ==============================================

Frame ``t`` is what the robot reports before action ``t``; frame ``T`` is the final state.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.envs.real_robot import DriverError, RGBDFrame, RobotState
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, MissingKeyError
from demogen_gym.geometry.pose import ACTION_DIM, POSE_DIM

__all__ = ["Recording", "ReplayDriver", "load_recording", "RECORDING_FORMAT_VERSION"]

RECORDING_FORMAT_VERSION = 1


@dataclass(frozen=True)
class Recording:
    """A recorded episode in memory (arrays read-only). Field meanings: see the module docstring."""

    path: Path
    env_id: str
    seed: int
    object_names: tuple[str, ...]
    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    intrinsics: NDArray[np.float64]
    extrinsics: NDArray[np.float64]
    timestamps: NDArray[np.float64]
    ee_pose: NDArray[np.float64]
    gripper_opening: NDArray[np.float64]
    agent_pos: NDArray[np.float32]
    actions: NDArray[np.float32]
    is_success: NDArray[np.bool_]
    object_poses: NDArray[np.float64]
    first_segmentation: NDArray[np.int32]
    workspace_low: NDArray[np.float64]
    workspace_high: NDArray[np.float64]
    crop_low: NDArray[np.float64]
    crop_high: NDArray[np.float64]

    @property
    def num_steps(self) -> int:
        """Number of recorded actions ``T`` (there are ``T + 1`` frames)."""
        return len(self.actions)

    @property
    def image_size(self) -> tuple[int, int]:
        """``(width, height)`` of the frames."""
        return int(self.depth.shape[2]), int(self.depth.shape[1])

    def initial_object_poses(self) -> dict[str, NDArray[np.float64]]:
        """``{name: 7-vector}`` at frame 0 (what a reset's ``object_poses`` option takes)."""
        return {name: self.object_poses[0, k].copy() for k, name in enumerate(self.object_names)}

    def env_kwargs(self) -> dict[str, Any]:
        """The :func:`~demogen_gym.envs.real_robot.make_real_robot_env` arguments matching the sim task.

        The safety box is the sim's reachable box (so the recorded actions are inside
        it) and the crop the sim task's.
        """
        return {
            "object_names": self.object_names,
            "safety_low": tuple(self.workspace_low.tolist()),
            "safety_high": tuple(self.workspace_high.tolist()),
            "image_size": self.image_size,
            "crop": (tuple(self.crop_low.tolist()), tuple(self.crop_high.tolist())),
        }


def _expect(arrays: dict[str, NDArray], key: str, shape: tuple[int | None, ...], path: Path) -> None:
    arr = arrays[key]
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        want = tuple("?" if s is None else s for s in shape)
        raise MalformedDatasetError(f"{path}: {key!r} has shape {arr.shape}, expected {want}")


def load_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording written by :func:`~demogen_gym.experts.sim_recording.record_sim_episode`.

    Raises:
        DatasetError: the file is missing or not a recording.
        MissingKeyError: a key is absent.
        MalformedDatasetError: an array has the wrong shape or version.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"no such recording: {path}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: not a readable .npz recording ({err})") from err
    fields = [f for f in Recording.__dataclass_fields__ if f != "path"]
    for key in [*fields, "format_version"]:
        if key not in arrays:
            raise MissingKeyError(f"{path}: recording has no {key!r}")
    if int(arrays["format_version"]) != RECORDING_FORMAT_VERSION:
        raise MalformedDatasetError(
            f"{path}: recording format {int(arrays['format_version'])}, this code reads {RECORDING_FORMAT_VERSION}"
        )
    if arrays["depth"].ndim != 3 or len(arrays["depth"]) < 1:
        raise MalformedDatasetError(f"{path}: 'depth' must be (T+1, H, W), got {arrays['depth'].shape}")
    t1, h, w = arrays["depth"].shape
    k = len(arrays["object_names"])
    for key, shape in {
        "rgb": (t1, h, w, 3),
        "intrinsics": (3, 3),
        "extrinsics": (4, 4),
        "timestamps": (t1,),
        "ee_pose": (t1, POSE_DIM),
        "gripper_opening": (t1,),
        "agent_pos": (t1, ACTION_DIM),
        "actions": (t1 - 1, ACTION_DIM),
        "is_success": (t1,),
        "object_poses": (t1, k, POSE_DIM),
        "first_segmentation": (h, w),
        "workspace_low": (3,),
        "workspace_high": (3,),
        "crop_low": (3,),
        "crop_high": (3,),
    }.items():
        _expect(arrays, key, shape, path)
    for arr in arrays.values():
        arr.setflags(write=False)  # the driver hands out views; nobody may edit the recording through them
    values: dict[str, Any] = {f: arrays[f] for f in fields}
    values.update(
        env_id=str(arrays["env_id"]),
        seed=int(arrays["seed"]),
        object_names=tuple(str(n) for n in arrays["object_names"]),
    )
    return Recording(path=path, **values)


class ReplayDriver:
    """Plays a recording back through the :class:`~demogen_gym.envs.real_robot.RobotDriver` protocol.

    :meth:`read_frame` / :meth:`read_state` return frame ``index`` (0 after :meth:`reset`);
    each :meth:`send_target` records the target and advances to the next frame, whatever
    the target (the recording does not react to it). Sending more targets than the
    recording has actions raises :class:`~demogen_gym.envs.real_robot.DriverError`.

    Args:
        recording: a :class:`Recording` or the path of one.

    Attributes:
        recording: the episode played back.
        stop_calls: how many times :meth:`stop` was called.
        reset_calls: how many times :meth:`reset` was called.
    """

    def __init__(self, recording: Recording | str | os.PathLike[str]) -> None:
        self.recording = recording if isinstance(recording, Recording) else load_recording(recording)
        self.stop_calls = 0
        self.reset_calls = 0
        self._index = 0
        self._targets: list[NDArray[np.float64]] = []

    @property
    def index(self) -> int:
        """The frame the reads return."""
        return self._index

    @property
    def sent_targets(self) -> NDArray[np.float64]:
        """``(n, 8)``: each target sent since the last reset (pose 7-vector, gripper)."""
        return np.array(self._targets, dtype=np.float64).reshape(-1, ACTION_DIM)

    def read_frame(self) -> RGBDFrame:
        """Frame ``index`` of the recording."""
        rec, i = self.recording, self._index
        return RGBDFrame(rec.rgb[i], rec.depth[i], rec.intrinsics, rec.extrinsics, float(rec.timestamps[i]))

    def read_state(self) -> RobotState:
        """The EE pose and gripper opening recorded at frame ``index``."""
        rec, i = self.recording, self._index
        return RobotState(rec.ee_pose[i].copy(), float(rec.gripper_opening[i]))

    def send_target(self, ee_pose: ArrayLike, gripper: float) -> None:
        """Record the target and advance one frame.

        Raises:
            DriverError: the recording has no frame after the current one, or the target is malformed.
        """
        pose = np.asarray(ee_pose, dtype=np.float64).reshape(-1)
        if pose.shape != (POSE_DIM,) or not np.all(np.isfinite(pose)) or not np.isfinite(gripper):
            raise DriverError(f"target must be a finite 7-vector and gripper, got {pose.tolist()}, {gripper}")
        if self._index >= self.recording.num_steps:
            raise DriverError(
                f"replay of {self.recording.path.name} ended: it has {self.recording.num_steps} steps, "
                f"this is target {len(self._targets) + 1}"
            )
        self._targets.append(np.concatenate([pose, [float(gripper)]]))
        self._index += 1

    def stop(self) -> None:
        """Count the call (there is nothing to halt)."""
        self.stop_calls += 1

    def reset(self) -> None:
        """Rewind to frame 0 and forget the sent targets."""
        self.reset_calls += 1
        self._index = 0
        self._targets = []
