"""Scripted expert for DemoGen/BoxLid-v0: grasp the lid's handle, lift, carry over the box, lower, release."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.tasks.box_lid import HANDLE_HEIGHT, LID_ON_BOX_Z
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert

GRASP_BELOW_BAR = 0.02
"""The fingertips go this far below the handle bar's axis, so the bar sits in the pads, not at their tips."""
APPROACH_HEIGHT = 0.15
"""Start of the vertical descent onto the handle, above the grasp point."""
CARRY_LID_Z = 0.16
"""Height of the lid's ``top_link`` while it is carried: its underside (1.6 cm lower) clears the 6 cm walls."""
PLACE_CLEARANCE = 0.004
"""The EE target stops this far above the lid lying on the box; the fingers then open."""
RETREAT_HEIGHT = 0.10
"""How far the open hand rises after letting go."""


class BoxLidExpert(WaypointExpert):
    """Top-down grasp of the handle bar's centre, lift, carry at a fixed height, lower onto the box.

    The placing waypoints keep the grasp offset (EE minus lid, in x-y) measured once the
    lid is lifted, so the lid, not the hand, is centred over the box even if the bar sits
    off-centre between the pads.
    """

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self._offset: NDArray[np.float64] | None = None

    def reset(self) -> None:
        super().reset()
        self._offset = None

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        lid = state.object_poses["lid"][:3]
        box = state.object_poses["box"][:3]
        grasp = lid + np.array([0.0, 0.0, HANDLE_HEIGHT - GRASP_BELOW_BAR])
        ee_above_lid = HANDLE_HEIGHT - GRASP_BELOW_BAR  # EE height above top_link once grasped
        carry_z = CARRY_LID_Z + ee_above_lid
        place_z = box[2] + LID_ON_BOX_Z + PLACE_CLEARANCE + ee_above_lid

        def over_box(z: float) -> Callable[[PrivilegedState], NDArray[np.float64]]:
            def target(s: PrivilegedState) -> NDArray[np.float64]:
                if self._offset is None:  # first called with the lid lifted in the hand
                    self._offset = s.ee_pose[:2] - s.object_poses["lid"][:2]
                return np.array([box[0] + self._offset[0], box[1] + self._offset[1], z])

            return target

        return [
            Waypoint(grasp + np.array([0.0, 0.0, APPROACH_HEIGHT]), OPEN, tolerance=0.015),
            Waypoint(grasp, OPEN, speed=0.01, tolerance=0.008),
            Waypoint(grasp, CLOSE, hold=10, tolerance=0.02),
            Waypoint(np.array([grasp[0], grasp[1], carry_z]), CLOSE, tolerance=0.02),
            Waypoint(over_box(carry_z), CLOSE, tolerance=0.01),
            Waypoint(over_box(place_z), CLOSE, speed=0.01, tolerance=0.01),
            Waypoint(over_box(place_z), OPEN, hold=8, tolerance=0.02),
            Waypoint(over_box(place_z + RETREAT_HEIGHT), OPEN, tolerance=0.02),
        ]
