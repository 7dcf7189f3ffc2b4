"""Scripted expert for DemoGen/BimanualBasket-v0: right arm carries the basket, left arm fills it.

Each arm follows its own waypoints with the single-arm :class:`~demogen_gym.experts.base.WaypointExpert`
logic (bounded speed, reach tolerance, holds), reading its own EE from the two-arm
privileged state. The arms work at the same time: the right arm grasps the basket's wall
nearest to it and carries it to the goal while the left arm picks the item and waits with
it beside the goal; once the basket is released and the right hand is clear, the left arm
brings the item over the basket (wherever it came to rest) and drops it in.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.bimanual_env import ARMS, BASKET_SIZE, GOAL_XY, ITEM_HALF, WALL, BimanualState
from demogen_gym.experts.base import CLOSE, OPEN, ScriptedExpert, Waypoint, WaypointExpert

__all__ = ["BimanualBasketExpert"]

_ARM_STATE = {
    "left": (keys.STATE_LEFT_EE_POSE, keys.STATE_LEFT_GRIPPER_OPENING),
    "right": (keys.STATE_RIGHT_EE_POSE, keys.STATE_RIGHT_GRIPPER_OPENING),
}
_UP = np.array([0.0, 0.0, 0.10])
_CARRY_LIFT = np.array([0.0, 0.0, 0.02])
"""How high (m) the basket is lifted off the table while carried (it is not dragged)."""
_GRIP_DEPTH = 0.02
"""How far (m) below the basket's rim the fingers close on its wall."""
_DROP_CLEARANCE = 0.03
"""Height (m) of the item's bottom above the basket's rim when it is let go."""
_WAIT_OFFSET = np.array([0.0, 0.21, 0.0])
"""Where the left arm waits with the item while the basket arrives: beside the goal, on its side.

The hands are about 20 cm long along the fingers' closing axis (world y): closer, the
rising right hand would meet the waiting left one."""


class _Arm(WaypointExpert):
    """One arm of the bimanual expert: the waypoint follower on that arm's EE."""

    def __init__(self, env: gym.Env, arm: str) -> None:
        super().__init__(env)
        self.arm = arm
        self.steps: list[Waypoint] = []

    def plan(self, state: BimanualState) -> list[Waypoint]:
        return self.steps

    def state(self) -> BimanualState:
        # The single-arm follower reads ee_pose / gripper_opening: here this arm's.
        full = self.env.privileged_state()
        pose_key, grip_key = _ARM_STATE[self.arm]
        return replace(full, ee_pose=full[pose_key], gripper_opening=full[grip_key])


class BimanualBasketExpert(ScriptedExpert):
    """Both arms at once; the left arm's placement waits for the basket to be released."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._arms = {arm: _Arm(env, arm) for arm in ARMS}
        self._placing = False

    def reset(self) -> None:
        for a in self._arms.values():
            a.reset()
            a.steps = []
        self._placing = False

    def __call__(self, obs: Any) -> NDArray[np.float32]:
        left, right = self._arms["left"], self._arms["right"]
        if not right.steps:
            state = self.state()
            right.steps = self._basket_plan(state)
            left.steps = self._pick_plan(state)
        if not self._placing and right.done and left.done:
            # The follower keeps its index past the end: appending resumes it at the new waypoints.
            left.steps.extend(self._place_plan())
            self._placing = True
        return np.concatenate([left(obs), right(obs)])

    @staticmethod
    def _basket_plan(state: BimanualState) -> list[Waypoint]:
        basket = state.object_poses["basket"][:3]
        # The middle of the wall facing the right arm (-y), fingers straddling it (they close along y).
        wall = np.array([0.0, -(BASKET_SIZE[1] - WALL) / 2, BASKET_SIZE[2] / 2 - _GRIP_DEPTH])
        grasp = basket + wall
        goal = np.array([*GOAL_XY, basket[2]]) + wall
        return [
            Waypoint(grasp + _UP, OPEN, speed=0.02, tolerance=0.01),
            Waypoint(grasp, OPEN, speed=0.01, tolerance=0.005),
            Waypoint(grasp, CLOSE, hold=8, tolerance=0.01),
            Waypoint(grasp + _CARRY_LIFT, CLOSE, speed=0.01, tolerance=0.01),
            Waypoint(goal + _CARRY_LIFT, CLOSE, speed=0.012, tolerance=0.01),
            Waypoint(goal, CLOSE, speed=0.01, tolerance=0.005),
            Waypoint(goal, OPEN, hold=8, tolerance=0.01),
            Waypoint(goal + _UP, OPEN, speed=0.015, tolerance=0.02),
            # Out of the left hand's way (it comes over the basket's centre): to the right arm's side.
            Waypoint(goal + _UP + np.array([-0.05, -0.20, 0.0]), OPEN, speed=0.02, tolerance=0.03),
        ]

    @staticmethod
    def _pick_plan(state: BimanualState) -> list[Waypoint]:
        item = state.object_poses["item"][:3]
        carry_z = item[2] - ITEM_HALF + BASKET_SIZE[2] + _DROP_CLEARANCE + ITEM_HALF + 0.05
        wait = np.array([*GOAL_XY, carry_z]) + _WAIT_OFFSET
        return [
            Waypoint(item + _UP, OPEN, speed=0.02, tolerance=0.01),
            Waypoint(item, OPEN, speed=0.01, tolerance=0.005),
            Waypoint(item, CLOSE, hold=6, tolerance=0.01),
            Waypoint(np.array([*item[:2], carry_z]), CLOSE, speed=0.012, tolerance=0.01),
            Waypoint(wait, CLOSE, tolerance=0.02),
        ]

    @staticmethod
    def _place_plan() -> list[Waypoint]:
        def over(height: float) -> Any:
            def position(state: BimanualState) -> NDArray[np.float64]:
                b = state.object_poses["basket"][:3]
                return np.array([b[0], b[1], b[2] + height])

            return position

        # Item bottom _DROP_CLEARANCE above the rim: the grip site is at the item's centre.
        drop = BASKET_SIZE[2] / 2 + _DROP_CLEARANCE + ITEM_HALF
        return [
            Waypoint(over(drop + 0.05), CLOSE, speed=0.02, tolerance=0.015),
            Waypoint(over(drop), CLOSE, speed=0.01, tolerance=0.008),
            Waypoint(over(drop), OPEN, hold=8, tolerance=0.02),
            Waypoint(over(drop + 0.08), OPEN, speed=0.015, tolerance=0.02),
        ]
