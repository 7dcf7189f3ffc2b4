"""Scripted expert for DemoGen/DrawerClose-v0: down in front of the handle, then push it in."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.tasks.drawer_close import HANDLE_RADIUS, DrawerCloseState
from demogen_gym.experts.base import CLOSE, Waypoint, WaypointExpert

FINGER_FRONT = 0.023
"""How far (m) the closed fingers reach in +y beyond the EE point."""
GAP = 0.04
"""Free space (m) left between the fingers and the handle before the push."""
PUSH_HEIGHT = 0.075
"""EE (fingertip) height while pushing: the fingers then span the handle bar (z 0.08-0.10)."""
HOVER_HEIGHT = 0.20
"""Height of the approach above the pre-push pose, clear of the open drawer's walls."""
OVERSHOOT = 0.005
"""How far (m) past the fully closed handle position the push aims."""


class DrawerCloseExpert(WaypointExpert):
    """Closed fingers lowered in front of the handle's bar, then a straight push along +y."""

    def plan(self, state: DrawerCloseState) -> list[Waypoint]:
        handle = np.asarray(state.handle_pos, dtype=np.float64)
        contact_y = handle[1] - HANDLE_RADIUS - FINGER_FRONT
        pre = np.array([handle[0], contact_y - GAP, PUSH_HEIGHT])
        closed = np.array([handle[0], contact_y + state.drawer_opening + OVERSHOOT, PUSH_HEIGHT])
        return [
            Waypoint(np.array([pre[0], pre[1], HOVER_HEIGHT]), CLOSE, tolerance=0.015),
            Waypoint(pre, CLOSE, speed=0.01, tolerance=0.01),
            Waypoint(closed, CLOSE, speed=0.01, tolerance=0.01),
        ]
