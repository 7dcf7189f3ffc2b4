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
(:class:`~demogen_gym.generation.arm_identification.ArmPredictor`, reach infinite), as the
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
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.action_adaptation import arm_columns
from demogen_gym.generation.arm_identification import ArmPredictor
from demogen_gym.generation.source import SourceDemo

__all__ = [
    "FIT_EVALUATIONS",
    "FIT_PARAMETERS",
    "RESET_TOLERANCE",
    "TWIN_PARAMETERS",
    "SimulatedArm",
    "executed_poses",
    "fit_twin",
]


def _welds(model: Any) -> NDArray[np.int64]:
    import mujoco

    return np.flatnonzero(model.eq_type == mujoco.mjtEq.mjEQ_WELD)


def _damped_dofs(model: Any) -> NDArray[np.int64]:
    return np.flatnonzero(model.dof_damping > 0)


def _bodies(model: Any) -> NDArray[np.int64]:
    return np.arange(1, model.nbody)


TWIN_PARAMETERS: dict[str, tuple[str, Any, int | None]] = {
    "weld_time_constant": ("eq_solref", _welds, 0),
    "joint_damping": ("dof_damping", _damped_dofs, None),
    "body_masses": ("body_mass", _bodies, None),
}
"""Per twin parameter: the model attribute it scales, its rows and column (a mocap-driven hand's
weld stiffness, the damped joints' damping, every body's mass with its inertia)."""


def _where(model: Any, name: str) -> tuple[NDArray[np.float64], Any, int]:
    """The model array of twin parameter ``name``, the index of its entries, and how many there are."""
    attribute, rows_of, column = TWIN_PARAMETERS[name]
    rows = rows_of(model)
    return getattr(model, attribute), (rows if column is None else (rows, column)), len(rows)


RESET_TOLERANCE = 0.002
"""How far (m) the model's reset EE may lie from the source's first observed one."""
_RESET_SEED = 0  # the arm's reset does not depend on it; the objects it samples are out of contact


def executed_poses(
    env: Any, actions: NDArray, seed: int, object_poses: dict[str, list[float]] | None = None
) -> NDArray[np.float64]:
    """EE poses ``(T, 7)`` of ``env`` (unwrapped, with ``ee_pose()``) before each action, executed open-loop.

    The env is reset with ``seed`` (and the objects placed at ``object_poses``, unchecked against
    the ranges, when given): the one open-loop execution that the simulated arm, the
    calibration run and the benchmarks' ground truth all read.
    """
    from demogen_gym.data import keys

    options = None if object_poses is None else {keys.OPT_OBJECT_POSES: object_poses, keys.OPT_CHECK_RANGE: False}
    env.reset(seed=seed, options=options)
    poses = np.empty((len(actions), 7))
    for t, a in enumerate(actions):
        poses[t] = env.ee_pose()  # before action t, as the env's proprio
        env.step(a)
    return poses


def _env_actions(positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64]) -> NDArray:
    """Single-arm env actions ``(T, 8)``: position, quaternion, gripper +1 (closed) / -1 (open)."""
    grip_command = np.where(np.asarray(grip, float) > 0.5, 1.0, -1.0)
    return np.concatenate(
        [np.asarray(positions, float), np.asarray(quats, float), grip_command[:, None]], axis=1
    ).astype(np.float32)


