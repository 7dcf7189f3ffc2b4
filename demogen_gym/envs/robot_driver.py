"""What a real arm + fixed RGB-D camera must provide: the driver protocol and its records.

A driver is written once per setup (see ``docs/real_robot.md``): five methods that read
the camera and the arm and command absolute EE targets. :class:`RobotDriver` is a
:class:`typing.Protocol` (no base class needed); :class:`RGBDFrame` and
:class:`RobotState` are what its readers return. :func:`resolve_driver` builds a driver
from a ``"module:factory"`` string, so that an env's ``spec.kwargs`` stay serialisable;
:func:`checked_depth`, :func:`checked_rgb` and :func:`agent_pos_of` hold what a driver
reports to the project's conventions (units, frames, quaternion order), naming what is off.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import DriverError
from demogen_gym.geometry.camera import MAX_DEPTH
from demogen_gym.geometry.pose import AGENT_POS_HIGH, POS, POSE_DIM, QUAT

__all__ = [
    "DRIVER_METHODS",
    "DriverError",
    "RGBDFrame",
    "RobotDriver",
    "RobotState",
    "agent_pos_of",
    "check_driver",
    "checked_depth",
    "checked_rgb",
    "resolve_driver",
    "sanitise_depth",
]


@dataclass(frozen=True)
class RGBDFrame:
    """One camera frame, as a driver reports it.

    Attributes:
        rgb: ``(H, W, 3)`` uint8 colour image, registered to the depth image.
        depth: ``(H, W)`` float32 depth along the optical axis in metres; 0, NaN or inf
            where the sensor has no reading.
        intrinsics: 3x3 pinhole K of the depth image (pixels).
        extrinsics: 4x4 world-from-camera transform, OpenCV axes (x right, y down, z forward).
        timestamp: capture time (s, any fixed origin).
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    intrinsics: NDArray[np.float64]
    extrinsics: NDArray[np.float64]
    timestamp: float


@dataclass(frozen=True)
class RobotState:
    """The arm's measured state, as a driver reports it.

    Attributes:
        ee_pose: EE pose 7-vector ``(x, y, z, qw, qx, qy, qz)`` in the world frame, metres,
            unit quaternion scalar first (see :mod:`demogen_gym.geometry.pose`).
        gripper_opening: 0 closed .. 1 fully open.
    """

    ee_pose: NDArray[np.float64]
    gripper_opening: float


@runtime_checkable
class RobotDriver(Protocol):
    """What :class:`~demogen_gym.envs.real_robot.RealRobotEnv` needs from an arm + camera.

    Every method may raise :class:`DriverError`; any other exception is treated as a bug and
    re-raised (after stopping the robot).
    """

    def read_frame(self) -> RGBDFrame:
        """The latest camera frame (taken after the last :meth:`send_target` settled)."""
        ...

    def read_state(self) -> RobotState:
        """The arm's current measured EE pose and gripper opening."""
        ...

    def send_target(self, ee_pose: NDArray[np.float64], gripper: float) -> None:
        """Command an absolute EE target (7-vector, world frame) and gripper (-1 open .. +1 close).

        Returns after one control period, so that the next reads see its effect.
        """
        ...

    def stop(self) -> None:
        """Halt all motion now (hold position). Must be safe to call at any time, repeatedly."""
        ...

    def reset(self) -> None:
        """Bring the robot to its start configuration (move home, wait for the operator)."""
        ...


DRIVER_METHODS = ("read_frame", "read_state", "send_target", "stop", "reset")
"""The methods of :class:`RobotDriver`, in the order the docs list them."""


def check_driver(driver: Any) -> None:
    """Raise :class:`TypeError` naming the protocol methods ``driver`` lacks."""
    if not isinstance(driver, RobotDriver):
        missing = [m for m in DRIVER_METHODS if not hasattr(driver, m)]
        raise TypeError(f"driver {type(driver).__name__} is not a RobotDriver: it lacks {missing}")


# A reported quaternion this far from unit norm is a driver bug (wrong layout, x,y,z,w
# order, Euler angles), not rounding; within it the value is passed through untouched.
_QUAT_NORM_TOL = 1e-3
# Frames must carry the camera the env was built with; calibration files round-trip
# through text, so allow that much.
_CAMERA_TOL = 1e-6


def sanitise_depth(depth: ArrayLike) -> NDArray[np.float32]:
    """Depth in ``[0, MAX_DEPTH]`` float32, sensor holes (0, NaN, inf) at ``MAX_DEPTH`` (no point)."""
    # Sensors mark holes with 0 (RealSense, Azure Kinect) or NaN; back-projected they would
    # become points at the camera centre, so they take the sim's "no surface" value.
    d = np.array(depth, dtype=np.float32)
    d[~np.isfinite(d) | (d <= 0.0)] = MAX_DEPTH
    return np.minimum(d, MAX_DEPTH)


