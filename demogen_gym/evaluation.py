"""Evaluation of any policy in the plain Gym loop, on one fixed set of object configurations.

Every policy — a DP3 checkpoint, a scripted expert, a random baseline, a stable-baselines3
model or any ``obs -> action`` callable — runs through the same ``reset`` / ``step`` loop
on the same configurations, each placed through ``reset(options={"object_poses": ...})``.
An episode succeeds when ``info["is_success"]`` is true at any step. The configurations are
either

* **random** (the default): ``episodes`` draws from the task's *evaluation* range with
  ``numpy.random.default_rng(seed)`` (so the first ``k`` of a larger set are the ``k`` of a
  smaller one); or
* **a grid** (``--grid K``, the paper's protocol): every object on a uniform ``K x K`` grid
  over its evaluation range (corners included, yaw 0, see
  :func:`~demogen_gym.generation.target_configurations.object_grid`), ``K * K`` episodes.
  For a task with several objects, episode ``(i, j)`` puts *every* object at cell ``(i, j)``
  of its own grid, so all objects move together over their ranges: the paper's heatmaps are
  one grid per object, and the product of the objects' grids (``K ** (2 * n_objects)``
  episodes, 81 for two objects at ``K = 3``, 625 at ``K = 5``) is far beyond an evaluation
  budget. The same index keeps disjoint ranges apart; an overlapping cell is an error.
  The report gives each episode its cell and the success rate per cell.

What a learned policy needs beyond the bare loop is expressed in Gymnasium terms: its
observation history is gymnasium's :class:`~gymnasium.wrappers.FrameStackObservation`
around the env, and its action chunking is :class:`ActionChunking`, an adapter that turns a
chunk predictor into an ``obs -> action`` callable (DP3 predicts 4 actions and executes 3).

``--policy`` forms:

* ``path/to/ckpt.pt`` — a DP3 checkpoint (:mod:`demogen_gym.policies.dp3.checkpoint`);
* ``module:factory`` — ``factory(env)`` returns an ``obs -> action`` callable;
* ``sb3:ALGO:path.zip`` — a stable-baselines3 model (``ALGO.load``, ``predict``, deterministic);
* ``expert`` — the task's scripted expert; ``random`` — uniform random actions.

Example:
    >>> from demogen_gym.evaluation import evaluate
    >>> report = evaluate("DemoGen/PickCube-v0", "expert", episodes=5, seed=0)  # doctest: +SKIP
    >>> report.success_rate  # doctest: +SKIP
    1.0
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import json
import sys
import time
import warnings
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FlattenObservation, FrameStackObservation
from numpy.typing import NDArray
from tqdm import tqdm

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym import keys
from demogen_gym.cli_args import env_kwargs_arg, non_negative_arg, positive_arg, registered_env_arg, run_command
from demogen_gym.distributed import actor_pool, add_worker_args, start_ray, uses_ray
from demogen_gym.evaluation_protocols import Disturbances, EpisodeProtocol, EvalEpisode, ObstacleCourse, YawOffsets
from demogen_gym.exceptions import PolicySpecError, ProtocolError
from demogen_gym.policies import make_expert
from demogen_gym.safe_io import check_writable, refuse_self_overwrite

__all__ = [
    "PolicySpecError",
    "ActionChunking",
    "DP3ChunkPredictor",
    "RandomPolicy",
    "random_policy",
    "LoadedPolicy",
    "load_policy",
    "evaluation_configurations",
    "grid_configurations",
    "plan_episodes",
    "EvalEpisode",
    "EpisodeProtocol",
    "EpisodeResult",
    "EvalReport",
    "evaluate",
    "plot_success_map",
    "main",
]

Policy = Callable[[Any], Any]
"""``obs -> action``, optionally with a ``reset()`` called at each episode start."""

_POLICY_FORMS = (
    "a DP3 checkpoint path ending in '.pt', 'module:factory' (factory(env) -> obs->action callable), "
    "'sb3:ALGO:path.zip' (a stable-baselines3 model), 'expert' or 'random'"
)
# gym.make keywords that change what a policy observes: a checkpoint trained with other
# values sees other observations.
_OBS_KWARGS = ("num_points", "rgb", "dbscan", "crop", "camera")


# --- adapters -------------------------------------------------------------------------
class ActionChunking:
    """Turns a chunk predictor into an ``obs -> action`` callable (receding-horizon execution).

    When its queue is empty it calls ``predict(obs)`` for a chunk of ``H`` actions and
    queues ``chunk[start : start + n_action_steps]``; each call returns the next queued
    action, so the predictor runs once per ``n_action_steps`` env steps. For DP3
    (``H = 4``, ``To = 2``) ``start = To - 1 = 1`` drops the action aligned with the
    previous frame and executes the 3 after it.

    Args:
        predict: ``obs -> (H, Da)`` array; may have a ``reset()``.
        n_action_steps: actions executed per chunk.
        start: index of the first executed action in a chunk.
    """

    def __init__(self, predict: Callable[[Any], Any], n_action_steps: int, start: int = 0) -> None:
        if n_action_steps <= 0 or start < 0:
            raise ValueError(f"need n_action_steps > 0 and start >= 0, got {n_action_steps}, {start}")
        self.predict = predict
        self.n_action_steps = n_action_steps
        self.start = start
        self._queue: deque[NDArray[np.float32]] = deque()

    def reset(self) -> None:
        """Drop queued actions (and reset the predictor)."""
        self._queue.clear()
        if hasattr(self.predict, "reset"):
            self.predict.reset()

    def reseed(self, seed: int) -> None:
        """Reseed the predictor, if it is stochastic (called at every episode start)."""
        if hasattr(self.predict, "reseed"):
            self.predict.reseed(seed)

    def __call__(self, obs: Any) -> NDArray[np.float32]:
        if not self._queue:
            chunk = np.asarray(self.predict(obs), dtype=np.float32)
            executed = chunk[self.start : self.start + self.n_action_steps]
            if chunk.ndim != 2 or len(executed) != self.n_action_steps:
                raise ValueError(
                    f"predictor returned a chunk of shape {chunk.shape}; need (H, Da) with "
                    f"H >= start + n_action_steps = {self.start + self.n_action_steps}"
                )
            self._queue.extend(executed)
        return self._queue.popleft()


class DP3ChunkPredictor:
    """``stacked obs -> (H, Da)`` with a DP3 policy: batches the ``(To, ...)`` history to ``B = 1``.

    Args:
        policy: a :class:`~demogen_gym.policies.dp3.DP3Policy` in eval mode.
        seed: seeds the diffusion noise (one generator for the whole evaluation, so a
            rerun with the same seed takes the same actions).
    """

    def __init__(self, policy: Any, seed: int = 0) -> None:
        import torch

        self.policy = policy
        self._torch = torch
        self.generator = torch.Generator(device="cpu").manual_seed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the diffusion noise from ``seed``: an episode's actions do not depend on the episodes before it."""
        self.generator.manual_seed(seed)

    def __call__(self, obs: Mapping[str, NDArray[Any]]) -> NDArray[np.float32]:
        torch = self._torch
        batch = {k: torch.from_numpy(np.asarray(obs[k], np.float32))[None] for k in (keys.POINT_CLOUD, keys.AGENT_POS)}
        out = self.policy.predict_action(batch, generator=self.generator)
        return out["action_pred"][0].cpu().numpy()


