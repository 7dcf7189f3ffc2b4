"""Box-Lid: pick the lid up by its handle and put it onto the box (MetaWorld's box-close-v3).

The scene is MetaWorld's ``box-close-v3``: a 20 x 20 cm open wooden box fixed to the
table and a 23 x 23 cm lid (a free body) with a bar handle on top. The robot grasps the
handle from above, lifts the lid clear of the 6 cm box walls, carries it over the box and
lowers it onto it. The two objects slide along y side by side — lid at x < 0, box at
x > 0 — far enough apart in x that they can never overlap. Success is
MetaWorld's test (the lid's ``top_link`` frame within 8 cm of a point 13.3 cm above the box
origin) and, since that test alone already holds while the lid is still carried beside or
above the box, the lid lying on the box.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from metaworld.envs.sawyer_box_close_v3 import SawyerBoxCloseEnvV3
from numpy.typing import NDArray

from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.geometry.workspace import ObjectRange, Workspace

__all__ = ["BoxLid", "BoxLidEnvV3"]

LID_QUAT = (np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5))
"""The lid's orientation in MetaWorld's scene: 90 degrees about z, handle bar along world x."""
LID_REST_Z = 0.016
"""Height of the lid's ``top_link`` frame when the lid lies on the table (rim bottom at z = 0)."""
LID_TOP_OFFSET = 0.075
"""Height of ``top_link`` above the lid's free-joint body ``boxbodytop``."""
HANDLE_HEIGHT = 0.082
"""Height of the handle bar's axis above ``top_link``."""
BOX_WALL_HEIGHT = 0.06
"""Height of the box walls' top edge above the box origin."""
LID_ON_BOX_Z = BOX_WALL_HEIGHT + LID_REST_Z
"""Height of ``top_link`` above the box origin once the lid lies on the box.

The lid's visual mesh collides as its convex hull, a slab as deep as the rims, so the lid
rests on top of the walls rather than with its rims around them, as it does in MetaWorld.
"""
BOX_REST_Z = 0.0
"""The box origin lies on the table top."""
TARGET_HEIGHT = 0.133
"""MetaWorld's success target: this far above the box origin."""
PLACED_TOLERANCE = 0.005
"""The lid counts as placed once it is within this of lying on the box."""
LID_HALF, BOX_HALF = 0.115, 0.10
"""Half widths of the lid and the box (both square in x-y).

Neither object can be turned here (their yaw ranges and limits stay at 0): side by side at
least 22.5 cm apart in x, a lid turned by 5 degrees or a box by 6 already brings a corner
(half diagonals 16.3 and 14.1 cm) within reach of the other's edge."""


class BoxLidEnvV3(SawyerBoxCloseEnvV3):
    """MetaWorld's box-close env with a reset that places the box and lid exactly.

    MetaWorld's ``reset_model`` resamples its reset vector while lid and box are closer
    than 25 cm (an endless loop with a frozen vector, and the generation range has closer
    pairs), reads the box height back from the previous state, and drops the lid from 8 cm
    above the table. This reset reads the reset vector ``[lid top_link x, y, z, box x, y,
    target z]`` once and puts both objects at rest where it says, before the hand is
    moved, so that a reset is a pure function of the vector.
    """

    def reset_model(self) -> NDArray[np.float64]:
        vec = np.asarray(self._get_state_rand_vec(), dtype=np.float64)
        lid, box_xy, target_z = vec[:3], vec[3:5], vec[5]
        # The box is a fixed body: move it in the model before anything is simulated.
        self.model.body("boxbody").pos = np.array([box_xy[0], box_xy[1], BOX_REST_Z])
        self._put_lid(lid)
        self._reset_hand()
        self._put_lid(lid)  # undo any settling during the hand's reset steps
        self.obj_init_pos = lid.copy()
        self._target_pos = np.array([box_xy[0], box_xy[1], target_z])
        self.model.site("goal").pos = self._target_pos
        # What MetaWorld's v1 reward reads; kept consistent with the placement.
        self.objHeight = self.data.geom("BoxHandleGeom").xpos[2]
        self.heightTarget = self.objHeight + self.liftThresh
        self.maxPlacingDist = (
            np.linalg.norm(np.array([lid[0], lid[1], self.heightTarget]) - self._target_pos) + self.heightTarget
        )
        self.pickCompleted = False
        return self._get_obs()

    def _put_lid(self, top_link_pos: NDArray[np.float64]) -> None:
        """Put the lid at rest with its ``top_link`` frame at ``top_link_pos``, nominal orientation."""
        qpos, qvel = self.data.qpos.copy(), self.data.qvel.copy()
        qpos[9:12] = top_link_pos - np.array([0.0, 0.0, LID_TOP_OFFSET])
        qpos[12:16] = LID_QUAT
        qvel[9:15] = 0.0
        self.set_state(qpos, qvel)


