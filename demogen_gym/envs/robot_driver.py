"""What a real arm + fixed RGB-D camera must provide: the driver protocol and its records.

A driver is written once per setup (see ``docs/real_robot.md``): five methods that read
the camera and the arm and command absolute EE targets. :class:`RobotDriver` is a
:class:`typing.Protocol` (no base class needed); :class:`RGBDFrame` and
:class:`RobotState` are what its readers return. :func:`resolve_driver` builds a driver
from a ``"module:factory"`` string, so that an env's ``spec.kwargs`` stay serialisable.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from demogen_gym.exceptions import DriverError

__all__ = ["DRIVER_METHODS", "DriverError", "RGBDFrame", "RobotDriver", "RobotState", "check_driver", "resolve_driver"]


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
            unit quaternion scalar first (see :mod:`demogen_gym.pose`).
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
