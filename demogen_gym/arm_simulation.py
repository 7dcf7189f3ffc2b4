"""Simulated arm: the synthetic EE pose from the robot's own model, executed without the scene.

Observation synthesis places the robot's points (and the proprio's EE) where an arm model
says the arm is under the new targets. The models fitted to the one source (the tracking
response) or to a calibration run (:mod:`demogen_gym.generation.arm_identification`) are
linear in the recent targets; the arm is not: on PickCube the synthetic hand lies 4.6 mm
(median, p90 12 mm) from where the simulator's replay of the same targets puts it, most of
it while the arm travels fast through a re-planned motion, and DP3 on the table's DemoGen
demos gains 9 successes of 60 when only that pose is corrected (the re-rendering ceiling's
``robot_pose`` mix, ``benchmarks/RESULTS.md``).

A :class:`SimulatedArm` predicts the pose by executing the targets on a model of the robot
and its controller: the task env's own arm, with every object's geoms taken out of contact
(the objects are not part of the robot; the static scene, e.g. the table, stays), no
rendering, and the EE pose read before every step as the env's proprio is. On a real robot
the same part is a model of the arm and its controller (e.g. the arm's MuJoCo model driven
by the same IK); in simulation it is the simulator's own arm, so here it measures what an
exact arm model is worth, not how well a twin of a real arm would do. What the model cannot
know (the source's contacts, the weight of a held object) comes from the source: its
observed pose minus the model's prediction of its own targets is added back whole
(:class:`~demogen_gym.generation.arm_identification.ReachCorrection`, reach infinite), as the
skill segments that hold those contacts move with their object. A zero change therefore gives
the source's pose back, and away from contacts the model stands alone (the residual is zero
there: PickCube's, ~1 mm while the cube is held).

No scene is simulated and nothing is rendered, but every demo is one execution: PickCube's
300 demos of 81 steps take 23 s to generate with it against 2 s without (~0.9 ms a pair,
against the paper's 0.15 ms for the whole synthesis).

Usage: the generation config's ``arm_simulation = true`` (``scripts/generate.py --config``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.arm_identification import ReachCorrection

__all__ = ["RESET_TOLERANCE", "SimulatedArm"]

RESET_TOLERANCE = 0.002
"""How far (m) the model's reset EE may lie from the source's first observed one."""
_RESET_SEED = 0  # the arm's reset does not depend on it; the objects it samples are out of contact


@dataclass(eq=False)  # holds an env: equal only to itself
class SimulatedArm(ReachCorrection):
    """The robot's arm executed alone in its task env (see the module docstring).

    The env is made on first use and not pickled (a copy shipped to a Ray worker makes its
    own). Targets are single-arm EE-pose actions (position, w-x-y-z quaternion, gripper);
    the gripper command is rebuilt from ``grip`` as +1 (closed) / -1 (open), the values the
    experts send.

    Attributes:
        env_id: the task env whose arm this is.
        env_kwargs: its keyword arguments (the source dataset's), rendering aside.
        reach_position: reach (m) of the source's position residual (infinite: kept whole).
        reach_rotation: the same for its orientation residual.
    """

    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    reach_position: float = math.inf
    reach_rotation: float = math.inf
    _env: Any = field(default=None, init=False, repr=False)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_env"] = None
        return state

    def _arm_env(self) -> Any:
        if self._env is None:
            import gymnasium as gym

            import demogen_gym  # noqa: F401  (registers the ids)
            from demogen_gym.envs.rendering import geom_label_table

            drop = ("terminate_on_success", "point_labels", "rgb", "labels")
            kwargs = {k: v for k, v in self.env_kwargs.items() if k not in drop}
            env = gym.make(self.env_id, terminate_on_success=False, **kwargs).unwrapped
            if not callable(getattr(env, "ee_pose", None)) or env.action_space.shape != (8,):
                env.close()
                raise ConfigError(
                    f"arm_simulation: {self.env_id} has no single-arm EE-pose action and ee_pose(); "
                    "the simulated arm needs both"
                )
            env.render_observations = False  # only the arm's pose is read
            objects = geom_label_table(env.model, [o.label_bodies for o in env.task.objects.values()]) > 0
            env.model.geom_contype[objects] = 0
            env.model.geom_conaffinity[objects] = 0
            self._env = env
        return self._env

    def predict(
        self, positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Observed EE positions ``(T, 3)`` and orientations ``(T, 4)`` of one target sequence, executed."""
        env = self._arm_env()
        grip_command = np.where(np.asarray(grip, float) > 0.5, 1.0, -1.0)
        actions = np.concatenate(
            [np.asarray(positions, float), np.asarray(quats, float), grip_command[:, None]], axis=1
        ).astype(np.float32)
        env.reset(seed=_RESET_SEED)
        poses = np.empty((len(actions), 7))
        for t, a in enumerate(actions):
            poses[t] = env.ee_pose()  # before action t, as the env's proprio
            env.step(a)
        return poses[:, :3], poses[:, 3:]

    def check_source(self, first_pose: NDArray[np.float64], where: str) -> None:
        """Refuse a source whose first observed EE position is not where the arm resets.

        Raises:
            ConfigError: naming ``where`` (the source), the distance and the tolerance.
        """
        env = self._arm_env()
        env.reset(seed=_RESET_SEED)
        gap = float(np.linalg.norm(env.ee_pose()[:3] - np.asarray(first_pose, float)[:3]))
        if gap > RESET_TOLERANCE:
            raise ConfigError(
                f"arm_simulation: {where} starts {gap * 1000:.1f} mm from where the {self.env_id} arm resets "
                f"(at most {RESET_TOLERANCE * 1000:.0f} mm): the simulated arm would not start where the source did"
            )

    def close(self) -> None:
        """Close the env (a later prediction makes a new one)."""
        if self._env is not None:
            self._env.close()
            self._env = None
