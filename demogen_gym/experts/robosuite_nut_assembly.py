"""Scripted expert for DemoGen/RobosuiteNutAssembly-v0: grasp the nut's handle, thread it over the peg."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.robosuite_env import NUT_HANDLE_OFFSET, NUT_REST_Z, PEG_TOP
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert
from demogen_gym.geometry.pose import POS, QUAT, TOP_DOWN_QUAT, quat_multiply, quat_to_matrix, quat_to_yaw, yaw_quat

__all__ = ["RobosuiteNutAssemblyExpert"]

CARRY_Z = PEG_TOP + 0.05
"""EE (= nut) height while carrying: the nut's underside 4 cm above the peg's top."""
RELEASE_Z = NUT_REST_Z + 0.03
"""EE height at which the nut is let go: 3 cm above resting, already threaded over the peg."""


def _square_yaw(yaw: float) -> float:
    """The yaw in (-45°, 45°] that a square ring's yaw is equivalent to."""
    return float((yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4)


class RobosuiteNutAssemblyExpert(WaypointExpert):
    """Top-down grasp across the handle at the nut's yaw, carried up, turned square, lowered over the peg.

    The grasp and the lift are planned from the nut's pose at the first step. The placement
    waypoints are functions of the state: the EE goes where it puts the nut's *measured*
    centre on the peg's axis, so that a nut that slipped a few millimetres in the fingers is
    still threaded (the hole leaves 6.75 mm each side).
    """

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        nut = state.object_poses["nut"]
        peg = state.object_poses["peg"][POS]
        handle = nut[POS] + quat_to_matrix(nut[QUAT]) @ np.array([NUT_HANDLE_OFFSET, 0.0, 0.0])
        handle[2] = NUT_REST_Z
        # Fingers close across the handle: the gripper turns with the nut's yaw.
        nut_yaw = float(quat_to_yaw(nut[QUAT]))
        grasp_quat = tuple(quat_multiply(yaw_quat(nut_yaw), TOP_DOWN_QUAT))
        # Over the peg the ring must be square to it: turn by the yaw left over modulo 90°.
        place_quat = tuple(quat_multiply(yaw_quat(nut_yaw - _square_yaw(nut_yaw)), TOP_DOWN_QUAT))

        def over_peg(z: float) -> Callable[[PrivilegedState], NDArray[np.float64]]:
            """A waypoint position: the EE where the nut's measured centre is over the peg, at height z."""

            def position(s: PrivilegedState) -> NDArray[np.float64]:
                ee = s.ee_pose[POS]
                centre = s.object_poses["nut"][POS]
                return np.array([ee[0] + peg[0] - centre[0], ee[1] + peg[1] - centre[1], z])

            return position

        up = np.array([0.0, 0.0, 0.10])
        return [
            Waypoint(handle + up, OPEN, tolerance=0.01, quat=grasp_quat),
            Waypoint(handle, OPEN, speed=0.01, tolerance=0.004, quat=grasp_quat),
            Waypoint(handle, CLOSE, hold=8, tolerance=0.01, quat=grasp_quat),
            Waypoint(np.r_[handle[:2], CARRY_Z], CLOSE, speed=0.01, tolerance=0.01, quat=grasp_quat),
            Waypoint(over_peg(CARRY_Z), CLOSE, tolerance=0.01, quat=place_quat),
            Waypoint(over_peg(CARRY_Z), CLOSE, speed=0.005, tolerance=0.002, hold=4, quat=place_quat),
            Waypoint(over_peg(RELEASE_Z), CLOSE, speed=0.008, tolerance=0.006, quat=place_quat),
            Waypoint(over_peg(RELEASE_Z), OPEN, hold=6, tolerance=0.01, quat=place_quat),
            Waypoint(over_peg(RELEASE_Z + 0.12), OPEN, speed=0.01, tolerance=0.01, quat=place_quat),
        ]