class RandomPolicy:
    """Uniform random actions from the env's action space (a lower-bound baseline).

    Args:
        action_space: the env's action space.
        seed: seeds the space's sampler.
    """

    def __init__(self, action_space: gym.Space, seed: int | None = None) -> None:
        self.action_space = action_space
        self.action_space.seed(seed)

    def reseed(self, seed: int) -> None:
        """Reseed the sampler (called at every episode start)."""
        self.action_space.seed(seed)

    def __call__(self, obs: Any) -> Any:
        return self.action_space.sample()


def random_policy(env: gym.Env, seed: int | None = 0) -> RandomPolicy:
    """``module:factory`` form of the random baseline (``demogen_gym.evaluation:random_policy``)."""
    return RandomPolicy(env.action_space, seed)


# --- policy loading ----------------------------------------------------------------
@dataclass
class LoadedPolicy:
    """A policy and the env it acts in (the evaluation env, wrapped as the policy needs).

    Attributes:
        env: the env to run the loop on.
        policy: ``obs -> action`` callable.
        kind: ``dp3``, ``factory``, ``sb3``, ``expert`` or ``random``.
        spec: the ``--policy`` string.
    """

    env: gym.Env
    policy: Policy
    kind: str
    spec: str


def _env_id(env: gym.Env) -> str | None:
    return env.spec.id if env.spec is not None else None


