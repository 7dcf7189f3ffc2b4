"""Button-Small: press a small button down from above (MetaWorld's button-press-topdown).

MetaWorld's top-down button box, with the button made 4x smaller: the pressable button's
footprint area is a quarter of MetaWorld's (its radius halved in x and y), while its
height and travel are kept. The rod and the housing's metal ring around it shrink with
it so that the button still looks like one part. The task's one object, ``button``, is
the whole box (the body MetaWorld moves); it is placed anywhere in its x-y range.
Success is MetaWorld's: the button's top comes within 2.4 cm of the box's ``hole`` site,
i.e. the button is pressed by about 7 cm, its whole 6 cm travel plus the give of its soft
stop. The shrink moves neither those sites nor the travel, so the test still means "fully
pressed".
"""

from __future__ import annotations

import mujoco
import numpy as np
from metaworld.envs.sawyer_button_press_topdown_v3 import SawyerButtonPressTopdownEnvV3

from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.envs.tasks.turning import turn_fixed_body
from demogen_gym.geometry.workspace import ObjectRange, Workspace

BUTTON_SCALE = 0.5
"""Factor on the button's radius (x and y); its footprint area shrinks by its square, 4x."""
BOX_Z = 0.115
"""Resting height of the box body frame (MetaWorld's)."""
BUTTON_TOP = 0.193
"""Height of the button's top face above the box frame when released (MetaWorld's offset)."""

# The housing is 24 cm square: at y >= 0.34 it clears the table's near retaining wall
# (y = 0.22), and at y <= 0.82 the arm still reaches over the button's top (z = 0.31).
_CENTER = (0.0, 0.58)
BOX_QUAT = (np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0)
"""Orientation of the box body in MetaWorld's scene (-90 degrees about x): its pose's nominal."""
BUTTON_YAW_LIMIT = (-np.pi / 4, np.pi / 4)
"""How far the box may be turned: the button sits on the box's vertical axis, so a turn moves
only the housing, whose 24 cm square repeats every 90 degrees; past +-45 degrees it only
repeats what a smaller turn shows."""


class ButtonSmall(SawyerTask):
    """Press the small button. One object: ``button``; 40 x 40 cm (eval), 48 x 48 cm (gen)."""

    env_id = "DemoGen/ButtonSmall-v0"
    metaworld_env = SawyerButtonPressTopdownEnvV3
    objects = {"button": ObjectBodies("box", ("box",))}
    evaluation = Workspace(
        (ObjectRange("button", _CENTER, (0.40, 0.40), BOX_Z, BOX_QUAT, radius=0.12, yaw_limit=BUTTON_YAW_LIMIT),)
    )
    generation = Workspace(
        (ObjectRange("button", _CENTER, (0.48, 0.48), BOX_Z, BOX_QUAT, radius=0.12, yaw_limit=BUTTON_YAW_LIMIT),)
    )
    # Start above the button's top (z = 0.31), wherever the box is.
    hand_init = (0.0, 0.5, 0.4)
    # The box comes as close as y = 0.34 to the robot.
    reach_low = (-0.5, 0.30, 0.0)
    max_episode_steps = 120
    # The box's cloud centre lies 15-18 cm from the button's top: the EE, coming straight
    # down, is within this distance from at most 5 steps before its first touch on.
    parse_distance = 0.18

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        # The button's meshes and cylinders are modelled with their axis along the box's
        # local y, which the box's -90 degree roll turns into world z: the meshes' own x
        # and y axes (and the cylinders' radii) are world x and y.
        s = BUTTON_SCALE
        for name in ("stopbutton", "stopbuttonrod", "stopbuttonrim"):
            spec.mesh(name).scale = [s, s, 1.0]
        for geom in spec.body("button").geoms:
            if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
                geom.size = [geom.size[0] * s, geom.size[1], geom.size[2]]

    def rand_vec(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(poses["button"][:3], dtype=np.float64)

    def place(self, mw, poses) -> None:
        # MetaWorld's success compares heights only: the turn needs no correction.
        turn_fixed_body(mw, "box", poses["button"][3:], BOX_QUAT)
