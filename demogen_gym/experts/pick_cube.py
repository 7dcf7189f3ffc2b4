"""Scripted expert for DemoGen/PickCube-v0: above the cube, down, grasp, lift."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert
from demogen_gym.geometry.pose import TOP_DOWN_QUAT, quat_multiply, quat_to_yaw, yaw_quat

_NO_TURN = 1e-3
"""Cube yaws below this (rad) keep the unturned hand (a settling cube's yaw is not exactly 0)."""


def grasp_quat(cube_quat: np.ndarray) -> tuple[float, float, float, float]:
    """The top-down hand turned with the cube, by the least turn: its yaw folded into [-45, 45) deg.

    A cube repeats every 90 degrees, so the hand never turns further than that.
    """
    yaw = float(quat_to_yaw(cube_quat))
    folded = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
    if abs(folded) < _NO_TURN:
        return TOP_DOWN_QUAT  # exactly the unturned grasp: sources at yaw 0 stay bit for bit
    return tuple(float(v) for v in quat_multiply(yaw_quat(folded), TOP_DOWN_QUAT))


class PickCubeExpert(WaypointExpert):
    """Top-down grasp of the cube's centre, the hand turned with the cube, then a 12 cm lift."""

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        cube = state.object_poses["cube"][:3]
        q = grasp_quat(state.object_poses["cube"][3:])
        above = cube + np.array([0.0, 0.0, 0.10])
        grasp = cube.copy()
        # Loose tolerances: towards the far edge of the range the arm creeps the last
        # centimetre in y (along the finger-closing axis, where the fingers centre the cube).
        return [
            Waypoint(above, OPEN, tolerance=0.02, quat=q),
            Waypoint(grasp, OPEN, speed=0.01, tolerance=0.012, quat=q),
            Waypoint(grasp, CLOSE, hold=8, tolerance=0.02, quat=q),
            Waypoint(cube + np.array([0.0, 0.0, 0.14]), CLOSE, speed=0.01, tolerance=0.02, quat=q),
        ]
