"""A simulated robot behind the driver protocol: a live task simulation that a real-robot env drives.

:class:`SimDriver` implements :class:`~demogen_gym.envs.robot_driver.RobotDriver` over a live
MetaWorld or robosuite task (:func:`~demogen_gym.envs.factory.make_task_env`), so that
``RealRobotEnv(SimDriver(...))`` runs exactly as it would on a real arm: it reads RGB-D frames
with their intrinsics and extrinsics, the measured EE pose and gripper opening, commands
absolute EE targets, stops and resets, and sees nothing else. What a real setup gets wrong is
modelled by :class:`SensorFaults`, every fault off by default:

* **depth noise**: axial noise whose standard deviation grows with the square of the depth
  (``depth_noise`` m at 1 m; structured-light and stereo sensors behave so), pixels without a
  reading (``missing``, reported as 0 as RealSense does), and **flying pixels** at depth edges
  (``flying``: an edge pixel takes a depth between its foreground and background);
* **extrinsic calibration error** (``extrinsic_mm``, ``extrinsic_deg``): the frames report a
  camera pose off from the one that rendered them by a fixed translation and rotation (a random
  direction and axis drawn once from ``seed``), as a calibration does;
* **control latency** (``latency``: a target is executed that many control periods after it
  was sent; until then the arm holds its last target) and **dropped frames** (``drop``: the
  probability that a read returns the previous frame again, its timestamp unchanged).

What only a benchmark may read — the success signal and the object poses — is on
:meth:`SimDriver.benchmark_state`, outside the protocol; the operator's part (arranging the
scene before a reset) is :meth:`SimDriver.arrange`.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from demogen_gym.data import keys
from demogen_gym.envs.robot_driver import RGBDFrame, RobotState
from demogen_gym.exceptions import ConfigError, DriverError
from demogen_gym.geometry.camera import CameraSpec

__all__ = ["CLICK_PART", "CONTROL_PERIOD_S", "SensorFaults", "SimDriver", "noisy_depth", "operator_clicks"]

CONTROL_PERIOD_S = 0.05
"""The simulated clock's step per control period (s): frame timestamps advance by it."""
EDGE_JUMP_M = 0.02
"""A depth jump (m) between neighbouring pixels above which the pixel is on an edge (flying pixels)."""