@dataclass(eq=False)  # holds an env: equal only to itself
class SimulatedArm(ArmPredictor):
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
        scales: ``((parameter, factor), ...)``: the twin's physical parameters of
            :data:`TWIN_PARAMETERS` scaled from the env's (a twin that is off, or one fitted to
            the source by :func:`fit_twin`); empty: the env's arm as it is.
        latency: control periods between a target's sending and its execution (the arm holds
            its reset pose, the gripper open, until the first arrives), as a real controller's.
    """

    env_id: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    reach_position: float = math.inf
    reach_rotation: float = math.inf
    scales: tuple[tuple[str, float], ...] = ()
    latency: int = 0
    _env: Any = field(default=None, init=False, repr=False)
    _nominal: dict[str, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.scales = tuple((str(name), float(factor)) for name, factor in self.scales)
        for name, factor in self.scales:
            if name not in TWIN_PARAMETERS:
                raise ConfigError(f"arm_simulation: unknown twin parameter {name!r}; known: {list(TWIN_PARAMETERS)}")
            if not (math.isfinite(factor) and factor > 0):
                raise ConfigError(f"arm_simulation: the scale of {name} must be a positive number, got {factor}")
        if not isinstance(self.latency, int) or isinstance(self.latency, bool) or self.latency < 0:
            raise ConfigError(f"arm_simulation: latency must be a non-negative number of periods, got {self.latency!r}")

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_env"] = None
        state["_nominal"] = {}
        return state

    def _set_scales(self, scales: tuple[tuple[str, float], ...]) -> None:
        """Set the twin's parameters to the env's own times ``scales`` (the others to the env's own)."""
        import mujoco

        model = self._arm_env().model
        factors = dict(scales)
        for name in TWIN_PARAMETERS:
            values, index, count = _where(model, name)
            if not count:
                if name in factors:
                    raise ConfigError(f"arm_simulation: {self.env_id} has no {name.replace('_', ' ')} to scale")
                continue
            values[index] = self._nominal[name] * factors.get(name, 1.0)
            if name == "body_masses":  # the inertia goes with the mass; then the derived constants
                model.body_inertia[index] = self._nominal["inertia"] * factors.get(name, 1.0)
        mujoco.mj_setConst(model, mujoco.MjData(model))

    def _arm_env(self) -> Any:
        if self._env is None:
            import gymnasium as gym

            import demogen_gym  # noqa: F401  (registers the ids)
            from demogen_gym.envs.rendering import geom_label_table

            drop = ("terminate_on_success", "point_labels", "rgb", "labels")
            kwargs = {k: v for k, v in self.env_kwargs.items() if k not in drop}
            try:
                env = gym.make(self.env_id, terminate_on_success=False, **kwargs).unwrapped
            except (gym.error.Error, TypeError) as err:  # an unknown id, or one that takes other arguments
                raise ConfigError(f"arm_simulation: cannot make the twin env {self.env_id!r} ({err})") from None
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
            for name in TWIN_PARAMETERS:
                values, index, _ = _where(env.model, name)
                self._nominal[name] = values[index].copy()
            self._nominal["inertia"] = env.model.body_inertia[_bodies(env.model)].copy()
            if self.scales:
                self._set_scales(self.scales)
        return self._env

    def execute(self, actions: NDArray[np.float32]) -> NDArray[np.float64]:
        """EE poses ``(T, 7)`` before each of the env actions ``actions`` ``(T, 8)``, executed from the reset."""
        env = self._arm_env()
        if self.latency:
            env.reset(seed=_RESET_SEED)
            hold = np.concatenate([env.ee_pose(), [-1.0]]).astype(np.float32)
            actions = np.concatenate([np.tile(hold, (self.latency, 1)), actions[: len(actions) - self.latency]])
        return executed_poses(env, actions, _RESET_SEED)

    def predict(
        self, positions: NDArray[np.float64], quats: NDArray[np.float64], grip: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Observed EE positions ``(T, 3)`` and orientations ``(T, 4)`` of one target sequence, executed."""
        poses = self.execute(_env_actions(positions, quats, grip))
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


FIT_PARAMETERS = ("weld_time_constant", "joint_damping")
"""What :func:`fit_twin` fits by default: how stiffly and how damped the arm follows its targets."""
FIT_EVALUATIONS = 200
"""Most executions of the source :func:`fit_twin` spends."""


def fit_parameters(arm: SimulatedArm) -> tuple[str, ...]:
    """The parameters of :data:`FIT_PARAMETERS` that the twin's model has (a robosuite arm has no mocap weld)."""
    model = arm._arm_env().model
    return tuple(name for name in FIT_PARAMETERS if _where(model, name)[2])


def fit_twin(
    arm: SimulatedArm,
    source: SourceDemo,
    parameters: Sequence[str] | None = None,
    latencies: Sequence[int] | None = None,
) -> tuple[SimulatedArm, float]:
    """The twin's parameters fitted to the one source: a real arm's twin set right from its own demo.

    The source is an execution of known targets by the real arm: the twin executing the same
    targets should observe the same EE. Nelder-Mead (scipy) over the parameters' log2 factors,
    from the twin's starting values, minimises the mean distance between the twin's EE and the
    source's observed one over the source's frames (the source's contacts, which the twin does
    not see, are the same for every candidate). Each evaluation is one execution of the source
    (MetaWorld: ~50 ms); at most :data:`FIT_EVALUATIONS`.

    Args:
        arm: the twin as it starts (its ``scales`` the starting point).
        source: the one source.
        parameters: what to fit (default :func:`fit_parameters`: those of :data:`FIT_PARAMETERS`
            the model has).
        latencies: the control latencies (periods) to try, each with its own fit, the best
            kept (default: the arm's own only).

    Returns:
        The fitted arm (``scales``: the starting ones times the fitted factors) and its mean
        EE error on the source (m).

    Raises:
        ConfigError: a parameter that is not one of :data:`TWIN_PARAMETERS` or that the twin's
            model does not have.
    """
    if latencies is not None:
        fits = []
        for k in latencies:
            candidate = replace(arm, latency=int(k))
            fits.append(fit_twin(candidate, source, parameters))
            candidate.close()
        return min(fits, key=lambda f: f[1])
    from scipy.optimize import minimize

    action_pose, proprio_pose = arm_columns(source.action_layout)[0], arm_columns(source.agent_pos_layout)[0]
    a = np.asarray(source.actions, float)
    actions = _env_actions(
        a[:, action_pose.position], a[:, action_pose.quaternion], source.action_layout.closed(a, action_pose.arm)
    )
    seen = np.asarray(source.agent_pos, float)[:, proprio_pose.position]
    parameters = fit_parameters(arm) if parameters is None else tuple(parameters)
    start = dict(arm.scales)
    for name in parameters:
        if name not in TWIN_PARAMETERS:
            raise ConfigError(f"fit_twin: unknown twin parameter {name!r}; known: {list(TWIN_PARAMETERS)}")
        start.setdefault(name, 1.0)

    def scaled(x: NDArray[np.float64]) -> dict[str, float]:
        return {**start, **{name: start[name] * 2.0 ** float(k) for name, k in zip(parameters, x, strict=True)}}

    def error(x: NDArray[np.float64]) -> float:
        arm._set_scales(tuple(scaled(x).items()))
        return float(np.linalg.norm(arm.execute(actions)[:, :3] - seen, axis=1).mean())

    x0 = np.zeros(len(parameters))
    simplex = np.vstack([x0, *(0.5 * np.eye(len(parameters)))])  # first steps: x1.4 each way
    result = minimize(
        error,
        x0,
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "xatol": 0.01, "fatol": 1e-6, "maxfev": FIT_EVALUATIONS},
    )
    arm._set_scales(arm.scales)  # the arm as it was given
    # The starting point is a vertex of the first simplex: the result is never worse than it.
    return replace(arm, scales=tuple(scaled(result.x).items())), float(result.fun)
