"""In-simulation validation of generated demos: open-loop success and point-cloud fidelity.

For every generated episode the task env is reset to the episode's target configuration
and its actions are executed open-loop. Success is recorded (the paper's "failure-free"
claim, measured). At the compared frames the scene is also re-rendered and each synthetic
cloud is compared with it by the Chamfer distance, next to two floors:

* the **one-step floor** — Chamfer between the re-rendered clouds of consecutive frames of
  the same replay: how much the scene itself changes in one control step. A synthetic
  cloud one step "out of phase" with the real one is off by this much, so the ratio
  synthetic / one-step floor says how many control steps of motion the synthesis error is
  worth (≤ 1.5 is the goal);
* the **sampling floor** — Chamfer between two farthest-point draws (different start
  points) of one render: the noise of the sampler alone. It exists only where the crop
  holds more points than are sampled; with fewer, both draws return every point (repeated)
  and the floor would read 0, so those frames report it as not available (None) instead.

Other synthetic versions of the same demos (e.g. camera-aware synthesis) are compared
against the very same re-render with ``alternatives``.

Example:
    >>> report = validate_dataset("data/generated/pick_cube.zarr")  # doctest: +SKIP
    >>> report["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

from collections import defaultdict
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from tqdm import tqdm

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.data.safe_io import refuse_self_overwrite
from demogen_gym.distributed import actor_pool, start_ray, uses_ray
from demogen_gym.exceptions import DatasetError, DemoGenError
from demogen_gym.geometry.pointcloud import farthest_point_sample
from demogen_gym.geometry.workspace import Workspace
from demogen_gym.wrappers import BackprojectDepth, CropPointCloud

__all__ = ["chamfer_distance", "validate_dataset"]

_STAGE_NAMES = ("to-do", "doing", "done")


def chamfer_distance(a: NDArray[np.floating], b: NDArray[np.floating]) -> float:
    """Symmetric mean nearest-neighbour distance (m) between two clouds' xyz."""
    a, b = np.asarray(a)[:, :3], np.asarray(b)[:, :3]
    return 0.5 * float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def _stage_key(stages: NDArray[np.int8] | None, names: tuple[str, ...]) -> str:
    if stages is None:
        return "all"
    return ",".join(f"{n}={_STAGE_NAMES[int(s)]}" for n, s in zip(names, stages, strict=True))


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _stage_row(rows: list[dict[str, float | None]], names: tuple[str, ...]) -> dict[str, Any]:
    """Means over a stage's compared frames, with the floors and the ratio to the one-step floor."""
    out: dict[str, Any] = {"frames": len(rows)}
    for name in names:
        out[name] = _mean([r[name] for r in rows if r.get(name) is not None])
    sampling = [r["sampling_floor"] for r in rows if r["sampling_floor"] is not None]
    out["sampling_floor"] = _mean(sampling)
    out["sampling_floor_frames"] = len(sampling)
    out["one_step_floor"] = _mean([r["one_step_floor"] for r in rows if r["one_step_floor"] is not None])
    out["noise_floor"] = out["sampling_floor"]  # the name of earlier reports
    for name in names:
        step = out["one_step_floor"]
        out[f"{name}_over_one_step"] = out[name] / step if out[name] is not None and step else None
    return out


