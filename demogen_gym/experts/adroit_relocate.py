"""Scripted expert for DemoGen/AdroitRelocate-v0: approach, power grasp, carry to the goal.

The hand base follows waypoints like every other expert (:class:`WaypointExpert`), with
the palm pitched down by :data:`PITCH` throughout, so that the fingers reach under the
ball; the expert's gripper channel is turned into the 24 hand joint targets, moved from
:data:`OPEN_HAND` to :data:`POWER_GRASP` (and back) at a bounded rate, so that the finger
joints close smoothly around the ball.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.adroit_env import HAND_JOINTS
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert

__all__ = ["OPEN_HAND", "PITCH", "POWER_GRASP", "AdroitRelocateExpert", "hand_base_quat"]

PITCH = 0.25
"""Downward pitch (rad) of the hand base: the palm faces the table, the fingertips lower than the wrist."""


def _hand(**angles: float) -> NDArray[np.float64]:
    targets = np.zeros(len(HAND_JOINTS))
    for name, value in angles.items():
        targets[HAND_JOINTS.index(name)] = value
    return targets


OPEN_HAND = _hand()
"""All 24 hand joints at 0: wrist straight, fingers extended."""
_CURL = {f"{f}J{i}": 1.2 for f in ("FF", "MF", "RF", "LF") for i in (2, 1, 0)}
POWER_GRASP = _hand(**_CURL, THJ4=0.8, THJ3=1.2, THJ2=0.2, THJ1=0.5, THJ0=-0.8)
"""Fingers curled at their three flexion joints, the thumb turned under and across the palm."""
_CLOSE_RATE = 0.05
"""Fraction of the way from open to grasp the hand moves per step (20 steps to close)."""
# The palm frame's target relative to the ball's centre at the grasp: the ball sits under
# the palm, a little towards the wrist, where the thumb and the fingers' tips meet.
_GRASP_OFFSET = np.array([0.0, -0.02, 0.01])
_ABOVE = np.array([0.0, 0.0, 0.12])


def hand_base_quat(pitch: float) -> tuple[float, float, float, float]:
    """The hand-base orientation pitched down by ``pitch`` (a turn about world -x: the forearm's rest x axis)."""
    return (float(np.cos(pitch / 2)), float(-np.sin(pitch / 2)), 0.0, 0.0)


class AdroitRelocateExpert(WaypointExpert):
    """Above the ball, down, close the hand, carry the ball's centre to the goal.

    The carry waypoint keeps the ball's offset in the hand as measured (the ball settles
    a few millimetres into the grasp), so that it is the ball that arrives at the goal.
    """

    max_steps_per_waypoint = 60

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self._closure = 0.0

    def reset(self) -> None:
        super().reset()
        self._closure = 0.0

    def plan(self, state: dict[str, Any]) -> list[Waypoint]:
        poses = state[keys.OBJECT_POSES]
        ball, goal = poses["ball"][:3], poses["goal"][:3]
        grasp = ball + _GRASP_OFFSET
        quat = hand_base_quat(PITCH)

        def carry(s: dict[str, Any]) -> NDArray[np.float64]:
            return goal - (s[keys.OBJECT_POSES]["ball"][:3] - s[keys.STATE_EE_POSE][:3])

        return [
            Waypoint(grasp + _ABOVE, OPEN, speed=0.015, tolerance=0.02, quat=quat),
            Waypoint(grasp, OPEN, speed=0.01, tolerance=0.01, hold=3, quat=quat),
            Waypoint(grasp, CLOSE, tolerance=0.02, hold=int(1 / _CLOSE_RATE) + 10, quat=quat),
            Waypoint(grasp + np.array([0.0, 0.0, 0.05]), CLOSE, speed=0.01, tolerance=0.02, quat=quat),
            Waypoint(carry, CLOSE, speed=0.01, tolerance=0.01, hold=20, quat=quat),
        ]

    def __call__(self, obs: Any) -> NDArray[np.float32]:
        base = super().__call__(obs)  # pose (7) + gripper command (1)
        goal = 1.0 if base[7] > 0 else 0.0
        self._closure += float(np.clip(goal - self._closure, -_CLOSE_RATE, _CLOSE_RATE))
        fingers = OPEN_HAND + self._closure * (POWER_GRASP - OPEN_HAND)
        return np.concatenate([base[:7], fingers]).astype(np.float32)