def _obs_settings(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The observation-defining ``gym.make`` arguments, defaults filled in (JSON-normalised, as stored in datasets)."""
    from demogen_gym.envs.factory import make_env

    defaults = inspect.signature(make_env).parameters
    return {k: json.loads(json.dumps(kwargs.get(k, defaults[k].default), default=str)) for k in _OBS_KWARGS}


def _load_dp3(path: str, env: gym.Env, seed: int, device: str | None) -> LoadedPolicy:
    from demogen_gym.policies.dp3.checkpoint import load_checkpoint

    ckpt = load_checkpoint(path, device=device, env_id=_env_id(env))
    cfg = ckpt.config
    space = env.observation_space
    if (
        not isinstance(space, gym.spaces.Dict)
        or keys.POINT_CLOUD not in space.spaces
        or keys.AGENT_POS not in space.spaces
    ):
        raise PolicySpecError(
            f"{path}: DP3 needs '{keys.POINT_CLOUD}' and '{keys.AGENT_POS}' observations, env has {space}"
        )
    pc_shape = space[keys.POINT_CLOUD].shape
    if pc_shape[-1] != cfg.point_dim or space[keys.AGENT_POS].shape != (cfg.agent_pos_dim,):
        raise PolicySpecError(
            f"{path}: checkpoint expects point_cloud (N, {cfg.point_dim}) and agent_pos ({cfg.agent_pos_dim},), "
            f"the env gives {pc_shape} and {space[keys.AGENT_POS].shape} (see the checkpoint's env_kwargs "
            f"{dict(ckpt.env_kwargs)})"
        )
    trained, evaluated = _obs_settings(ckpt.env_kwargs), _obs_settings(env.spec.kwargs if env.spec is not None else {})
    differ = {k: (trained[k], evaluated[k]) for k in _OBS_KWARGS if trained[k] != evaluated[k]}
    if differ:
        warnings.warn(f"{path}: trained with other observation settings (trained, evaluated): {differ}", stacklevel=3)
    stacked = FrameStackObservation(env, cfg.n_obs_steps, padding_type="reset")
    predictor = ActionChunking(DP3ChunkPredictor(ckpt.policy, seed), cfg.n_action_steps, start=cfg.n_obs_steps - 1)
    return LoadedPolicy(stacked, predictor, "dp3", path)


def _load_sb3(spec: str, env: gym.Env) -> LoadedPolicy:
    parts = spec.split(":", 2)
    if len(parts) != 3 or not parts[1] or not parts[2]:
        raise PolicySpecError(
            f"--policy {spec!r}: a stable-baselines3 model is 'sb3:ALGO:path.zip', e.g. 'sb3:PPO:runs/ppo.zip'"
        )
    _, algo, path = parts
    try:
        import stable_baselines3 as sb3
    except ModuleNotFoundError:
        raise PolicySpecError(
            f"--policy {spec!r}: stable-baselines3 is not installed (pip install demogen-gym[policy])"
        ) from None
    known = sorted(n for n in ("A2C", "DDPG", "DQN", "PPO", "SAC", "TD3") if hasattr(sb3, n))
    if algo not in known:
        raise PolicySpecError(
            f"--policy {spec!r}: unknown stable-baselines3 algorithm {algo!r}; expected one of {known}"
        )
    if not Path(path).is_file():
        raise PolicySpecError(f"--policy {spec!r}: no such model file {path!r}")
    try:
        model = getattr(sb3, algo).load(path, device="cpu")
    except Exception as err:
        raise PolicySpecError(f"--policy {spec!r}: {algo}.load failed ({type(err).__name__}: {err})") from None
    if model.observation_space != env.observation_space:
        flat = FlattenObservation(env)
        # A model trained on the flattened observation runs behind a flattening wrapper.
        if (
            isinstance(model.observation_space, gym.spaces.Box)
            and model.observation_space.shape == flat.observation_space.shape
        ):
            env = flat
        else:
            raise PolicySpecError(
                f"--policy {spec!r}: the model was trained on observations {model.observation_space}, "
                f"but {_env_id(env)!r} gives {env.observation_space} (a model of another task?)"
            )
    if model.action_space.shape != env.action_space.shape:
        raise PolicySpecError(
            f"--policy {spec!r}: the model's actions are {model.action_space}, "
            f"{_env_id(env)!r} expects {env.action_space}"
        )

    def act(obs: Any) -> Any:
        return model.predict(obs, deterministic=True)[0]

    return LoadedPolicy(env, act, "sb3", spec)


def _load_factory(spec: str, env: gym.Env) -> LoadedPolicy:
    module_name, _, name = spec.partition(":")
    if not module_name or not name:
        raise PolicySpecError(f"--policy {spec!r}: expected {_POLICY_FORMS}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise PolicySpecError(f"--policy {spec!r}: cannot import module {module_name!r} ({err})") from None
    factory = getattr(module, name, None)
    if not callable(factory):
        raise PolicySpecError(
            f"--policy {spec!r}: module {module_name!r} has no callable {name!r} (factory(env) -> policy)"
        )
    policy = factory(env)
    if not callable(policy):
        raise PolicySpecError(
            f"--policy {spec!r}: {name}(env) returned {type(policy).__name__}, not an obs->action callable"
        )
    return LoadedPolicy(env, policy, "factory", spec)


def load_policy(spec: str, env: gym.Env, seed: int = 0, device: str | None = None) -> LoadedPolicy:
    """Build the policy named by ``spec`` for ``env`` (see the module docstring for the forms).

    Args:
        spec: the ``--policy`` string.
        env: the evaluation env (unwrapped by the stack of ``gym.make`` only).
        seed: seeds stochastic policies (DP3's noise, the random baseline).
        device: torch device for a DP3 checkpoint.

    Raises:
        PolicySpecError: for a string of no known form, a missing file or module, or a
            model whose observations or actions do not fit the env.
        CheckpointError: for a checkpoint that is unreadable or of another task.
    """
    if spec == "expert":
        try:
            return LoadedPolicy(env, make_expert(env), "expert", spec)
        except ValueError as err:
            raise PolicySpecError(f"--policy 'expert': {err}") from None
    if spec == "random":
        return LoadedPolicy(env, random_policy(env, seed), "random", spec)
    if spec.startswith("sb3:"):
        return _load_sb3(spec, env)
    if spec.endswith(".pt"):
        return _load_dp3(spec, env, seed, device)
    if spec.endswith(".zip"):
        raise PolicySpecError(f"--policy {spec!r}: for a stable-baselines3 model write 'sb3:ALGO:{spec}'")
    if ":" in spec:
        return _load_factory(spec, env)
    raise PolicySpecError(f"--policy {spec!r}: expected {_POLICY_FORMS}")


# --- evaluation ---------------------------------------------------------------------
def evaluation_configurations(env: gym.Env, episodes: int, seed: int) -> list[dict[str, NDArray[np.float64]]]:
    """The fixed object configurations: ``episodes`` draws from the env's workspace with ``default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    workspace = env.unwrapped.workspace
    return [workspace.sample(rng) for _ in range(episodes)]


def grid_configurations(env: gym.Env, k: int) -> list[tuple[tuple[int, int], dict[str, NDArray[np.float64]]]]:
    """The ``K x K`` grid configurations over the env's workspace, as ``((i, j), poses)`` in episode order.

    Cell ``(i, j)`` (``i`` along x, ``j`` along y) is episode ``i * K + j`` and puts every
    object at cell ``(i, j)`` of its own grid (see the module docstring for why not the product).

    Raises:
        ValueError: if ``k`` is not positive.
        WorkspaceError: if the objects overlap at some cell.
    """
    # Imported here: the generation package is not needed by random-mode evaluation.
    from demogen_gym.generation.target_configurations import object_grid

    if k <= 0:
        raise ValueError(f"grid must be positive, got {k}")
    workspace = env.unwrapped.workspace
    grids = [object_grid(o, k) for o in workspace.objects]
    out = []
    for n in range(k * k):
        poses = {o.name: grid[n] for o, grid in zip(workspace.objects, grids, strict=True)}
        workspace.validate(poses)  # raises for a cell where the objects overlap
        out.append(((n // k, n % k), poses))
    return out


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluation episode.

    Attributes:
        object_poses: the configuration, ``{name: [x, y, z, qw, qx, qy, qz]}``.
        success: ``is_success`` at some step.
        steps: steps run.
        first_success_step: 1-based step of the first success (None if none).
        cell: ``(i, j)`` grid cell (``i`` along x, ``j`` along y) in grid mode, else None.
        seed: the reset seed (None in reports written before protocols).
        tags: the episode's tags (e.g. ``{"yaw_offset": 45.0}``).
        extra: each protocol's record of the episode, by protocol name.
    """

    object_poses: dict[str, list[float]]
    success: bool
    steps: int
    first_success_step: int | None
    cell: tuple[int, int] | None = None
    seed: int | None = None
    tags: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class EvalReport:
    """The result of :func:`evaluate` (also the JSON report).

    Attributes:
        env_id: the task.
        policy: the ``--policy`` string.
        policy_kind: ``dp3``, ``factory``, ``sb3``, ``expert`` or ``random``.
        episodes: episodes run.
        seed: the configuration seed.
        max_episode_steps: the episode limit.
        success_rate: fraction of successful episodes.
        seconds: wall-clock time.
        results: per-episode results.
        workspace: the evaluation range (``Workspace.to_list()``), for the picture.
        grid: ``K`` in grid mode, None for random configurations.
        cell_success_rate: in grid mode the ``K x K`` success rates, ``[i][j]`` for cell ``(i, j)``.
        success_by_tag: ``{tag: {str(value): rate}}`` over the episodes carrying the tag.
        protocols: each protocol's summary, by protocol name.
        workers: evaluation workers the episodes were split among.
    """

    env_id: str
    policy: str
    policy_kind: str
    episodes: int
    seed: int
    max_episode_steps: int | None
    success_rate: float
    seconds: float
    results: tuple[EpisodeResult, ...]
    workspace: list[dict[str, Any]]
    grid: int | None = None
    cell_success_rate: list[list[float]] | None = None
    success_by_tag: dict[str, dict[str, float]] = field(default_factory=dict)
    protocols: dict[str, Any] = field(default_factory=dict)
    workers: int = 1

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict."""
        out = asdict(self)
        out["results"] = [asdict(r) for r in self.results]
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> EvalReport:
        """Inverse of :meth:`to_json`; reads reports of earlier versions too (missing fields take their defaults).

        Raises:
            ValueError: naming the missing field of a dict that is not an evaluation report.
        """
        names = {f.name for f in fields(cls)}
        required = {f.name for f in fields(cls) if f.default is MISSING and f.default_factory is MISSING}
        missing = sorted(required - set(data))
        if missing:
            raise ValueError(f"not an evaluation report: no {missing[0]!r} (fields: {sorted(required)})")
        results = tuple(
            EpisodeResult(**{**r, "cell": tuple(r["cell"]) if r.get("cell") is not None else None})
            for r in data["results"]
        )
        return cls(**{**{k: v for k, v in data.items() if k in names}, "results": results})


def _success_by_tag(results: Sequence[EpisodeResult]) -> dict[str, dict[str, float]]:
    """``{tag: {str(value): rate}}``, values in order of first appearance."""
    groups: dict[str, dict[str, list[bool]]] = {}
    for r in results:
        for tag, value in r.tags.items():
            groups.setdefault(tag, {}).setdefault(str(value), []).append(r.success)
    return {tag: {v: float(np.mean(s)) for v, s in by.items()} for tag, by in groups.items()}


def _make_kwargs(
    env_kwargs: Mapping[str, Any] | None, max_episode_steps: int | None, protocols: Sequence[EpisodeProtocol]
) -> dict[str, Any]:
    """The evaluation env's ``gym.make`` keywords: the caller's, the protocols', the evaluation workspace."""
    kwargs = dict(env_kwargs or {})
    if kwargs.get("workspace", "evaluation") != "evaluation":
        raise ValueError(f"evaluation runs on the 'evaluation' workspace, got workspace={kwargs['workspace']!r}")
    kwargs["workspace"] = "evaluation"
    for p in protocols:
        for key, value in p.env_kwargs().items():
            if key in kwargs and kwargs[key] != value:
                raise ValueError(f"protocol {p.name!r} sets gym.make {key}={value!r}, env_kwargs has {kwargs[key]!r}")
            kwargs[key] = value
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return kwargs


def _load(policy: str | Policy, env: gym.Env, seed: int, device: str | None) -> LoadedPolicy:
    """A ``--policy`` string loaded for ``env``, or a callable taken as it is."""
    if isinstance(policy, str):
        return load_policy(policy, env, seed, device)
    return LoadedPolicy(env, policy, "callable", getattr(policy, "__name__", type(policy).__name__))


class _EpisodeRunner:
    """One long-lived evaluation env and policy running planned episodes (in-process, or as a Ray actor).

    An episode depends only on its :class:`EvalEpisode`: the env is reset with its seed, the
    policy reset and reseeded with it, the protocols' per-episode state cleared. So the
    results do not depend on which runner ran which episodes.
    """

    def __init__(
        self,
        env_id: str,
        kwargs: Mapping[str, Any],
        policy: str | Policy,
        seed: int,
        device: str | None,
        protocols: Sequence[EpisodeProtocol],
    ) -> None:
        self.base = gym.make(env_id, **kwargs)
        self.env = self.base
        loaded = _load(policy, self.base, seed, device)
        self.env, self.act, self.kind, self.spec = loaded.env, loaded.policy, loaded.kind, loaded.spec
        self.protocols = list(protocols)

    def close(self) -> None:
        """Close the env."""
        self.env.close()

    def run(self, ep: EvalEpisode) -> EpisodeResult:
        """Run one planned episode to its end."""
        env, act = self.env, self.act
        # Copies: the env may normalise the poses in place, and Ray hands over read-only arrays.
        poses = {k: np.array(v, dtype=np.float64) for k, v in ep.object_poses.items()}
        obs, _ = env.reset(seed=ep.seed, options={keys.OPT_OBJECT_POSES: poses, **ep.options})
        if hasattr(act, "reset"):
            act.reset()
        if hasattr(act, "reseed"):
            act.reseed(ep.seed)
        for p in self.protocols:
            p.on_reset(env, ep, obs)
        first, steps = None, 0
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            steps += 1
            if first is None and info[keys.IS_SUCCESS]:
                first = steps
            for p in self.protocols:
                p.on_step(env, ep, steps, obs, info)
            if terminated or truncated:
                break
        return EpisodeResult(
            {k: np.asarray(v).tolist() for k, v in ep.object_poses.items()},
            first is not None,
            steps,
            first,
            ep.cell,
            ep.seed,
            dict(ep.tags),
            {p.name: p.episode_record() for p in self.protocols},
        )


def plan_episodes(
    env: gym.Env, episodes: int, seed: int, grid: int | None, protocols: Sequence[EpisodeProtocol] = ()
) -> list[EvalEpisode]:
    """The run's episodes: the random or grid configurations, rewritten by each protocol in turn.

    Configuration ``i`` resets with ``seed + i``; the protocols' plans are renumbered in order.
    """
    if grid is None:
        cells: list[tuple[int, int] | None] = [None] * episodes
        configs = evaluation_configurations(env, episodes, seed)
    else:
        cells, configs = map(list, zip(*grid_configurations(env, grid), strict=True))
    plan = [
        EvalEpisode(i, seed + i, poses, cell=cell) for i, (cell, poses) in enumerate(zip(cells, configs, strict=True))
    ]
    for p in protocols:
        plan = [dataclasses.replace(e, index=i) for i, e in enumerate(p.plan(env, plan))]
    return plan


def evaluate(
    env_id: str,
    policy: str | Policy,
    episodes: int | None = None,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    max_episode_steps: int | None = None,
    device: str | None = None,
    report: str | Path | None = None,
    heatmap: str | Path | None = None,
    progress: bool = True,
    grid: int | None = None,
    protocols: Sequence[EpisodeProtocol] = (),
    workers: int = 1,
    ray_address: str | None = None,
) -> EvalReport:
    """Run ``policy`` for ``episodes`` episodes on the fixed configurations of ``env_id``.

    Args:
        env_id: a registered DemoGen id.
        policy: a ``--policy`` string (see :func:`load_policy`) or an ``obs -> action`` callable.
        episodes: number of random configurations (50 by default); with ``grid`` it may only
            be ``grid ** 2``. Protocols may expand them (``YawOffsets``: one run per offset).
        seed: seeds the configurations (configuration ``i`` resets with ``seed + i``) and the
            policy (reseeded with the episode's reset seed at every episode start).
        env_kwargs: extra ``gym.make`` arguments (the workspace is always ``evaluation``).
        max_episode_steps: episode limit (the task's own by default).
        device: torch device for DP3 checkpoints.
        report: write the JSON report here.
        heatmap: write the success-per-position picture here.
        progress: show a progress bar.
        grid: evaluate on the uniform ``grid x grid`` grid per object instead of random draws.
        protocols: episode protocols (:mod:`demogen_gym.evaluation_protocols`), applied in order.
        workers: run the episodes on this many Ray workers (one env and policy each); the
            report is the same for any number (but for ``seconds`` and ``workers``).
        ray_address: join this Ray cluster instead of starting a local one.

    Raises:
        PolicySpecError: for an unusable policy string.
        CheckpointError: for an unusable or other-task checkpoint.
        ProtocolError: for a protocol that does not fit the env.
        ValueError: for ``episodes <= 0``, ``grid <= 0``, ``episodes`` other than
            ``grid ** 2``, ``workers <= 0`` or a non-evaluation workspace.
        WorkspaceError: if the objects overlap at a grid cell.
        DemoGenError: ``workers > 1`` without Ray installed.
    """
    if grid is not None:
        if grid <= 0:
            raise ValueError(f"grid must be positive, got {grid}")
        if episodes is not None and episodes != grid * grid:
            raise ValueError(f"a {grid} x {grid} grid runs {grid * grid} episodes, got episodes={episodes}")
        episodes = grid * grid
    elif episodes is None:
        episodes = 50
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    if workers <= 0:
        raise ValueError(f"workers must be positive, got {workers}")
    protocols = list(protocols)
    names = [p.name for p in protocols]
    if len(set(names)) != len(names):
        raise ValueError(f"each protocol may be given once, got {names}")
    kwargs = _make_kwargs(env_kwargs, max_episode_steps, protocols)
    distributed = uses_ray(workers, ray_address)
    if distributed:
        start_ray(workers, ray_address)  # a missing extra is said before any work
    with ExitStack() as stack:
        if distributed:
            # The driver only plans: its env is closed before the workers start theirs.
            planner = gym.make(env_id, **kwargs)
            try:
                plan = plan_episodes(planner, episodes, seed, grid, protocols)
                limit = planner.spec.max_episode_steps if planner.spec is not None else None
                workspace = planner.unwrapped.workspace.to_list()
                # Loaded once here too: a bad policy fails in one line before any worker starts.
                loaded = _load(policy, planner, seed, device)
                kind_spec = loaded.kind, loaded.spec
            finally:
                planner.close()
            init = (env_id, kwargs, policy, seed, device, protocols)
            pool = stack.enter_context(actor_pool(_EpisodeRunner, workers, ray_address, init))
            t0 = time.perf_counter()
            # ActorPool.map returns the episodes' results in plan order.
            results_iter = pool.map(lambda actor, ep: actor.run.remote(ep), plan)
        else:
            runner = _EpisodeRunner(env_id, kwargs, policy, seed, device, protocols)
            stack.callback(runner.close)
            plan = plan_episodes(runner.base, episodes, seed, grid, protocols)
            limit = runner.base.spec.max_episode_steps if runner.base.spec is not None else None
            workspace = runner.base.unwrapped.workspace.to_list()
            kind_spec = runner.kind, runner.spec
            t0 = time.perf_counter()
            results_iter = (runner.run(ep) for ep in plan)
        results = []
        bar = tqdm(results_iter, total=len(plan), desc=f"evaluate {kind_spec[1]} on {env_id}", disable=not progress)
        for result in bar:
            results.append(result)
            bar.set_postfix(success=f"{np.mean([r.success for r in results]):.2f}")
        bar.close()
        seconds = time.perf_counter() - t0
    out = EvalReport(
        env_id=env_id,
        policy=kind_spec[1],
        policy_kind=kind_spec[0],
        episodes=len(plan),
        seed=seed,
        max_episode_steps=limit,
        success_rate=float(np.mean([r.success for r in results])),
        seconds=seconds,
        results=tuple(results),
        workspace=workspace,
        grid=grid,
        cell_success_rate=None if grid is None else _cell_rates(results, grid).tolist(),
        success_by_tag=_success_by_tag(results),
        protocols={p.name: p.summary(results) for p in protocols},
        workers=workers,
    )
    if report is not None:
        Path(report).parent.mkdir(parents=True, exist_ok=True)
        Path(report).write_text(json.dumps(out.to_json(), indent=1))
    if heatmap is not None:
        plot_success_map(out, heatmap)
    return out


def _cell_rates(results: Any, k: int) -> NDArray[np.float64]:
    """``(K, K)`` success rate per grid cell, ``[i, j]`` for cell ``(i, j)``; NaN for a cell with no episode."""
    hits, runs = np.zeros((k, k)), np.zeros((k, k))
    for r in results:
        i, j = r.cell
        hits[i, j] += r.success
        runs[i, j] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return hits / runs


def _cell_edges(low: float, high: float, k: int) -> NDArray[np.float64]:
    """Edges of ``k`` cells centred on ``linspace(low, high, k)`` (the grid points), half a step past each end."""
    if k == 1 or high <= low:
        half = max((high - low) / 2, 0.01)  # a zero-width range still gets a visible cell
        mid = (low + high) / 2
        return np.array([mid - half, mid + half]) if k == 1 else np.linspace(mid - half, mid + half, k + 1)
    step = (high - low) / (k - 1)
    return np.linspace(low - step / 2, high + step / 2, k + 1)


def plot_success_map(report: EvalReport, out: str | Path) -> Any:
    """Success per object position, one panel per object, written to ``out`` (PNG).

    In grid mode each panel colours the object's ``K x K`` cells by success rate (red 0 to
    green 1, the rate written in the cell); with random configurations each panel scatters
    the object's x-y per episode, green for success and red for failure. The dashed
    rectangle is the evaluation range.

    Returns:
        The (closed) matplotlib figure: ``len(fig.axes)`` panels plus one colour bar in grid mode.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    objects = report.workspace
    fig, axes = plt.subplots(1, len(objects), figsize=(4.5 * len(objects) + (1 if report.grid else 0), 4.8))
    axes = np.atleast_1d(axes)
    ok = np.array([r.success for r in report.results])
    mesh = None
    for ax, obj in zip(axes, objects, strict=True):
        name = obj["name"]
        (cx, cy), (sx, sy) = obj["center"], obj["size"]
        lo, hi = np.array([cx - sx / 2, cy - sy / 2]), np.array([cx + sx / 2, cy + sy / 2])
        if report.grid:
            k = report.grid
            rates = np.asarray(report.cell_success_rate, float)
            xe, ye = _cell_edges(lo[0], hi[0], k), _cell_edges(lo[1], hi[1], k)
            # pcolormesh wants rows along y: the [i, j] (x, y) table transposed.
            mesh = ax.pcolormesh(xe, ye, rates.T, cmap="RdYlGn", vmin=0.0, vmax=1.0, edgecolors="white")
            # Rates are written in cells wide enough to hold them (a 1-cm-wide range would overprint).
            labelled = min(np.diff(xe).min(), np.diff(ye).min()) >= 0.03
            for i in range(k if labelled else 0):
                for j in range(k):
                    label = "-" if np.isnan(rates[i, j]) else f"{rates[i, j]:.0%}"
                    ax.text(
                        (xe[i] + xe[i + 1]) / 2, (ye[j] + ye[j + 1]) / 2, label, ha="center", va="center", fontsize=7
                    )
            view_lo, view_hi = np.array([xe[0], ye[0]]), np.array([xe[-1], ye[-1]])
        else:
            xy = np.array([r.object_poses[name][:2] for r in report.results])
            ax.scatter(xy[~ok, 0], xy[~ok, 1], c="tab:red", marker="x", s=40, label=f"failure ({(~ok).sum()})")
            ax.scatter(xy[ok, 0], xy[ok, 1], c="tab:green", marker="o", s=40, label=f"success ({ok.sum()})")
            view_lo, view_hi = lo, hi
        ax.add_patch(Rectangle(tuple(lo), sx, sy, fill=False, ls="--", color="grey", label="evaluation range"))
        margin = 0.05
        ax.set_xlim(view_lo[0] - margin, view_hi[0] + margin)
        ax.set_ylim(view_lo[1] - margin, view_hi[1] + margin)
        ax.set_xlabel(f"{name} x (m)")
        ax.set_ylabel(f"{name} y (m)")
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=7)  # below: never over a point
    mode = f"{report.grid} x {report.grid} grid" if report.grid else "random configurations"
    fig.suptitle(
        f"{report.env_id} - {report.policy}: success {report.success_rate:.0%} of {report.episodes} ({mode})",
        fontsize=9,
    )
    if mesh is not None:
        fig.colorbar(mesh, ax=list(axes), label="success rate", shrink=0.8)
    else:
        fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return fig


def main(argv: list[str] | None = None) -> int:
    """Command line: ``evaluate.py --env ID --policy SPEC [--episodes N | --grid K] --report R.json --heatmap P``."""
    parser = argparse.ArgumentParser(
        description="Evaluate a policy in the Gym loop on fixed evaluation configurations."
    )
    parser.add_argument("--env", required=True, help="env id, e.g. DemoGen/PickCube-v0")
    parser.add_argument("--policy", required=True, help=f"one of: {_POLICY_FORMS}")
    parser.add_argument("--episodes", type=int, default=None, help="random configurations (50 by default)")
    parser.add_argument(
        "--grid", type=int, default=None, help="evaluate on a uniform K x K grid per object (K*K episodes) instead"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the configurations (the same for every policy)")
    parser.add_argument("--report", default=None, help="JSON report path")
    parser.add_argument("--heatmap", default=None, help="PNG of success per object position")
    parser.add_argument("--env-kwargs", default="{}", help="JSON dict of extra gym.make arguments")
    parser.add_argument("--max-episode-steps", type=int, default=None, help="episode limit (the task's by default)")
    parser.add_argument("--device", default=None, help="torch device for DP3 (CUDA when available)")
    parser.add_argument(
        "--yaw-offsets",
        type=float,
        nargs="+",
        default=None,
        metavar="DEG",
        help="run every configuration once per yaw offset (degrees) of all objects (out of the yaw range)",
    )
    parser.add_argument(
        "--disturb", type=int, default=None, metavar="K", help="move the first object K times per episode (ADR)"
    )
    parser.add_argument(
        "--disturb-radius", type=float, default=None, metavar="M", help="distance of each disturbance (m, 0.05)"
    )
    parser.add_argument("--obstacles", default=None, metavar="FILE", help="add these obstacles to the simulation")
    add_worker_args(parser)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    env_kwargs = env_kwargs_arg(parser, args.env_kwargs)
    registered_env_arg(parser, args.env)
    positive_arg(parser, "--episodes", args.episodes)
    positive_arg(parser, "--grid", args.grid)
    if args.grid is not None and args.episodes is not None:
        parser.error(f"--grid {args.grid} runs {args.grid**2} episodes; drop --episodes")
    non_negative_arg(parser, "--seed", args.seed)
    positive_arg(parser, "--max-episode-steps", args.max_episode_steps)
    positive_arg(parser, "--workers", args.workers)
    if args.disturb_radius is not None and args.disturb is None:
        parser.error("--disturb-radius needs --disturb K")
    protocols: list[EpisodeProtocol] = []
    try:  # the protocols check their arguments: a bad value is a one-line usage error
        if args.yaw_offsets is not None:
            protocols.append(YawOffsets(args.yaw_offsets))
        if args.disturb is not None:
            radius = {} if args.disturb_radius is None else {"radius": args.disturb_radius}
            protocols.append(Disturbances(args.disturb, **radius))
        if args.obstacles is not None:
            protocols.append(ObstacleCourse(args.obstacles))
    except ProtocolError as err:
        parser.error(str(err))

    def body() -> int:
        # Checked before the run: a report that cannot be written would lose the whole run.
        for name, out in (("--report", args.report), ("--heatmap", args.heatmap)):
            if out:
                refuse_self_overwrite(out, [args.policy.partition(":")[2] or None], name)
                check_writable(out)
        rep = evaluate(
            args.env,
            args.policy,
            args.episodes,
            args.seed,
            env_kwargs,
            args.max_episode_steps,
            args.device,
            args.report,
            args.heatmap,
            not args.no_progress,
            args.grid,
            protocols,
            args.workers,
            args.ray_address,
        )
        print(
            f"{rep.env_id} {rep.policy}: success {rep.success_rate:.1%} of {rep.episodes} episodes "
            f"({rep.seconds:.0f} s)"
        )
        for tag, rates in rep.success_by_tag.items():
            print(f"  by {tag}: " + ", ".join(f"{v} {r:.1%}" for v, r in rates.items()))
        for name, summary in rep.protocols.items():
            print(f"  {name}: {json.dumps(summary)}")
        return 0

    try:
        return run_command(body, error_status=2)
    except ValueError as err:  # a policy spec or env argument evaluate() rejects
        print(f"error: {err}", file=sys.stderr)
        return 2
