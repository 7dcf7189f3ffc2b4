"""Assembly: grasp the ring by its handle and put it over the peg (MetaWorld's assembly-v3).

The scene is MetaWorld's ``assembly-v3``: a 10 cm tall, 2 cm radius peg fixed to the table
and a round nut (the "ring", 5.8 cm inner diameter, a free body) with a straight handle
sticking out 13 cm along +x. The robot grasps the handle from above, lifts the ring clear
of the peg, carries it over the peg and lowers it down around it. The peg stands at
x < 0 and the ring at x > 0 with its handle pointing away from the peg; both slide along
y, far enough apart in x that they can never overlap. Success is MetaWorld's
test: the ring's centre within 2 cm of the peg's axis and below the peg's top.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from metaworld.envs.sawyer_assembly_peg_v3 import SawyerNutAssemblyEnvV3
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.geometry.workspace import ObjectRange, Workspace

__all__ = ["Assembly"]

RING_QUAT = (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))
"""The ring's orientation in MetaWorld's scene: 90 degrees about z, handle along world +x."""
RING_REST_Z = 0.019
"""Height of the ring's frame (its centre) when it lies on the table."""
PEG_REST_Z = 0.05
"""Height of the peg's frame (the centre of its 10 cm cylinder)."""
PEG_TOP_Z = 0.10
"""MetaWorld's success target: the peg's top; the ring's centre must go below it."""
RING_RADIUS, PEG_RADIUS = 0.07, 0.02
"""Footprint radii: the ring's outer edge (its handle points away from the peg) and the peg's."""
RING_YAW_LIMIT = (-np.pi / 6, np.pi / 6)
"""How far the ring may be turned (it is a free body): its 13 cm handle then still points away
from the peg, its end swung at most 6.5 cm sideways. The round peg has no yaw to speak of (a
turn changes nothing), so its range stays at 0."""


@dataclass(frozen=True, eq=False)
class AssemblyState(PrivilegedState):
    """Assembly's privileged state: the ring's handle and the peg's top.

    Attributes:
        ring_handle: world position of the ring's handle.
        peg_top: MetaWorld's success target on top of the peg.
    """

    ring_handle: NDArray[np.float64]
    peg_top: NDArray[np.float64]


class Assembly(SawyerTask):
    """Put the ring over the peg. Objects: ``peg``, ``ring``.

    Ranges per object (x by y): 10 x 30 cm (evaluation), 15 x 40 cm (generation), peg
    centred at x = -0.31 and ring at x = +0.05, both at y = 0.60 (the Sawyer's top-down
    reach ends near y = 0.8). Even in the generation range their centres are at least 21 cm
    apart in x: more than the 9 cm the ring's and the peg's radii need (so the radii never
    reject a sample), more than the 10 cm under which MetaWorld's reset would resample its
    reset vector forever, and enough that the hand, which holds the ring 13 cm from its
    centre, lowers it onto the peg away from where the ring started.

    The hand starts 10 cm higher than MetaWorld's, so that the EE starts farther than
    :attr:`parse_distance` from both objects. With the expert's motion, the EE is within
    :attr:`parse_distance` of the ring's first-frame cloud centre (between the ring and its
    handle, 8 cm from the grasp point) only from the last 14 cm of the descent onto the
    handle to the first 13 cm of the lift, and within it of the peg's only while the ring is
    lowered from 5 cm above the peg's top down around it (and let go, when episodes do not
    end at success).
    """

    env_id = "DemoGen/Assembly-v0"
    state_type = AssemblyState
    metaworld_env = SawyerNutAssemblyEnvV3
    objects = {
        "peg": ObjectBodies("peg", ("peg",)),
        "ring": ObjectBodies("RoundNut", ("RoundNut",)),
    }
    evaluation = Workspace(
        (
            ObjectRange("peg", (-0.31, 0.60), (0.10, 0.30), PEG_REST_Z, radius=PEG_RADIUS),
            ObjectRange(
                "ring",
                (0.05, 0.60),
                (0.10, 0.30),
                RING_REST_Z,
                nominal_quat=RING_QUAT,
                radius=RING_RADIUS,
                yaw_limit=RING_YAW_LIMIT,
            ),
        )
    )
    generation = Workspace(
        (
            ObjectRange("peg", (-0.31, 0.60), (0.15, 0.40), PEG_REST_Z, radius=PEG_RADIUS),
            ObjectRange(
                "ring",
                (0.05, 0.60),
                (0.15, 0.40),
                RING_REST_Z,
                nominal_quat=RING_QUAT,
                radius=RING_RADIUS,
                yaw_limit=RING_YAW_LIMIT,
            ),
        )
    )
    hand_init = (0.0, 0.6, 0.3)
    max_episode_steps = 250
    parse_distance = 0.15

    def rand_vec(self, poses: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        # MetaWorld's vector: the ring's position, then the peg's top (its success target).
        return np.concatenate([poses["ring"][:3], poses["peg"][:2], [PEG_TOP_Z]])

    def place(self, mw: Any, poses: dict[str, NDArray[np.float64]]) -> None:
        # MetaWorld sets only the ring's position; write its orientation too, at rest.
        qpos, qvel = mw.data.qpos.copy(), mw.data.qvel.copy()
        qpos[9:16] = poses["ring"]
        qvel[9:15] = 0.0
        mw.set_state(qpos, qvel)

    def privileged_state(self, mw: Any) -> dict[str, Any]:
        return {
            keys.STATE_RING_HANDLE: mw.data.site("RoundNut-8").xpos.copy(),
            # MetaWorld's success target; its "pegTop" site is misplaced (a world position
            # written as a position relative to the peg), so it is not read here.
            keys.STATE_PEG_TOP: np.asarray(mw._target_pos, dtype=np.float64).copy(),
        }
