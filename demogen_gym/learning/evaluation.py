"""Evaluation of any policy in the plain Gym loop, on one fixed set of object configurations.

Every policy — a DP3 checkpoint, a scripted expert, a random baseline, a stable-baselines3
model or any ``obs -> action`` callable — runs through the same ``reset`` / ``step`` loop
on the same configurations, each placed through ``reset(options={"object_poses": ...})``.
An episode succeeds when ``info["is_success"]`` is true at any step. The configurations are
either

* **random** (the default): ``episodes`` draws from the task's *evaluation* range on the
  evaluation's own seed stream (:func:`~demogen_gym.data.held_out.held_out_configurations`: never a
  reset's ``default_rng(seed)``, so no collected source lies at an evaluation configuration by
  construction), each kept clear of the ``hold_out`` sets — the configurations of the training
  data (sources within 1 cm, generated targets within 1 mm by default; ``--hold-out DATASET``
  on the command line). The first ``k`` of a larger set are the ``k`` of a smaller one; or
* **a grid** (``--grid K``, the paper's protocol): every object on a uniform ``K x K`` grid
  over its evaluation range (corners included, yaw 0, see
  :func:`~demogen_gym.generation.target_configurations.object_grid`), ``K * K`` episodes.
  For a task with several objects, episode ``(i, j)`` puts *every* object at cell ``(i, j)``
  of its own grid, so all objects move together over their ranges: the paper's heatmaps are
  one grid per object, and the product of the objects' grids (``K ** (2 * n_objects)``
  episodes, 81 for two objects at ``K = 3``, 625 at ``K = 5``) is far beyond an evaluation
  budget. The same index keeps disjoint ranges apart; an overlapping cell is an error.
  The report gives each episode its cell and the success rate per cell.

The policies — their adapters (observation history, action chunking) and the ``--policy``
forms (a DP3 checkpoint, ``module:factory``, ``sb3:ALGO:path.zip``, ``expert``, ``random``) —
are loaded by :mod:`demogen_gym.policies.loading` (re-exported here); episode protocols
(yaw offsets, disturbances, obstacles) by :mod:`demogen_gym.learning.evaluation_protocols`; the
success map is drawn by :func:`demogen_gym.learning.visualize.plot_success_map`. This module keeps
the configurations, the loop (in-process or on Ray workers), the report and the CLI.

Example:
    >>> from demogen_gym.learning.evaluation import evaluate
    >>> report = evaluate("DemoGen/PickCube-v0", "expert", episodes=5, seed=0)  # doctest: +SKIP
    >>> report.success_rate  # doctest: +SKIP
    1.0
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.data import keys
from demogen_gym.data.held_out import (
    EVALUATION_SEED,
    SOURCE_RADIUS,
    HoldOut,
    as_configurations,
    held_out_configurations,
)
from demogen_gym.distributed import actor_pool, start_ray, uses_ray
from demogen_gym.envs.task import range_name
from demogen_gym.exceptions import DatasetError, PolicySpecError, ProtocolError
from demogen_gym.learning.evaluation_protocols import (
    EpisodeProtocol,
    EvalEpisode,
)
from demogen_gym.learning.visualize import plot_success_map
from demogen_gym.policies.loading import (
    POLICY_FORMS,
    ActionChunking,
    DP3ChunkPredictor,
    LoadedPolicy,
    Policy,
    RandomPolicy,
    load_policy,
    random_policy,
)

__all__ = [
    "PolicySpecError",
    "ActionChunking",
    "DP3ChunkPredictor",
    "RandomPolicy",
    "random_policy",
    "LoadedPolicy",
    "load_policy",
    "EVALUATION_VERSION",
    "evaluation_configurations",
    "grid_configurations",
    "plan_episodes",
    "EvalEpisode",
    "EpisodeProtocol",
    "EpisodeResult",
    "EvalReport",
    "evaluate",
    "POLICY_FORMS",
    "Policy",
]


EVALUATION_VERSION = 2
"""The version of what an evaluation does (configurations, reset seeds, the loop, policy adapters).

