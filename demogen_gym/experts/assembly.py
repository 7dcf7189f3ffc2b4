"""Scripted expert for DemoGen/Assembly-v0: grasp the ring's handle, lift, carry over the peg, lower, release."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.envs.tasks.assembly import AssemblyState
from demogen_gym.experts.base import CLOSE, OPEN, Waypoint, WaypointExpert

GRASP_Z = 0.012
"""EE target height at the grasp: the pads reach down past the 3.2 cm tall handle to just above the table."""
APPROACH_HEIGHT = 0.18
"""Start of the vertical descent onto the handle, above the grasp point."""
CARRY_RING_Z = 0.22
"""Height of the ring's centre while it is carried: its underside (1.9 cm lower) clears the 10 cm peg by 10 cm.

That high, the carried hand also stays farther than the task's ``parse_distance`` from both objects.
"""
PLACE_RING_Z = 0.05
"""The ring's centre is lowered to this height, half way down the peg, before it is let go."""
RETREAT_HEIGHT = 0.10
"""How far the open hand rises after letting go."""


class AssemblyExpert(WaypointExpert):
    """Top-down grasp of the handle's centre, lift, carry at a fixed height, lower around the peg.

    The placing waypoints keep the grasp offset (EE minus ring centre) measured once the
    ring is lifted, so the ring's centre, not the hand, ends up on the peg's axis; the ring
    has only 9 mm of play around the peg.
    """

    def __init__(self, env: Any) -> None:
        super().__init__(env)
        self._offset: NDArray[np.float64] | None = None

    def reset(self) -> None:
        super().reset()
        self._offset = None

    def plan(self, state: AssemblyState) -> list[Waypoint]:
        handle = np.asarray(state.ring_handle, dtype=np.float64)
        peg = state.object_poses["peg"][:3]
        grasp = np.array([handle[0], handle[1], GRASP_Z])

        def over_peg(ring_z: float) -> Callable[[AssemblyState], NDArray[np.float64]]:
            def target(s: AssemblyState) -> NDArray[np.float64]:
                if self._offset is None:  # first called with the ring lifted in the hand
                    self._offset = s.ee_pose[:3] - s.object_poses["ring"][:3]
                return np.array([peg[0], peg[1], ring_z]) + self._offset

            return target

        carry_z = CARRY_RING_Z + (GRASP_Z - handle[2])
        return [
            Waypoint(grasp + np.array([0.0, 0.0, APPROACH_HEIGHT]), OPEN, tolerance=0.015),
            Waypoint(grasp, OPEN, speed=0.01, tolerance=0.008),
            Waypoint(grasp, CLOSE, hold=10, tolerance=0.02),
            Waypoint(np.array([grasp[0], grasp[1], carry_z]), CLOSE, tolerance=0.02),
            Waypoint(over_peg(CARRY_RING_Z), CLOSE, tolerance=0.008),
            Waypoint(over_peg(PLACE_RING_Z), CLOSE, speed=0.008, tolerance=0.01),
            Waypoint(over_peg(PLACE_RING_Z), OPEN, hold=8, tolerance=0.02),
            Waypoint(over_peg(PLACE_RING_Z + RETREAT_HEIGHT), OPEN, tolerance=0.02),
        ]