def checked_depth(
    frame: Any,
    state: Any,
    image_size: tuple[int, int],
    intrinsics: NDArray[np.float64],
    extrinsics: NDArray[np.float64],
) -> NDArray[np.float32]:
    """The frame's depth, checked against the convention and sanitised (:func:`sanitise_depth`).

    Args:
        frame: what ``read_frame()`` returned.
        state: what ``read_state()`` returned.
        image_size: ``(width, height)`` the env was built for.
        intrinsics: the env's 3x3 K, which every frame must carry.
        extrinsics: the env's 4x4 world-from-camera, which every frame must carry.

    Raises:
        DriverError: the records are of the wrong type, the depth is all holes, of the wrong
            size or not float metres, or the camera moved.
    """
    depth = np.asarray(frame.depth)
    if depth.size and np.issubdtype(depth.dtype, np.number) and not np.any(np.isfinite(depth) & (depth > 0)):
        # Holes are normal; a frame that is all holes is a camera fault, not an empty scene.
        raise DriverError("the depth frame has no valid pixel (all non-finite or <= 0)")
    if not isinstance(frame, RGBDFrame) or not isinstance(state, RobotState):
        raise DriverError(
            f"read_frame()/read_state() must return RGBDFrame/RobotState, got "
            f"{type(frame).__name__}/{type(state).__name__}"
        )
    width, height = image_size
    if depth.shape != (height, width):
        raise DriverError(
            f"depth image is {depth.shape} (H, W), but image_size (width, height) = {image_size} "
            f"expects {(height, width)}"
        )
    if not np.issubdtype(depth.dtype, np.floating):
        raise DriverError(
            f"depth must be float metres, got dtype {depth.dtype} (raw sensor units? multiply by the depth scale)"
        )
    if not np.allclose(frame.intrinsics, intrinsics, rtol=0, atol=_CAMERA_TOL) or not np.allclose(
        frame.extrinsics, extrinsics, rtol=0, atol=_CAMERA_TOL
    ):
        raise DriverError("the frame's intrinsics/extrinsics differ from the env's: the camera must stay fixed")
    return sanitise_depth(depth)


def checked_rgb(frame: RGBDFrame, image_size: tuple[int, int]) -> NDArray[np.uint8]:
    """A copy of the frame's colour image; raises :class:`DriverError` unless it is ``(H, W, 3)`` uint8."""
    width, height = image_size
    rgb = np.asarray(frame.rgb)
    if rgb.shape != (height, width, 3) or rgb.dtype != np.uint8:
        raise DriverError(f"rgb must be ({height}, {width}, 3) uint8, got {rgb.shape} {rgb.dtype}")
    return np.array(rgb)


def agent_pos_of(state: RobotState) -> NDArray[np.float32]:
    """The ``agent_pos`` observation of a measured state (canonical quaternion sign, opening clipped).

    Raises:
        DriverError: the EE pose is not a finite 7-vector with a unit quaternion near the world
            origin (millimetres? another frame?), or the opening is not finite.
    """
    pose = np.asarray(state.ee_pose, dtype=np.float64).reshape(-1)
    if pose.shape != (POSE_DIM,) or not np.all(np.isfinite(pose)):
        raise DriverError(f"ee_pose must be a finite 7-vector (x, y, z, qw, qx, qy, qz), got {pose.tolist()}")
    norm = np.linalg.norm(pose[QUAT])
    if abs(norm - 1.0) > _QUAT_NORM_TOL:
        raise DriverError(f"ee_pose quaternion {pose[QUAT].tolist()} has norm {norm:.4f}, not 1 (expected w, x, y, z)")
    if np.any(np.abs(pose[POS]) > AGENT_POS_HIGH[POS]):
        raise DriverError(
            f"ee_pose position {pose[POS].tolist()} is more than {AGENT_POS_HIGH[0]} m from the world origin: "
            "is the driver reporting millimetres, or in another frame?"
        )
    if pose[3] < 0:  # the canonical sign (w >= 0) of the project's convention; same rotation
        pose[QUAT] = -pose[QUAT]
    opening = float(state.gripper_opening)
    if not np.isfinite(opening):
        raise DriverError(f"gripper_opening must be finite, got {opening}")
    # Encoders over- and undershoot their calibrated range slightly; the space is [0, 1].
    return np.concatenate([pose, [np.clip(opening, 0.0, 1.0)]]).astype(np.float32)


def resolve_driver(driver: RobotDriver | str, driver_kwargs: Mapping[str, Any] | None = None) -> RobotDriver:
    """A driver instance, or one built by calling the ``"module:factory"`` it names with ``driver_kwargs``.

    Raises:
        ValueError: a malformed or unloadable driver string, or ``driver_kwargs`` with an instance.
    """
    if not isinstance(driver, str):
        if driver_kwargs:
            raise ValueError("driver_kwargs are only used with a 'module:factory' driver string")
        return driver
    module, sep, attr = driver.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"driver string must be 'module:factory', got {driver!r}")
    try:
        factory = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"cannot load driver factory {driver!r}: {err}") from err
    return factory(**dict(driver_kwargs or {}))