Raise it with any change that can change an evaluation's result: a benchmark cell stores it
and is stale under another. ``tests/test_code_versions.py`` fails when the behaviour changes
under the same version. 1: configurations from ``default_rng(seed)``; 2: the held-out stream.
"""


# --- configurations -----------------------------------------------------------------------
def evaluation_configurations(
    env: gym.Env, episodes: int, seed: int, hold_out: Sequence[HoldOut] = ()
) -> list[dict[str, NDArray[np.float64]]]:
    """The fixed object configurations: ``episodes`` draws over the env's workspace, clear of ``hold_out``.

    See :func:`~demogen_gym.data.held_out.held_out_configurations`.
    """
    return held_out_configurations(env.unwrapped.workspace, episodes, seed, hold_out)


def dataset_hold_out(path: str | Path, radius: float = SOURCE_RADIUS) -> HoldOut:
    """The object configurations of a dataset's episodes (their reset poses) as a hold-out set.

    A source's episodes start where they were recorded, a generated demo's where its target
    put the objects: an evaluation clear of them evaluates no configuration trained on.

    Raises:
        DatasetError: for a dataset that cannot be read.
    """
    from demogen_gym.data.dataset import load_dataset

    ds = load_dataset(path)
    if ds.num_episodes == 0:
        raise DatasetError(f"--hold-out {path}: the dataset has no episodes, so no configurations to keep out")
    configs = np.asarray(ds.meta[keys.META_INITIAL_OBJECT_POSES], np.float64)
    return HoldOut(str(path), configs, radius, {"dataset": str(path), "episodes": int(ds.num_episodes)})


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
        hold_out: the hold-out sets the configurations were kept clear of (their records, with
            the nearest distance an episode came to each).
        version: :data:`EVALUATION_VERSION` of the code that ran it (1: reports before versions).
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
    hold_out: list[dict[str, Any]] = field(default_factory=list)
    version: int = 1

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
    asked = range_name(kwargs.pop("ranges", None), kwargs.get("workspace"))
    if asked != "evaluation":
        raise ValueError(f"evaluation runs on the 'evaluation' object ranges, got ranges={asked!r}")
    kwargs["workspace"] = "evaluation"  # the keyword every backend's entry point takes (ranges' former name)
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
    env: gym.Env,
    episodes: int,
    seed: int,
    grid: int | None,
    protocols: Sequence[EpisodeProtocol] = (),
    hold_out: Sequence[HoldOut] = (),
) -> list[EvalEpisode]:
    """The run's episodes: the random or grid configurations, rewritten by each protocol in turn.

    Configuration ``i`` resets with ``seed + i``; the protocols' plans are renumbered in order.
    """
    if grid is None:
        cells: list[tuple[int, int] | None] = [None] * episodes
        configs = evaluation_configurations(env, episodes, seed, hold_out)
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
    seed: int = EVALUATION_SEED,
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
    hold_out: Sequence[HoldOut] = (),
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
        protocols: episode protocols (:mod:`demogen_gym.learning.evaluation_protocols`), applied in order.
        workers: run the episodes on this many Ray workers (one env and policy each); the
            report is the same for any number (but for ``seconds`` and ``workers``).
        ray_address: join this Ray cluster instead of starting a local one.
        hold_out: configurations of the training data that random configurations keep clear
            of (:mod:`demogen_gym.data.held_out`; :func:`dataset_hold_out` makes one of a dataset).
            A grid is fixed: with a hold-out, a grid cell near one is an error.

    Raises:
        PolicySpecError: for an unusable policy string.
        CheckpointError: for an unusable or other-task checkpoint.
        ProtocolError: for a protocol that does not fit the env, or a hold-out that leaves no room
            (or that a grid cell lies in).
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
                plan = plan_episodes(planner, episodes, seed, grid, protocols, hold_out)
                _check_grid(planner, plan, grid, hold_out)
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
            plan = plan_episodes(runner.base, episodes, seed, grid, protocols, hold_out)
            _check_grid(runner.base, plan, grid, hold_out)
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
        hold_out=_hold_out_record(workspace, results, hold_out),
        version=EVALUATION_VERSION,
    )
    if report is not None:
        Path(report).parent.mkdir(parents=True, exist_ok=True)
        Path(report).write_text(json.dumps(out.to_json(), indent=1))
    if heatmap is not None:
        plot_success_map(out, heatmap)
    return out


def _check_grid(env: gym.Env, plan: Sequence[EvalEpisode], grid: int | None, hold_out: Sequence[HoldOut]) -> None:
    """A grid cannot move away from a hold-out: refuse one with a cell in it."""
    from demogen_gym.data.held_out import nearest_distance

    if grid is None or not hold_out:
        return
    configs = as_configurations(env.unwrapped.workspace, [e.object_poses for e in plan])
    for h in hold_out:
        near = np.flatnonzero(nearest_distance(configs, h) <= h.radius)
        if len(near):
            raise ProtocolError(
                f"grid cell {plan[near[0]].cell} lies within {h.radius * 100:g} cm of a configuration of the hold-out "
                f"{h.name!r}: a grid evaluation cannot hold it out (use random configurations)"
            )


def _hold_out_record(
    workspace: list[dict[str, Any]], results: Sequence[EpisodeResult], hold_out: Sequence[HoldOut]
) -> list[dict[str, Any]]:
    """Each hold-out's record with the nearest distance (m) any episode came to it."""
    from demogen_gym.data.held_out import nearest_distance
    from demogen_gym.geometry.workspace import Workspace

    if not hold_out:
        return []
    configs = as_configurations(Workspace.from_list(workspace), [r.object_poses for r in results])
    return [{**h.to_json(), "nearest_m": float(nearest_distance(configs, h).min())} for h in hold_out]


def _cell_rates(results: Any, k: int) -> NDArray[np.float64]:
    """``(K, K)`` success rate per grid cell, ``[i, j]`` for cell ``(i, j)``; NaN for a cell with no episode."""
    hits, runs = np.zeros((k, k)), np.zeros((k, k))
    for r in results:
        i, j = r.cell
        hits[i, j] += r.success
        runs[i, j] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        return hits / runs
