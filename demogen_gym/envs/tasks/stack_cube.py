"""Stack-Cube: pick up the red cube and stack it on the green cube.

The scene is MetaWorld's pick-place (``SawyerPickPlaceEnvV3``) with its puck turned into
a red 4 cm cube (as in Pick-Cube) and a second, green 4 cm cube added with its own free
joint. MetaWorld has no stacking task, so success is our own test on privileged state:
the red cube rests on the green cube's top face, the green cube still stands upright near
where it started, and the gripper has let go of the red cube.
"""

from __future__ import annotations

import mujoco
import numpy as np
from metaworld.envs.sawyer_pick_place_v3 import SawyerPickPlaceEnvV3
from metaworld.sawyer_xyz_env import SawyerXYZEnv
from numpy.typing import NDArray

from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.envs.tasks.pick_cube import CUBE_HALF, make_cube
from demogen_gym.geometry.workspace import ObjectRange, Workspace

__all__ = ["StackCube", "GREEN_BODY", "GREEN_JOINT"]

GREEN_BODY = "green_cube"
GREEN_JOINT = "green_cube_joint"
GREEN_GEOM = "green_cube_geom"
RED_RGBA = (0.85, 0.15, 0.15, 1.0)
GREEN_RGBA = (0.15, 0.7, 0.2, 1.0)

STACK_XY_TOL = 0.02
"""Largest x-y offset (m) of the red cube's centre from the green cube's centre."""
STACK_Z_TOL = 0.01
"""Largest deviation (m) of the red cube's height above the green cube from one cube size."""
GREEN_MOVE_TOL = 0.03
"""Largest x-y distance (m) the green cube may be pushed from its start."""
UPRIGHT_COS = np.cos(np.deg2rad(15.0))
"""A cube counts as upright while its local z axis is within 15 degrees of world z."""
RELEASED_OPENING = 0.7
"""Finger separation (normalised as ``gripper_opening``) above which the cube is let go:
the fingers close to about 0.4 on a 4 cm cube and open to 1.0."""
RESTING_SPEED = 0.05
"""The red cube counts as resting below this linear speed (m/s)."""

_RED_CENTER = (-0.08, 0.60)
_GREEN_CENTER = (0.08, 0.60)
# Two cubes closer than 8 cm are rejected: an open finger (4.7 cm from the grasp centre
# along y) would otherwise land on the green cube while the gripper descends on the red one.
_RADIUS = 0.04


# Free cubes may be turned any way (their yaw is their free joint's qpos). The 8 cm
# rejection above holds in every direction, so a turned hand's open finger misses too.
_CUBE_YAW_LIMIT = (-np.pi, np.pi)


def _ranges(size: float) -> tuple[ObjectRange, ObjectRange]:
    return (
        ObjectRange("red_cube", _RED_CENTER, (size, size), CUBE_HALF, radius=_RADIUS, yaw_limit=_CUBE_YAW_LIMIT),
        ObjectRange("green_cube", _GREEN_CENTER, (size, size), CUBE_HALF, radius=_RADIUS, yaw_limit=_CUBE_YAW_LIMIT),
    )


