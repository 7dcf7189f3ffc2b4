"""Scripted expert for DemoGen/PickCube-v0: above the cube, down, grasp, lift."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.policies.base import CLOSE, OPEN, Waypoint, WaypointExpert


class PickCubeExpert(WaypointExpert):
    """Top-down grasp of the cube's centre, then a 12 cm lift."""

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        cube = state.object_poses["cube"][:3]
        above = cube + np.array([0.0, 0.0, 0.10])
        grasp = cube.copy()
        # Loose tolerances: towards the far edge of the range the arm creeps the last
        # centimetre in y (along the finger-closing axis, where the fingers centre the cube).
        return [
            Waypoint(above, OPEN, tolerance=0.02),
            Waypoint(grasp, OPEN, speed=0.01, tolerance=0.012),
            Waypoint(grasp, CLOSE, hold=8, tolerance=0.02),
            Waypoint(cube + np.array([0.0, 0.0, 0.14]), CLOSE, speed=0.01, tolerance=0.02),
        ]
