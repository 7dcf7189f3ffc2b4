"""Handle-Press: press a toaster's lever handle down (MetaWorld's handle-press-v3).

MetaWorld's toaster-like box with a lever that sticks out towards the robot and slides
10 cm down; the task is to press the lever down from above. The one object, ``toaster``,
is the whole box with its lever; its pose is the box's body frame on the table, placed
anywhere in its x-y range. Success is MetaWorld's: the grip's top is within 2 cm of the
fully pressed height, i.e. the lever is pressed down by about 8 of its 10 cm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from metaworld.envs.sawyer_handle_press_v3 import SawyerHandlePressEnvV3
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.envs.tasks.turning import turn_fixed_body
from demogen_gym.geometry.workspace import ObjectRange, Workspace

HANDLE_TRAVEL = 0.1
"""How far the lever slides down (m)."""

# From its grip (23.8 cm in front of the box frame) to its back (11 cm behind it) the
# toaster is 35 cm deep: y in [0.465, 0.865] keeps it between the table's retaining walls
# (y = 0.22 and 0.98) for the whole 40 cm generation range.
_CENTER = (0.0, 0.665)
TOASTER_YAW_LIMIT = (-np.pi / 6, np.pi / 6)
"""How far the toaster may be turned: its lever sticks out 24 cm in front; turned 30 degrees the
grip moves 12 cm sideways and stays over the table in front of the box, pressed from above."""


@dataclass(frozen=True, eq=False)
class HandlePressState(PrivilegedState):
    """HandlePress's privileged state: the lever's grip and how far it is pressed.

    Attributes:
        grip_top: world position of the top of the lever's grip.
        handle_pressed: how far the lever is pressed down (m).
    """

    grip_top: NDArray[np.float64]
    handle_pressed: float


class HandlePress(SawyerTask):
    """Press the handle down. One object: ``toaster``; 20 x 30 cm (eval), 25 x 40 cm (gen)."""

    env_id = "DemoGen/HandlePress-v0"
    state_type = HandlePressState
    metaworld_env = SawyerHandlePressEnvV3
    objects = {"toaster": ObjectBodies("box", ("box",))}
    evaluation = Workspace(
        (ObjectRange("toaster", _CENTER, (0.20, 0.30), 0.0, radius=0.12, yaw_limit=TOASTER_YAW_LIMIT),)
    )
    generation = Workspace(
        (ObjectRange("toaster", _CENTER, (0.25, 0.40), 0.0, radius=0.12, yaw_limit=TOASTER_YAW_LIMIT),)
    )
    # Start high above the toaster (its top is at z = 0.22, the grip's at 0.17).
    hand_init = (0.0, 0.4, 0.45)
    # The lever is pressed as close as y = 0.29 to the robot.
    reach_low = (-0.5, 0.25, 0.0)
    max_episode_steps = 120
    # The toaster's cloud is centred ~20 cm behind the lever and about level with it, so the
    # EE's distance to it barely changes between the last approach and the press (0.18-0.22
    # while pressing): this keeps the whole press inside, and with it up to 17 steps of the
    # approach before the touch.
    parse_distance = 0.22

    def rand_vec(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(poses["toaster"][:3], dtype=np.float64)

    def place(self, mw: Any, poses: dict[str, np.ndarray]) -> None:
        # MetaWorld's success compares the grip's height with the pressed one: no correction.
        turn_fixed_body(mw, "box", poses["toaster"][3:], (1.0, 0.0, 0.0, 0.0))

    def privileged_state(self, mw: Any) -> dict[str, Any]:
        """The top of the lever's grip (``grip_top``) and how far it is pressed (``handle_pressed``, m)."""
        return {
            keys.STATE_GRIP_TOP: mw.data.site("handleStart").xpos.copy(),
            keys.STATE_HANDLE_PRESSED: float(-mw.data.qpos[9]),  # the lever's slide joint, as MetaWorld indexes it
        }