class StackCube(SawyerTask):
    """Stack the red cube on the green cube.

    Objects: ``red_cube`` (MetaWorld's ``obj`` body) and ``green_cube`` (added); ranges
    15 x 15 cm each (evaluation) and 20 x 20 cm each (generation), centred 16 cm apart
    along x.
    """

    env_id = "DemoGen/StackCube-v0"
    metaworld_env = SawyerPickPlaceEnvV3
    objects = {
        "red_cube": ObjectBodies("obj", ("obj",)),
        "green_cube": ObjectBodies(GREEN_BODY, (GREEN_BODY,)),
    }
    evaluation = Workspace(_ranges(0.15))
    generation = Workspace(_ranges(0.20))
    max_episode_steps = 200

    def __init__(self) -> None:
        super().__init__()
        # Where the green cube started this episode (set by place(); each env has its own task).
        self._green_start: NDArray[np.float64] = np.array([*_GREEN_CENTER, CUBE_HALF])

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        make_cube(spec, "objGeom", RED_RGBA)
        red_body, red_geom = spec.body("obj"), spec.geom("objGeom")
        # Start the green cube clear of the red one: MetaWorld's reset simulates a few
        # steps (moving the hand) before place() puts the cubes where they belong.
        green = spec.worldbody.add_body(
            name=GREEN_BODY,
            pos=[*_GREEN_CENTER, CUBE_HALF],
            mass=red_body.mass,
            # The inertial frame must be given at the cube's centre: left unset it compiled
            # to ``pos`` itself, an off-centre mass that tipped the cube over at once.
            ipos=[0.0, 0.0, 0.0],
            iquat=[1.0, 0.0, 0.0, 0.0],
            inertia=list(red_body.inertia),
            explicitinertial=True,
        )
        green.add_freejoint(name=GREEN_JOINT)
        # Same contact model as MetaWorld's objGeom, so both cubes behave alike.
        green.add_geom(
            name=GREEN_GEOM,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[CUBE_HALF, CUBE_HALF, CUBE_HALF],
            rgba=list(GREEN_RGBA),
            material=red_geom.material,
            friction=list(red_geom.friction),
            solref=list(red_geom.solref),
            solimp=list(red_geom.solimp),
            condim=red_geom.condim,
            contype=red_geom.contype,
            conaffinity=red_geom.conaffinity,
        )

    def rand_vec(self, poses: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
        red = poses["red_cube"][:3]
        # MetaWorld resamples until its goal (unused here) is 15 cm from the object; a
        # goal 20 cm away along x satisfies it at once (the frozen vector would loop).
        goal = red + np.array([0.2 if red[0] < 0 else -0.2, 0.0, 0.2])
        return np.concatenate([red, goal])

    def place(self, mw: SawyerXYZEnv, poses: dict[str, NDArray[np.float64]]) -> None:
        qpos, qvel = mw.data.qpos.copy(), mw.data.qvel.copy()
        for joint, name in (("objjoint", "red_cube"), (GREEN_JOINT, "green_cube")):
            j = mw.model.joint(joint)
            qpos[j.qposadr[0] : j.qposadr[0] + 7] = poses[name]
            qvel[j.dofadr[0] : j.dofadr[0] + 6] = 0.0
        mw.set_state(qpos, qvel)
        self._green_start = np.asarray(poses["green_cube"][:3], dtype=np.float64).copy()

    def is_success(self, mw: SawyerXYZEnv, gripper_command: float) -> bool:
        data = mw.data
        red, green = data.body("obj"), data.body(GREEN_BODY)
        offset = red.xpos - green.xpos
        on_top = np.linalg.norm(offset[:2]) <= STACK_XY_TOL and abs(offset[2] - 2 * CUBE_HALF) <= STACK_Z_TOL
        upright = green.xmat[8] >= UPRIGHT_COS and red.xmat[8] >= UPRIGHT_COS
        in_place = np.linalg.norm(green.xpos[:2] - self._green_start[:2]) <= GREEN_MOVE_TOL
        resting = np.linalg.norm(data.joint("objjoint").qvel[:3]) <= RESTING_SPEED
        return bool(on_top and upright and in_place and resting and self._released(mw, gripper_command))

    @staticmethod
    def _released(mw: SawyerXYZEnv, gripper_command: float) -> bool:
        """Whether the gripper is commanded open, its fingers are apart and neither touches the red cube."""
        data = mw.data
        opening = np.linalg.norm(data.body("rightclaw").xpos - data.body("leftclaw").xpos) / 0.1
        if gripper_command > 0 or opening < RELEASED_OPENING:
            return False
        red_geom = mw.model.geom("objGeom").id
        fingers = {mw.model.body(b).id for b in ("rightclaw", "rightpad", "leftclaw", "leftpad")}
        for c in data.contact[: data.ncon]:
            pair = (int(c.geom1), int(c.geom2))
            if red_geom in pair:
                other = pair[1] if pair[0] == red_geom else pair[0]
                if int(mw.model.geom_bodyid[other]) in fingers:
                    return False
        return True
