"""Scripted expert for DemoGen/HandlePress-v0: closed fingers onto the lever, then straight down."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.tasks.handle_press import HANDLE_TRAVEL, HandlePressState
from demogen_gym.experts.base import CLOSE, Waypoint, WaypointExpert

LEVER_OFFSET = 0.044
"""The EE is this far (m) in +y of the grip's axis, so that the closed fingers (-1.2 to
+2.3 cm from the EE) land on the lever's flat top 1 cm behind the round 2.2 cm radius grip.
The fingers' gap is narrower than the grip, which would wedge between them; open fingers
would reach the table's near wall when the toaster stands close to it."""
LEVER_DROP = 0.011
"""How far (m) the lever's flat top lies below the grip's top."""
CLEARANCE = 0.06
"""Height (m) above the lever's top at which the EE comes over it."""
OVERSHOOT = 0.01
"""How far (m) below the fully pressed lever the press aims, so the lever reaches its stop."""


class HandlePressExpert(WaypointExpert):
    """Closed fingers over the lever just behind its grip, then a slow vertical press through its travel."""

    def plan(self, state: HandlePressState) -> list[Waypoint]:
        grip = np.asarray(state.grip_top, dtype=np.float64)
        lever = grip + np.array([0.0, LEVER_OFFSET, -LEVER_DROP])
        return [
            Waypoint(lever + np.array([0.0, 0.0, CLEARANCE]), CLOSE, tolerance=0.015),
            Waypoint(lever - np.array([0.0, 0.0, HANDLE_TRAVEL + OVERSHOOT]), CLOSE, speed=0.006, tolerance=0.01),
        ]
