"""Pick-Cube: grasp a 4 cm cube and lift it (MetaWorld's pick-place scene, cube for puck)."""

from __future__ import annotations

import mujoco
import numpy as np
from metaworld.envs.sawyer_pick_place_v3 import SawyerPickPlaceEnvV3

from demogen_gym.envs.task import ObjectBodies, SawyerTask
from demogen_gym.geometry.workspace import ObjectRange, Workspace

CUBE_HALF = 0.02
LIFT_HEIGHT = 0.05
"""The cube counts as picked once its centre is this far above its resting height."""
CUBE_YAW_LIMIT = (-np.pi, np.pi)
"""A free cube on an open table can be turned any way (its yaw is the qpos of its free joint)."""


def make_cube(spec: mujoco.MjSpec, geom_name: str, rgba: tuple[float, float, float, float]) -> None:
    """Turn MetaWorld's puck geom into a cube of half-size :data:`CUBE_HALF`."""
    geom = spec.geom(geom_name)
    geom.type = mujoco.mjtGeom.mjGEOM_BOX
    geom.size = [CUBE_HALF, CUBE_HALF, CUBE_HALF]
    geom.rgba = list(rgba)


class PickCube(SawyerTask):
    """Pick up the cube. One object: ``cube``; ranges 40 x 40 cm (eval), 48 x 48 cm (gen), centred at (0, 0.54)."""

    env_id = "DemoGen/PickCube-v0"
    metaworld_env = SawyerPickPlaceEnvV3
    objects = {"cube": ObjectBodies("obj", ("obj",))}
    # Centred at y = 0.54, not further out: with the wrist pointing down the Sawyer's
    # fingertips reach the table only to ~0.80 m from its base, and converge ever slower
    # towards that edge (a 48 cm range centred at y = 0.65 put its far corners 3-4 cm out
    # of reach). The generation range spans y in [0.30, 0.78], so the reachable box starts
    # nearer the robot than the default.
    # Yaw 0 in both (the headline ranges); generation's object_yaw may widen it to the limit.
    evaluation = Workspace(
        (ObjectRange("cube", (0.0, 0.54), (0.40, 0.40), CUBE_HALF, radius=0.03, yaw_limit=CUBE_YAW_LIMIT),)
    )
    generation = Workspace(
        (ObjectRange("cube", (0.0, 0.54), (0.48, 0.48), CUBE_HALF, radius=0.03, yaw_limit=CUBE_YAW_LIMIT),)
    )
    reach_low = (-0.5, 0.28, 0.0)
    max_episode_steps = 150

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        make_cube(spec, "objGeom", (0.85, 0.15, 0.15, 1.0))

    def rand_vec(self, poses: dict[str, np.ndarray]) -> np.ndarray:
        cube = poses["cube"][:3]
        # MetaWorld resamples until its (unused here) goal is 15 cm from the object.
        goal = cube + np.array([0.0, 0.0, 0.2]) + np.array([0.2 if cube[0] < 0 else -0.2, 0.0, 0.0])
        return np.concatenate([cube, goal])

    def place(self, mw, poses) -> None:
        qpos, qvel = mw.data.qpos.copy(), mw.data.qvel.copy()
        qpos[9:16] = poses["cube"]
        qvel[9:15] = 0.0
        mw.set_state(qpos, qvel)

    def is_success(self, mw, gripper_command: float) -> bool:
        return bool(mw.data.body("obj").xpos[2] >= CUBE_HALF + LIFT_HEIGHT)
