"""Faucet-Open: turn a faucet's handle a quarter turn open (MetaWorld's faucet-open-v3).

MetaWorld's faucet: a base with a horizontal handle that points at the robot and turns
about the vertical axis; opening swings it anticlockwise (seen from above) until it
points along +x. The one object, ``faucet``, is the whole faucet; its pose is the base's
body frame on the table, placed anywhere in its x-y range. Success is MetaWorld's: a point
near the handle's end is within 7 cm of its open position, i.e. the handle is turned by
about 80 degrees or more (its stop is at 90).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from metaworld.envs.sawyer_faucet_open_v3 import SawyerFaucetOpenEnvV3
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.envs.tasks.turning import turn_fixed_body
from demogen_gym.geometry.workspace import ObjectRange, Workspace

HANDLE_RADIUS = 0.017
"""Radius of the handle's capsule (m)."""

# The closed handle reaches 19 cm towards the robot: at y >= 0.44 it clears the table's
# near retaining wall (y = 0.22), and at y <= 0.84 the arm still tracks the push well.
_CENTER = (0.0, 0.64)
FAUCET_YAW_LIMIT = (-np.pi / 6, np.pi / 6)
"""How far the faucet may be turned: its closed handle points at the robot; turned 30 degrees
either way it still points into the arm's side of the table and is pushed from in front."""
_SUCCESS_POINT_OFFSET = np.array([-0.04, 0.0, 0.03])
"""MetaWorld's success point: this world-frame offset from the handle's end site."""


@dataclass(frozen=True, eq=False)
class FaucetOpenState(PrivilegedState):
    """FaucetOpen's privileged state: the handle's hinge and angle.

    Attributes:
        handle_pivot: world position of the handle's hinge.
        handle_angle: the handle's joint angle (rad).
    """

    handle_pivot: NDArray[np.float64]
    handle_angle: float


class FaucetOpen(SawyerTask):
    """Open the faucet. One object: ``faucet``; ranges 30 x 30 cm (eval), 40 x 40 cm (gen)."""

    env_id = "DemoGen/FaucetOpen-v0"
    state_type = FaucetOpenState
    metaworld_env = SawyerFaucetOpenEnvV3
    objects = {"faucet": ObjectBodies("faucetBase", ("faucetBase",))}
    evaluation = Workspace(
        (ObjectRange("faucet", _CENTER, (0.30, 0.30), 0.0, radius=0.05, yaw_limit=FAUCET_YAW_LIMIT),)
    )
    generation = Workspace(
        (ObjectRange("faucet", _CENTER, (0.40, 0.40), 0.0, radius=0.05, yaw_limit=FAUCET_YAW_LIMIT),)
    )
    # Start well above the faucet (its top is at z = 0.145) and in front of it.
    hand_init = (0.0, 0.45, 0.4)
    # With the faucet at y = 0.44 the EE starts the push at y = 0.36.
    reach_low = (-0.5, 0.30, 0.0)
    max_episode_steps = 160
    # Measured to the faucet's nearest first-frame point: the EE comes within 10 cm on the
    # vertical descent above the pre-contact pose, so the skill starts there (a centre
    # threshold could not separate the approach from the push: the handle is 8 cm from it).
    parse_distance = 0.10
    parse_metric = "nearest"

    def rand_vec(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(poses["faucet"][:3], dtype=np.float64)

    def place(self, mw: Any, poses: dict[str, np.ndarray]) -> None:
        R = turn_fixed_body(mw, "faucetBase", poses["faucet"][3:], (1.0, 0.0, 0.0, 0.0))
        # MetaWorld's open target is the handle's open end at yaw 0 (plus the success point's
        # world-frame offset): the end turns with the faucet, the offset does not.
        base = np.asarray(poses["faucet"][:3], dtype=np.float64)
        w = _SUCCESS_POINT_OFFSET
        mw._target_pos = base + R @ (mw._target_pos - base - w) + w

    def privileged_state(self, mw: Any) -> dict[str, Any]:
        """The handle's pivot (``handle_pivot``) and its angle (``handle_angle``, rad, 0 = closed)."""
        return {
            keys.STATE_HANDLE_PIVOT: mw.data.body("faucet_link2").xpos.copy(),
            keys.STATE_HANDLE_ANGLE: float(mw.data.joint("knob_Joint_1").qpos[0]),
        }
