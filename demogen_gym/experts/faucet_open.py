"""Scripted expert for DemoGen/FaucetOpen-v0: down beside the handle, then push it round an arc."""

from __future__ import annotations

import numpy as np

from demogen_gym.envs.tasks.faucet_open import HANDLE_RADIUS, FaucetOpenState
from demogen_gym.experts.base import CLOSE, Waypoint, WaypointExpert

LEVER = 0.08
"""Distance (m) from the pivot along the handle at which the fingers push."""
PUSH_HEIGHT = 0.10
"""EE (fingertip) height while pushing: the fingers span the handle (z 0.108-0.142)."""
HOVER_HEIGHT = 0.30
"""Height of the approach above the pre-contact pose (the faucet's top is at 0.145).

High enough that the skill segment of the parse (EE within 10 cm of the faucet's points)
begins on the vertical descent: a generated demo's straight-line motion then ends above
the handle instead of beside it (from 0.22, 48 % of generated demos clipped the handle).
"""
GAP = 0.03
"""Free space (m) between fingers and handle at the pre-contact pose."""
PRESS = 0.005
"""How far (m) the targets lie inside the handle, so the lagging EE keeps contact."""
FINAL_ANGLE = np.radians(95.0)
"""Last handle angle of the arc; the joint stops at 90 degrees, success comes at ~80."""
ARC_STEP = np.radians(7.5)
"""Angle between consecutive arc waypoints."""
FINGER_HALF_X = 0.015
"""Half-width (m) of the closed fingers along x."""
FINGER_FRONT_Y = 0.023
"""How far (m) the closed fingers reach in +y beyond the EE point."""


def _push_point(pivot: np.ndarray, angle: float, clearance: float) -> np.ndarray:
    """EE position that touches the handle at ``angle`` from the side it is pushed on, ``clearance`` away."""
    along = np.array([np.sin(angle), -np.cos(angle)])  # the handle points -y at angle 0
    push_dir = np.array([np.cos(angle), np.sin(angle)])  # where an anticlockwise turn moves it
    # Extent of the closed fingers' box towards the handle (their support along push_dir).
    reach = FINGER_HALF_X * abs(np.cos(angle)) + FINGER_FRONT_Y * max(np.sin(angle), 0.0)
    xy = pivot[:2] + LEVER * along - (HANDLE_RADIUS + reach + clearance) * push_dir
    return np.array([xy[0], xy[1], PUSH_HEIGHT])


class FaucetOpenExpert(WaypointExpert):
    """Closed fingers lowered beside the handle, then pushed along its arc to about 95 degrees."""

    def plan(self, state: FaucetOpenState) -> list[Waypoint]:
        pivot = np.asarray(state.handle_pivot, dtype=np.float64)
        start = float(state.handle_angle)
        pre = _push_point(pivot, start, GAP)
        waypoints = [
            Waypoint(np.array([pre[0], pre[1], HOVER_HEIGHT]), CLOSE, tolerance=0.015),
            Waypoint(pre, CLOSE, speed=0.01, tolerance=0.01),
        ]
        for angle in np.arange(start, FINAL_ANGLE + 1e-9, ARC_STEP):
            waypoints.append(Waypoint(_push_point(pivot, angle, -PRESS), CLOSE, speed=0.01, tolerance=0.015))
        return waypoints