class _EpisodeValidator:
    """One long-lived task env replaying episodes of a dataset (in-process, or as a Ray actor)."""

    def __init__(
        self, path: str | Path, alternatives: dict[str, str | Path], chamfer_every: int, extra_steps: int
    ) -> None:
        self.ds = load_dataset(path)
        self.others = {name: load_dataset(p) for name, p in alternatives.items()}
        self.chamfer_every, self.extra_steps = chamfer_every, extra_steps
        ds = self.ds
        kwargs = {k: v for k, v in ds.info.env_kwargs.items() if k not in ("point_labels", "terminate_on_success")}
        self.num_points = int(kwargs.pop("num_points", ds.data[keys.DATA_POINT_CLOUD].shape[1]))
        dbscan = kwargs.pop("dbscan", False)
        crop = kwargs.pop("crop", None)
        kwargs.pop("workspace", None)
        kwargs.pop("ranges", None)  # replayed on the generation ranges (below), whatever the source used
        if dbscan:
            raise DemoGenError("validation of datasets recorded with dbscan=True is not supported yet")
        self.obstacles = ds.attrs.get(keys.ATTR_OBSTACLES)
        if self.obstacles:  # demos planned around obstacles are replayed with them in the sim
            kwargs["obstacles"] = self.obstacles
        # Any backend: the registered id builds the task env; only its raw (depth) env is used,
        # wrapped without the sampler so that the noise floor can draw twice from one render.
        self.base = gym.make(ds.info.env_id, workspace="generation", terminate_on_success=False, **kwargs).unwrapped
        self.env = CropPointCloud(
            BackprojectDepth(self.base), *(crop or (self.base.task.crop.low, self.base.task.crop.high))
        )
        # The range the targets were drawn from, as stored with the dataset (generate.py
        # writes the one its config's object_yaw widened); the env's own default is used
        # only for datasets that carry none.
        stored = ds.attrs.get(keys.ATTR_WORKSPACES, {}).get("generation")
        self.workspace = Workspace.from_list(stored) if stored else None

    def close(self) -> None:
        """Close the env."""
        self.env.close()

    def run(self, i: int) -> dict[str, Any]:
        """Replay episode ``i``: its per-episode row, its compared frames' rows by stage, its success."""
        ds, base, env, num_points = self.ds, self.base, self.env, self.num_points
        names = ds.info.object_names
        ep = ds.episode(i)
        alt_eps = {name: other.episode(i) for name, other in self.others.items()}
        target = ep.extras[keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]]
        stages = ep.step_extras.get(keys.DATA_OBJECT_STAGES.split("/", 1)[1])
        # ADR demos: each stored disturbance is re-created in the sim (frame f is the first
        # observation showing the object moved: it moves after observation f - 1 is taken).
        moves: dict[int, list[tuple[str, NDArray[np.float64]]]] = defaultdict(list)
        disturbances = ep.extras.get(keys.META_DISTURBANCES.split("/", 1)[1], np.zeros((0, 10)))
        for row in disturbances:
            moves[int(row[1]) - 1].append((names[int(row[2])], np.asarray(row[3:10], np.float64)))
        # The sampling floor's draws are seeded per episode: a report does not depend on how
        # the episodes were split among workers.
        rng = np.random.default_rng([0, i])

        def compared_frame(t: int, length: int = ep.length) -> bool:
            return bool(self.chamfer_every) and t < length and t % self.chamfer_every == 0

        # Render the compared frames and the ones just before them (the one-step floor).
        base.render_observations = compared_frame(0) or compared_frame(1)
        poses = dict(zip(names, target.tolist(), strict=True))
        options: dict[str, Any] = {keys.OPT_OBJECT_POSES: poses}
        if self.workspace is not None:
            self.workspace.validate(poses)  # held to the stored range; the env checks them only for being physical
            options[keys.OPT_CHECK_RANGE] = False
        obs, info = env.reset(seed=i, options=options)
        success, chamfers, previous, rows, contacts = False, [], None, [], 0
        for t in range(ep.length + self.extra_steps):
            # Render only what is compared (the next observation is the one read at the
            # top of the following iteration).
            base.render_observations = compared_frame(t + 1) or compared_frame(t + 2)
            current = None
            if compared_frame(t) or compared_frame(t + 1):
                full = obs[keys.POINT_CLOUD][obs[keys.POINT_MASK].astype(bool)]
                current = full[farthest_point_sample(full, num_points)]
            if compared_frame(t):
                row: dict[str, float | None] = {"synthetic": chamfer_distance(ep.point_cloud[t], current)}
                for name, alt in alt_eps.items():
                    row[name] = chamfer_distance(alt.point_cloud[t], current)
                if len(full) > num_points:
                    start = int(rng.integers(len(full)))
                    other = full[farthest_point_sample(full, num_points, start_idx=start)]
                    row["sampling_floor"] = chamfer_distance(current, other)
                else:
                    row["sampling_floor"] = None
                row["one_step_floor"] = None if previous is None else chamfer_distance(previous, current)
                chamfers.append(row["synthetic"])
                rows.append((_stage_key(None if stages is None else stages[t], names), row))
            previous = current
            for name, pose in moves.get(t, ()):
                base.move_object(name, pose)
            obs, _, _, _, info = env.step(ep.action[min(t, ep.length - 1)])
            success = success or bool(info[keys.IS_SUCCESS])
            contacts += int(info.get(keys.INFO_OBSTACLE_CONTACTS, 0))
        episode = {
            "episode": i,
            "success": success,
            "steps": ep.length,
            "chamfer_mean": float(np.mean(chamfers)) if chamfers else None,
            "obstacle_contacts": contacts,
            "disturbances": len(disturbances),
        }
        return {"episode": episode, "rows": rows}


