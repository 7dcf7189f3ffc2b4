"""Scripted expert for DemoGen/ButtonSmall-v0: above the button, then straight down onto it."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.tasks.button_small import BUTTON_TOP
from demogen_gym.experts.base import CLOSE, Waypoint, WaypointExpert

CLEARANCE = 0.05
"""Height (m) above the button's top at which the EE comes over it."""
PRESS = 0.09
"""How far (m) below the released button's top the EE is driven: MetaWorld counts the
button as pressed only past its nominal 6 cm travel, so the push must lean on the stop."""


class ButtonSmallExpert(WaypointExpert):
    """Closed fingers over the button's centre, then a slow vertical press."""

    def plan(self, state: PrivilegedState) -> list[Waypoint]:
        top = state.object_poses["button"][:3] + np.array([0.0, 0.0, BUTTON_TOP])
        return [
            Waypoint(top + np.array([0.0, 0.0, CLEARANCE]), CLOSE, tolerance=0.015),
            Waypoint(top - np.array([0.0, 0.0, PRESS]), CLOSE, speed=0.008, tolerance=0.01),
        ]
