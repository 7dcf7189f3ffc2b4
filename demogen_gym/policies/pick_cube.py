"""Scripted expert for DemoGen/PickCube-v0: above the cube, down, grasp, lift."""

from __future__ import annotations

from typing import Any

import numpy as np

from demogen_gym import keys
from demogen_gym.policies.base import CLOSE, OPEN, Waypoint, WaypointExpert


class PickCubeExpert(WaypointExpert):
    """Top-down grasp of the cube's centre, then a 12 cm lift."""

    def plan(self, state: dict[str, Any]) -> list[Waypoint]:
        cube = state[keys.OBJECT_POSES]["cube"][:3]
        above = cube + np.array([0.0, 0.0, 0.10])
        grasp = cube.copy()
        return [
            Waypoint(above, OPEN, tolerance=0.015),
            Waypoint(grasp, OPEN, speed=0.01, tolerance=0.008),
            Waypoint(grasp, CLOSE, hold=8, tolerance=0.02),
            Waypoint(cube + np.array([0.0, 0.0, 0.14]), CLOSE, speed=0.01, tolerance=0.02),
        ]
