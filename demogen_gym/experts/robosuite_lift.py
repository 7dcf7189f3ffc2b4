"""Scripted expert for DemoGen/RobosuiteLift-v0: above the cube, down, grasp, lift."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert

__all__ = ["RobosuiteLiftExpert"]


class RobosuiteLiftExpert(WaypointExpert):
    """Top-down grasp of the cube's centre with the Panda, then a 15 cm lift."""

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        cube = state.object_poses["cube"][:3]
        above = cube + np.array([0.0, 0.0, 0.10])
        return [
            Waypoint(above, OPEN, tolerance=0.01),
            Waypoint(cube, OPEN, speed=0.01, tolerance=0.005),
            # The Panda's fingers take ~0.3 s to close on a 4 cm cube.
            Waypoint(cube, CLOSE, hold=6, tolerance=0.01),
            Waypoint(cube + np.array([0.0, 0.0, 0.15]), CLOSE, speed=0.01, tolerance=0.01),
        ]