@dataclass(frozen=True)
class SensorFaults:
    """What a real camera and arm add to the simulation; every field 0 (off) by default.

    Attributes:
        depth_noise: axial depth noise standard deviation at 1 m (m); at depth ``z`` it is
            ``depth_noise * z**2``.
        missing: fraction of pixels without a reading (reported as depth 0).
        flying: probability that a pixel on a depth edge (a jump over :data:`EDGE_JUMP_M` to a
            neighbour) reads a depth uniformly between the edge's near and far side.
        extrinsic_mm: translation error (mm) of the reported camera pose.
        extrinsic_deg: rotation error (degrees) of the reported camera pose.
        latency: control periods between a target's sending and its execution.
        drop: probability that a frame read returns the previous frame.
        seed: seed of the faults' randomness (the calibration error's direction, the noise).
    """

    depth_noise: float = 0.0
    missing: float = 0.0
    flying: float = 0.0
    extrinsic_mm: float = 0.0
    extrinsic_deg: float = 0.0
    latency: int = 0
    drop: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("depth_noise", "extrinsic_mm", "extrinsic_deg"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError(f"SensorFaults.{name} must be a non-negative number, got {value!r}")
        for name in ("missing", "flying", "drop"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 <= value < 1):
                raise ConfigError(f"SensorFaults.{name} must be a probability in [0, 1), got {value!r}")
        if not isinstance(self.latency, int | np.integer) or self.latency < 0:
            raise ConfigError(f"SensorFaults.latency must be a non-negative integer of periods, got {self.latency!r}")

    @property
    def any(self) -> bool:
        """Whether any fault is on."""
        return any(getattr(self, f) for f in ("depth_noise", "missing", "flying", "extrinsic_mm", "extrinsic_deg")) or (
            self.latency > 0 or self.drop > 0
        )

    def calibration_error(self) -> NDArray[np.float64]:
        """The 4x4 error ``E`` of the reported camera pose: ``reported = true @ E`` (camera frame)."""
        rng = np.random.default_rng([0xCA1B, self.seed])
        axis, direction = rng.normal(size=3), rng.normal(size=3)
        error = np.eye(4)
        error[:3, :3] = Rotation.from_rotvec(np.deg2rad(self.extrinsic_deg) * axis / np.linalg.norm(axis)).as_matrix()
        error[:3, 3] = self.extrinsic_mm * 1e-3 * direction / np.linalg.norm(direction)
        return error


def noisy_depth(depth: ArrayLike, faults: SensorFaults, rng: np.random.Generator) -> NDArray[np.float32]:
    """``depth`` (m, ``(H, W)``) as a sensor with ``faults`` reads it: noise, flying pixels, then holes."""
    d = np.array(depth, dtype=np.float64)
    if faults.flying:
        # Neighbours in the four directions; an edge pixel lies between its nearest and farthest one.
        padded = np.pad(d, 1, mode="edge")
        neighbours = np.stack([padded[:-2, 1:-1], padded[2:, 1:-1], padded[1:-1, :-2], padded[1:-1, 2:]])
        near, far = np.minimum(d, neighbours.min(axis=0)), np.maximum(d, neighbours.max(axis=0))
        edge = (far - near) > EDGE_JUMP_M
        fly = edge & (rng.random(d.shape) < faults.flying)
        d = np.where(fly, near + rng.random(d.shape) * (far - near), d)
    if faults.depth_noise:
        d = d + rng.normal(size=d.shape) * faults.depth_noise * d**2
    if faults.missing:
        d[rng.random(d.shape) < faults.missing] = 0.0
    return d.astype(np.float32)


CLICK_PART = 0.05
"""A visible part of an object gets its own click when it holds this fraction of the object's pixels."""


def operator_clicks(seg: NDArray, points: NDArray, inside: NDArray, label: int) -> NDArray[np.float64]:
    """A user's clicks on object ``label``: one on each of its visible parts, the largest first.

    A part is a connected surface of the object's true pixels
    (:func:`~demogen_gym.envs.object_labels.surface_clusters`) holding at least :data:`CLICK_PART`
    of them: a handle seen apart from its body is a second click, as a user would give. Each
    click is the part's pixel nearest the centroid of its pixels, back-projected.

    Args:
        seg: ``(H, W)`` the simulator's labels.
        points: ``(H, W, 3)`` the pixels' world points.
        inside: ``(H, W)`` the pixels inside the task's crop.
        label: the object's label.

    Returns:
        ``(N, 3)`` world points, N >= 1.

    Raises:
        ValueError: the object has no pixel inside the crop.
    """
    from demogen_gym.envs.object_labels import surface_clusters

    mask = (np.asarray(seg) == label) & np.asarray(inside)
    if not mask.any():
        raise ValueError("no pixel inside the crop")
    parts = surface_clusters(np.asarray(points, np.float64), mask)
    ids, counts = np.unique(parts[mask], return_counts=True)
    order = np.argsort(-counts, kind="stable")
    # Scattered pixels with no part large enough still get one click: on the largest.
    chosen = (
        ids[order][counts[order] >= CLICK_PART * mask.sum()]
        if counts.max() >= CLICK_PART * mask.sum()
        else ids[order[:1]]
    )
    clicks = []
    for i in chosen:
        ij = np.argwhere(parts == i)
        best = ij[np.argmin(((ij - ij.mean(axis=0)) ** 2).sum(axis=1))]
        clicks.append(points[best[0], best[1]])
    return np.asarray(clicks, np.float64)


class SimDriver:
    """A live simulated task behind :class:`~demogen_gym.envs.robot_driver.RobotDriver`.

    Args:
        env_id: a simulated task (``DemoGen/PickCube-v0``, ``DemoGen/RobosuiteLift-v0``, ...).
        faults: the sensor and control faults (none by default).
        camera: the simulated camera (the task's default when None).
        seed: reset seed of the first episode; each later :meth:`reset` takes the next one
            unless :meth:`arrange` set the scene.

    The env runs with ``terminate_on_success=False``: a real robot does not stop at success;
    the success signal is the benchmark's (:meth:`benchmark_state`).
    """

    def __init__(
        self, env_id: str, faults: SensorFaults | None = None, camera: CameraSpec | None = None, seed: int = 0
    ) -> None:
        from demogen_gym.envs.factory import make_task_env

        self.env_id = env_id
        self.faults = faults or SensorFaults()
        # Labels are rendered for the operator's click only (benchmark_click), never sent through the protocol.
        self.env = make_task_env(env_id, camera=camera, rgb=True, labels=True, terminate_on_success=False)
        self.task = self.env.task
        self._true_extrinsics = np.asarray(self.env.camera_extrinsics, np.float64)
        self.intrinsics = np.asarray(self.env.camera_intrinsics, np.float64)
        self.extrinsics = self._true_extrinsics @ self.faults.calibration_error()
        self._rng = np.random.default_rng([0x5D51, self.faults.seed])
        self._next_seed = int(seed)
        self._arranged: tuple[int, dict[str, NDArray[np.float64]] | None] | None = None
        self._obs: dict[str, Any] | None = None
        self._info: dict[str, Any] = {}
        self._frame: RGBDFrame | None = None
        self._queue: collections.deque[NDArray[np.float32]] = collections.deque()
        self._held: NDArray[np.float32] | None = None
        self._steps = 0
        self._seed: int | None = None
        self._stopped = False

    # --- the operator's and the benchmark's side (not in the protocol) -------------------------
    def arrange(self, seed: int, object_poses: dict[str, ArrayLike] | None = None) -> None:
        """Set the scene of the next :meth:`reset`: its reset seed and, optionally, the object poses."""
        poses = None if object_poses is None else {k: np.asarray(v, np.float64) for k, v in object_poses.items()}
        self._arranged = (int(seed), poses)

    def benchmark_state(self) -> dict[str, Any]:
        """What only a benchmark may read: ``is_success`` now and the object poses (never a policy's input)."""
        return {
            keys.IS_SUCCESS: bool(self._info.get(keys.IS_SUCCESS, False)),
            keys.OBJECT_POSES: {k: np.asarray(v).tolist() for k, v in self._info.get(keys.OBJECT_POSES, {}).items()},
            "seed": self._seed,
        }

    def operator_view(self) -> dict[str, Any]:
        """The simulator's own observation now: what a scripted operator (the expert) acts on, never a policy."""
        self._need_reset()
        return self._obs

    def benchmark_click(self, name: str) -> NDArray[np.float64]:
        """Where an operator would click on object ``name`` now: ``(N, 3)``, one point on each visible part.

        The simulator's own labels stand in for the operator's eye (:func:`operator_clicks`);
        what the recipe receives is only the points (the ``prompts`` of the first-frame labels).

        Raises:
            DriverError: the object shows no pixel.
        """
        from demogen_gym.geometry.camera import backproject

        self._need_reset()
        k = list(self.env.object_names).index(name) + 1
        seg = np.asarray(self._obs[keys.SEGMENTATION])
        # Back-projected with the reported calibration, as the operator's tool would.
        points = backproject(np.asarray(self._obs[keys.DEPTH]), self.intrinsics, self.extrinsics)
        points = points.reshape(*seg.shape, 3)
        inside = self.task.crop.contains(points.reshape(-1, 3)).reshape(seg.shape)
        try:
            return operator_clicks(seg, points, inside, k)
        except ValueError as err:
            raise DriverError(f"object {name!r}: {err}: the operator cannot click on it") from None

    def close(self) -> None:
        """Close the simulation."""
        self.env.close()

    # --- the protocol ------------------------------------------------------------------
    def reset(self) -> None:
        """Reset the simulation to the arranged scene (or the next seed), the arm home."""
        seed, poses = self._arranged if self._arranged is not None else (self._next_seed, None)
        self._arranged = None
        self._next_seed = seed + 1
        self._seed = seed
        options = {keys.OPT_OBJECT_POSES: poses} if poses is not None else None
        self._obs, self._info = self.env.reset(seed=seed, options=options)
        self._queue.clear()
        self._held = self._hold_action()
        self._frame = None
        self._stopped = False
        self._new_frame()

    def read_frame(self) -> RGBDFrame:
        """The latest frame; with ``drop`` faults, sometimes the previous one again."""
        self._need_reset()
        return self._frame

    def read_state(self) -> RobotState:
        """The measured EE pose (world frame, scalar-first quaternion) and gripper opening."""
        self._need_reset()
        return RobotState(np.asarray(self.env.ee_pose(), np.float64), float(self.env.gripper_opening()))

    def send_target(self, ee_pose: NDArray[np.float64], gripper: float) -> None:
        """Queue the target; execute the one sent ``latency`` periods ago (or hold), one control period."""
        self._need_reset()
        if self._stopped:
            raise DriverError("the robot is stopped: reset() before sending targets")
        action = np.concatenate([np.asarray(ee_pose, np.float32).reshape(-1), [np.float32(gripper)]])
        self._queue.append(action)
        if len(self._queue) > self.faults.latency:
            self._held = self._queue.popleft()
        self._obs, _, _, _, self._info = self.env.step(self._held)
        self._steps += 1
        self._new_frame()

    def stop(self) -> None:
        """Halt: the queued targets are dropped and no target is accepted until :meth:`reset`."""
        self._queue.clear()
        self._stopped = True

    # --- internals -----------------------------------------------------------------------
    def _need_reset(self) -> None:
        if self._obs is None:
            raise DriverError("the simulated robot has not been reset")

    def _hold_action(self) -> NDArray[np.float32]:
        """Hold the arm where it is, the gripper open (the command a real arm idles at)."""
        return np.concatenate([np.asarray(self.env.ee_pose(), np.float32), [np.float32(-1.0)]])

    def _new_frame(self) -> None:
        if self._frame is not None and self.faults.drop and self._rng.random() < self.faults.drop:
            return  # the camera delivered nothing new: the previous frame stays the latest
        depth = np.asarray(self._obs[keys.DEPTH], np.float32)
        if self.faults.any:
            depth = noisy_depth(depth, self.faults, self._rng)
        self._frame = RGBDFrame(
            rgb=np.array(self._obs[keys.RGB], dtype=np.uint8),
            depth=depth,
            intrinsics=self.intrinsics,
            extrinsics=self.extrinsics,
            timestamp=self._steps * CONTROL_PERIOD_S,
        )

    def env_kwargs(self) -> dict[str, Any]:
        """The :func:`~demogen_gym.envs.real_robot.make_real_robot_env` arguments of this setup.

        What a user's calibration gives: the camera (as reported: with the calibration error),
        the image size, the safety box and crop the task uses, the object names.
        """
        depth = np.asarray(self._obs[keys.DEPTH]) if self._obs is not None else None
        if depth is None:
            raise DriverError("reset() the simulated robot before asking for its env arguments")
        return {
            "object_names": tuple(self.env.object_names),
            "safety_low": tuple(float(v) for v in self.task.reach_low),
            "safety_high": tuple(float(v) for v in self.task.reach_high),
            "image_size": (int(depth.shape[1]), int(depth.shape[0])),
            "crop": (tuple(self.task.crop.low), tuple(self.task.crop.high)),
            "intrinsics": self.intrinsics,
            "extrinsics": self.extrinsics,
        }
