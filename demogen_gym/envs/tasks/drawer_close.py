"""Drawer-Close: push an open drawer shut (MetaWorld's drawer-close-v3).

MetaWorld's nightstand with its drawer pulled 15 cm out towards the robot; the task is to
push it back in. The one object, ``drawer``, is the whole nightstand (case and sliding
drawer); its pose is the case's body frame on the table, placed anywhere in its x-y
range. Success is MetaWorld's: the drawer is open by at most about 3 cm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from metaworld.envs.sawyer_drawer_close_v3 import SawyerDrawerCloseEnvV3
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.envs.tasks.turning import turn_fixed_body
from demogen_gym.geometry.workspace import ObjectRange, Workspace

HANDLE_OFFSET = np.array([0.0, -0.15, 0.0])
"""Centre of the handle's bar in the sliding drawer's body frame (MetaWorld's model)."""
HANDLE_RADIUS = 0.009
"""Radius of the handle's bar (m)."""

# The case is 20 cm deep: at y <= 0.86 + 0.1 its back clears the table's far retaining
# wall (y = 0.98), and at y >= 0.66 the open drawer's handle stays reachable in front.
_CENTER = (0.0, 0.76)
DRAWER_YAW_LIMIT = (-np.pi / 6, np.pi / 6)
"""How far the nightstand may be turned: the drawer opens along its own axis, and beyond 30
degrees the open drawer's handle swings out past 8 cm sideways, where the top-down hand
pushing it along that axis starts to meet the drawer's side wall."""


@dataclass(frozen=True, eq=False)
class DrawerCloseState(PrivilegedState):
    """DrawerClose's privileged state: the handle and how far the drawer is open.

    Attributes:
        handle_pos: world position of the handle bar's centre.
        drawer_opening: how far the drawer is pulled out (m; 0 is shut).
    """

    handle_pos: NDArray[np.float64]
    drawer_opening: float


class DrawerClose(SawyerTask):
    """Close the drawer. One object: ``drawer``; ranges 15 x 15 cm (eval), 20 x 20 cm (gen)."""

    env_id = "DemoGen/DrawerClose-v0"
    state_type = DrawerCloseState
    metaworld_env = SawyerDrawerCloseEnvV3
    objects = {"drawer": ObjectBodies("drawer", ("drawer",))}
    evaluation = Workspace(
        (ObjectRange("drawer", _CENTER, (0.15, 0.15), 0.0, radius=0.12, yaw_limit=DRAWER_YAW_LIMIT),)
    )
    generation = Workspace(
        (ObjectRange("drawer", _CENTER, (0.20, 0.20), 0.0, radius=0.12, yaw_limit=DRAWER_YAW_LIMIT),)
    )
    # The hand starts above the open drawer's walls (their top is at z = 0.15) and in front
    # of it, farther from the nightstand than the handle is, so that the parse below finds
    # no contact before the push.
    hand_init = (0.0, 0.3, 0.3)
    # The open drawer's handle comes as close as y = 0.34 to the robot; the EE waits 5 cm
    # nearer still before the push.
    reach_low = (-0.5, 0.25, 0.0)
    max_episode_steps = 120
    # The nightstand's cloud (mostly its back and top, which face the camera) is centred
    # 30-32 cm from where the EE meets the open drawer's handle; moving in along +y, the EE
    # is within this distance from at most 5 steps before that touch on.
    parse_distance = 0.33

    def rand_vec(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(poses["drawer"][:3], dtype=np.float64)

    def place(self, mw: Any, poses: dict[str, np.ndarray]) -> None:
        # MetaWorld's success compares the drawer's centre, offset in the world frame, with
        # its closed position offset alike: the offsets cancel, and the turn needs no correction.
        turn_fixed_body(mw, "drawer", poses["drawer"][3:], (1.0, 0.0, 0.0, 0.0))

    def privileged_state(self, mw: Any) -> dict[str, Any]:
        """The handle bar's centre (``handle_pos``) and the drawer's opening (``drawer_opening``, m)."""
        body = mw.data.body("drawer_link")
        handle = body.xpos + body.xmat.reshape(3, 3) @ HANDLE_OFFSET
        return {
            keys.STATE_HANDLE_POS: handle.copy(),
            keys.STATE_DRAWER_OPENING: float(-mw.data.joint("goal_slidey").qpos[0]),
        }
