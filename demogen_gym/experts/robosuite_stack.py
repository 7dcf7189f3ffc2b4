"""Scripted expert for DemoGen/RobosuiteStack-v0: pick cube A, put it on cube B, let go."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.robosuite_env import CUBE_A_HALF, CUBE_B_HALF
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert

__all__ = ["RobosuiteStackExpert"]


class RobosuiteStackExpert(WaypointExpert):
    """Top-down grasp of cube A's centre, carried 10 cm above the table onto cube B and released."""

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        a = state.object_poses["cube_a"][:3]
        b = state.object_poses["cube_b"][:3]
        up = np.array([0.0, 0.0, 0.10])
        # Cube A's centre when it rests on B, plus 5 mm so that it is dropped, not pressed in.
        on_b = b + np.array([0.0, 0.0, CUBE_B_HALF + CUBE_A_HALF + 0.005])
        return [
            Waypoint(a + up, OPEN, tolerance=0.01),
            Waypoint(a, OPEN, speed=0.01, tolerance=0.005),
            Waypoint(a, CLOSE, hold=6, tolerance=0.01),
            Waypoint(a + up, CLOSE, speed=0.01, tolerance=0.01),
            Waypoint(on_b + up, CLOSE, tolerance=0.01),
            Waypoint(on_b, CLOSE, speed=0.01, tolerance=0.005),
            Waypoint(on_b, OPEN, hold=6, tolerance=0.01),
            Waypoint(on_b + up, OPEN, speed=0.01, tolerance=0.01),
        ]