class BoxLid(SawyerTask):
    """Put the lid onto the box. Objects: ``box``, ``lid``.

    Ranges per object (x by y): 2.5 x 30 cm (evaluation), 7.5 x 40 cm (generation), lid
    centred at x = -0.15 and box at x = +0.15, both at y = 0.60 (the Sawyer's top-down reach
    ends near y = 0.8). Even in the generation range the two are at least 22.5 cm apart in
    x, more than the 21.5 cm their half widths need, so they never overlap; the radii (the
    half widths) never reject a sample.

    The hand starts 10 cm higher than MetaWorld's, so that the EE starts farther than
    :attr:`parse_distance` from both objects. With the expert's motion, the EE is within
    :attr:`parse_distance` of the lid's first-frame cloud centre (which lies near the lid's
    plate, 8 cm below the handle bar) only from the last 9 cm of the descent onto the handle
    to the first 9 cm of the lift, and within it of the box's only while the lid is lowered
    the last 3.5 cm onto the box (and let go, when episodes do not end at success).
    """

    env_id = "DemoGen/BoxLid-v0"
    metaworld_env = BoxLidEnvV3
    objects = {
        "box": ObjectBodies("boxbody", ("boxbody",)),
        "lid": ObjectBodies("top_link", ("boxbodytop",)),
    }
    evaluation = Workspace(
        (
            ObjectRange("box", (0.15, 0.60), (0.025, 0.30), BOX_REST_Z, radius=BOX_HALF),
            ObjectRange("lid", (-0.15, 0.60), (0.025, 0.30), LID_REST_Z, nominal_quat=LID_QUAT, radius=LID_HALF),
        )
    )
    generation = Workspace(
        (
            ObjectRange("box", (0.15, 0.60), (0.075, 0.40), BOX_REST_Z, radius=BOX_HALF),
            ObjectRange("lid", (-0.15, 0.60), (0.075, 0.40), LID_REST_Z, nominal_quat=LID_QUAT, radius=LID_HALF),
        )
    )
    hand_init = (0.0, 0.6, 0.3)
    max_episode_steps = 200
    parse_distance = 0.15

    def rand_vec(self, poses: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        return np.concatenate([poses["lid"][:3], poses["box"][:2], [TARGET_HEIGHT]])

    def place(self, mw: Any, poses: dict[str, NDArray[np.float64]]) -> None:
        # The reset vector has no orientations; write the lid's requested one exactly.
        qpos, qvel = mw.data.qpos.copy(), mw.data.qvel.copy()
        qpos[9:12] = poses["lid"][:3] - np.array([0.0, 0.0, LID_TOP_OFFSET])
        qpos[12:16] = poses["lid"][3:]
        qvel[9:15] = 0.0
        mw.set_state(qpos, qvel)

    def is_success(self, mw: Any, gripper_command: float) -> bool:
        # MetaWorld's test alone already holds while the lid is carried 5 cm beside the box
        # or 11 cm above it; also require the lid to be down on the box.
        lid_z = mw.data.body("top_link").xpos[2]
        down = lid_z <= mw.model.body("boxbody").pos[2] + LID_ON_BOX_Z + PLACED_TOLERANCE
        return bool(down and super().is_success(mw, gripper_command))
