"""Scripted expert for DemoGen/StackCube-v0: grasp the red cube, carry it over the green one, release."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.tasks.pick_cube import CUBE_HALF
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert

APPROACH_HEIGHT = 0.10
"""Height (m) above the red cube's centre from which the gripper descends on it."""
CARRY_Z = 0.13
"""EE height (m) while carrying: the held cube's bottom clears the green cube by ~5 cm."""
DROP_GAP = 0.006
"""Gap (m) aimed for between the two cubes when the fingers open.

The arm sags ~4 mm below its target under gravity, so the held cube may also end up
resting on the green one; the place waypoint's tolerance (8 mm) counts both as reached.
"""
RETREAT_Z = 0.16
"""EE height (m) the gripper withdraws to after letting go."""


class StackCubeExpert(WaypointExpert):
    """Top-down grasp of the red cube, lift, carry above the green cube, lower, open, retreat.

    The carry and place targets are closed-loop: they move the EE so that the *held cube*
    (not the EE) lands over the green cube's centre, which absorbs any slip of the cube
    between the fingers during the grasp.
    """

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        red = state.object_poses["red_cube"][:3].copy()
        up = np.array([0.0, 0.0, 1.0])

        def over_green(height: float) -> Any:
            """EE target putting the held red cube's centre ``height`` above the green cube's centre."""

            def target(s: PrivilegedState) -> NDArray[np.float64]:
                poses = s.object_poses
                held = s.ee_pose[:3] - poses["red_cube"][:3]  # cube centre to EE, fixed while held
                return poses["green_cube"][:3] + height * up + held

            return target

        def carry(s: PrivilegedState) -> NDArray[np.float64]:
            goal = over_green(0.0)(s)
            goal[2] = CARRY_Z
            return goal

        place_height = 2 * CUBE_HALF + DROP_GAP
        return [
            Waypoint(red + APPROACH_HEIGHT * up, OPEN, tolerance=0.015),
            Waypoint(red, OPEN, speed=0.01, tolerance=0.008),
            Waypoint(red, CLOSE, hold=8, tolerance=0.02),
            Waypoint(red + (CARRY_Z - red[2]) * up, CLOSE, speed=0.01, tolerance=0.02),
            Waypoint(carry, CLOSE, tolerance=0.01),
            Waypoint(over_green(place_height), CLOSE, speed=0.006, tolerance=0.008, hold=3),
            Waypoint(over_green(place_height), OPEN, hold=8, tolerance=0.02),
            Waypoint(lambda s: np.array([*s.ee_pose[:2], RETREAT_Z]), OPEN, speed=0.01, tolerance=0.02),
        ]