def validate_dataset(
    path: str | Path,
    episodes: list[int] | None = None,
    chamfer_every: int = 1,
    keep_successful: str | Path | None = None,
    extra_steps: int = 0,
    progress: bool = True,
    alternatives: dict[str, str | Path] | None = None,
    workers: int = 1,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Replay a generated dataset open-loop in its task env and measure it.

    Args:
        path: the generated dataset.
        episodes: which episodes (all by default).
        chamfer_every: compare clouds every this many frames (0 skips Chamfer).
        keep_successful: write the episodes that succeed to this new dataset.
        extra_steps: hold the last action this many steps after the recorded ones.
        progress: show a progress bar.
        alternatives: other synthetic versions of the same demos (same actions, e.g. made
            with another ``visibility``) by name; their clouds are compared with the same
            re-render and reported next to ``synthetic``.
        workers: replay on this many Ray actors, one long-lived env each (>1 needs the ray
            extra); the report is the same for any number (episodes merged in order). On a
            cluster the dataset paths must be readable by every node.
        ray_address: join this Ray cluster instead of starting a local one.

    Returns:
        The report: counts, success rate, Chamfer means (synthetic, alternatives, floors,
        ratios to the one-step floor) by frame stage, and per episode.

    The ``keep_successful`` output is built from scratch by every call (a killed call
    leaves at most a partial one, which the same call run again replaces by the full one).

    Raises:
        DatasetError: for a source or empty dataset, episode indices past the end, or
            alternatives that are not the same demos.
        SelfOverwriteError: ``keep_successful`` is the dataset or an alternative.
    """
    if keep_successful is not None:
        refuse_self_overwrite(keep_successful, [path, *(alternatives or {}).values()], "--keep-successful output")
    if chamfer_every < 0:
        raise DemoGenError(f"chamfer_every must be non-negative, got {chamfer_every}")
    if workers <= 0:
        raise DemoGenError(f"workers must be positive, got {workers}")
    if uses_ray(workers, ray_address):
        start_ray(workers, ray_address)  # a missing extra is said before any work
    ds = load_dataset(path)
    if ds.num_episodes == 0:
        raise DatasetError(f"{ds.path}: the dataset has no episodes to validate")
    bad = [i for i in (episodes or []) if not 0 <= i < ds.num_episodes]
    if bad:
        raise DatasetError(f"{ds.path}: episode {bad[0]} is past the end (the dataset has {ds.num_episodes} episodes)")
    if keys.META_TARGET_OBJECT_POSES not in ds.meta:
        raise DatasetError(f"{ds.path}: not a generated dataset (no {keys.META_TARGET_OBJECT_POSES!r})")
    if ds.info.env_kwargs.get("dbscan", False):
        raise DemoGenError("validation of datasets recorded with dbscan=True is not supported yet")
    others = {name: load_dataset(p) for name, p in (alternatives or {}).items()}
    for name, other in others.items():
        if other.num_episodes != ds.num_episodes:
            raise DatasetError(
                f"{other.path}: alternative {name!r} has {other.num_episodes} episodes, {ds.path} has {ds.num_episodes}"
            )
    compared = ("synthetic", *others)
    todo = list(range(ds.num_episodes)) if episodes is None else episodes
    for i in todo:  # checked before any replay (a worker's error would arrive wrapped by Ray)
        ep = ds.episode(i)
        for other in others.values():
            alt = other.episode(i)
            if alt.length != ep.length or not np.array_equal(alt.action, ep.action):
                raise DatasetError(f"{other.path}: episode {i} is not the same demo as in {ds.path}")
    by_stage: dict[str, list[dict[str, float | None]]] = defaultdict(list)
    per_episode = []
    writer = None
    if keep_successful is not None:
        writer = DemoWriter.create_like(keep_successful, ds)
    init = (str(path), dict(alternatives or {}), chamfer_every, extra_steps)
    try:
        with ExitStack() as stack:
            if uses_ray(workers, ray_address):
                pool = stack.enter_context(actor_pool(_EpisodeValidator, workers, ray_address, init))
                # ActorPool.map returns the episodes' results in their order.
                results = pool.map(lambda actor, i: actor.run.remote(i), todo)
            else:
                validator = _EpisodeValidator(*init)
                stack.callback(validator.close)
                results = (validator.run(i) for i in todo)
            for i, result in tqdm(
                zip(todo, results, strict=True), total=len(todo), desc="validate", unit="demo", disable=not progress
            ):
                for key, row in result["rows"]:
                    by_stage[key].append(row)
                    by_stage["all"].append(row)
                per_episode.append(result["episode"])
                if result["episode"]["success"] and writer is not None:
                    writer.append(ds.episode(i))
    finally:
        if writer is not None:
            writer.close()
    wins = sum(e["success"] for e in per_episode)
    stage_table = {k: _stage_row(v, compared) for k, v in sorted(by_stage.items())}
    return {
        "dataset": str(ds.path),
        "env_id": ds.info.env_id,
        "episodes": len(per_episode),
        "successes": wins,
        "success_rate": wins / max(len(per_episode), 1),
        "disturbed_episodes": sum(e["disturbances"] > 0 for e in per_episode),
        "disturbed_successes": sum(e["success"] for e in per_episode if e["disturbances"] > 0),
        "chamfer_m": stage_table,
        "obstacles": ds.attrs.get(keys.ATTR_OBSTACLES) or None,
        # Step-contacts of the robot or an object with an obstacle, summed over the replays.
        "obstacle_contacts": sum(e["obstacle_contacts"] for e in per_episode),
        "episodes_with_obstacle_contacts": sum(e["obstacle_contacts"] > 0 for e in per_episode),
        "per_episode": per_episode,
        "kept": str(keep_successful) if keep_successful else None,
    }


def summary(report: dict[str, Any]) -> str:
    """Human-readable lines of a validation report."""
    lines = [
        f"{report['env_id']}: {report['successes']}/{report['episodes']} generated demos succeed open-loop "
        f"({100 * report['success_rate']:.1f} %)"
    ]
    if report.get("obstacles"):
        lines.append(
            f"  obstacle contacts: {report['obstacle_contacts']} (in {report['episodes_with_obstacle_contacts']}/"
            f"{report['episodes']} episodes), replayed with {len(report['obstacles'])} obstacle(s)"
        )
    for stage, row in report["chamfer_m"].items():
        sampling = "n/a (crop <= sampled points)" if row["sampling_floor"] is None else _mm(row["sampling_floor"])
        lines.append(
            f"  Chamfer [{stage}]: synthetic {_mm(row['synthetic'])} = {_ratio(row['synthetic_over_one_step'])} "
            f"the one-step floor {_mm(row['one_step_floor'])}; sampling floor {sampling}; {row['frames']} frames"
        )
    return "\n".join(lines)


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{1000 * value:.1f} mm"


def _ratio(value: float | None) -> str:
    return "n/a x" if value is None else f"{value:.2f}x"
