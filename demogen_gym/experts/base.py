"""Scripted experts: privileged-state controllers that output absolute EE-pose actions.

An expert is an ``obs -> action`` callable built on an env; it reads the simulator's
privileged state through ``env.unwrapped.privileged_state()`` and follows a list of
waypoints at a bounded speed, so its actions form smooth absolute target trajectories
(the kind of source demonstration DemoGen parses into motion and skill segments).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.geometry.pose import TOP_DOWN_QUAT, make_action, quat_angle, quat_slerp

__all__ = ["ScriptedExpert", "Waypoint", "WaypointExpert", "OPEN", "CLOSE"]

OPEN = -1.0
"""Gripper command that opens the fingers."""
CLOSE = 1.0
"""Gripper command that closes the fingers."""


class ScriptedExpert:
    """Base class: ``expert(obs) -> action``; call :meth:`reset` at each episode start.

    Args:
        env: the env (wrapped or not) the expert acts in.
    """

    def __init__(self, env: gym.Env) -> None:
        self.env = env.unwrapped

    def reset(self) -> None:
        """Forget the previous episode."""

    def __call__(self, obs: Any) -> NDArray[np.float32]:
        raise NotImplementedError

    def state(self) -> PrivilegedState:
        """The env's privileged state (object poses, EE pose, task extras)."""
        return self.env.privileged_state()


@dataclass
class Waypoint:
    """A target the EE moves to, then holds the gripper command for ``hold`` steps.

    Attributes:
        position: EE target (m), or a callable of the privileged state returning it, so a
            waypoint can track a moving object.
        gripper: gripper command while moving to and holding this waypoint.
        speed: maximum EE target displacement per step (m).
        tolerance: distance (m) from the measured EE at which the waypoint is reached.
        hold: steps to stay once reached (e.g. to let the fingers close).
        quat: EE orientation target (w, x, y, z).
    """

    position: NDArray[np.float64] | Callable[[PrivilegedState], NDArray[np.float64]]
    gripper: float
    speed: float = 0.015
    tolerance: float = 0.01
    hold: int = 0
    quat: tuple[float, float, float, float] = field(default=TOP_DOWN_QUAT)


class WaypointExpert(ScriptedExpert):
    """An expert that plans waypoints from the state at reset and follows them.

    Subclasses implement :meth:`plan`. The commanded target moves towards each waypoint
    by at most ``speed`` per step and turns towards its orientation by at most
    :attr:`turn_speed`; the waypoint counts as reached when the measured EE is within
    ``tolerance`` of it (and the commanded orientation has arrived), then it is held
    ``hold`` steps. After the last waypoint the expert keeps commanding it.
    """

    max_steps_per_waypoint = 80
    """Give up waiting on an unreachable waypoint after this many steps."""
    turn_speed = 0.05
    """Largest change of the commanded orientation per step (rad): a re-orientation is a smooth turn."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._plan: list[Waypoint] = []
        self._index = 0
        self._held = 0
        self._steps_here = 0
        self._target: NDArray[np.float64] | None = None
        self._quat: NDArray[np.float64] | None = None

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        """Waypoints for the episode, from the privileged state at its first step."""
        raise NotImplementedError

    def reset(self) -> None:
        self._plan = []
        self._index = 0
        self._held = 0
        self._steps_here = 0
        self._target = None
        self._quat = None

    @property
    def done(self) -> bool:
        """Whether the last waypoint has been reached and held."""
        return bool(self._plan) and self._index >= len(self._plan)

    def __call__(self, obs: Any) -> NDArray[np.float32]:
        state = self.state()
        ee = state.ee_pose[:3]
        if not self._plan:
            self._plan = self.plan(state)
            self._target = ee.copy()
            self._quat = np.asarray(self._plan[0].quat, dtype=np.float64)
        wp = self._plan[min(self._index, len(self._plan) - 1)]
        assert self._quat is not None
        angle = float(quat_angle(self._quat, wp.quat))
        turned = angle <= self.turn_speed
        self._quat = (
            np.asarray(wp.quat, dtype=np.float64)
            if turned
            else quat_slerp(self._quat, wp.quat, [self.turn_speed / angle])[0]
        )
        goal = np.asarray(wp.position(state) if callable(wp.position) else wp.position, dtype=np.float64)
        assert self._target is not None
        delta = goal - self._target
        dist = np.linalg.norm(delta)
        self._target = goal.copy() if dist <= wp.speed else self._target + delta * (wp.speed / dist)
        if self._index < len(self._plan):
            self._steps_here += 1
            reached = np.linalg.norm(goal - ee) <= wp.tolerance and dist <= wp.speed and turned
            if reached or self._steps_here >= self.max_steps_per_waypoint:
                if self._held >= wp.hold:
                    self._index += 1
                    self._held = 0
                    self._steps_here = 0
                else:
                    self._held += 1
        return make_action(self._target, self._quat, wp.gripper)
