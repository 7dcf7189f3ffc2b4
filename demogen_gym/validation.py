"""In-simulation validation of generated demos: open-loop success and point-cloud fidelity.

For every generated episode the task env is reset to the episode's target configuration
and its actions are executed open-loop. Success is recorded (the paper's "failure-free"
claim, measured). At every frame the scene is also re-rendered and the synthetic cloud is
compared with it by the Chamfer distance, next to the noise floor: the Chamfer distance
between two farthest-point draws (different start points) of the same rendered scene.

Example:
    >>> report = validate_dataset("data/generated/pick_cube.zarr")  # doctest: +SKIP
    >>> report["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from tqdm import tqdm

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym import keys
from demogen_gym.dataset import DatasetInfo, DemoWriter, load_dataset
from demogen_gym.exceptions import DatasetError, DemoGenError
from demogen_gym.pointcloud import farthest_point_sample
from demogen_gym.wrappers import BackprojectDepth, CropPointCloud

__all__ = ["chamfer_distance", "validate_dataset", "main"]

_STAGE_NAMES = ("to-do", "doing", "done")


def chamfer_distance(a: NDArray[np.floating], b: NDArray[np.floating]) -> float:
    """Symmetric mean nearest-neighbour distance (m) between two clouds' xyz."""
    a, b = np.asarray(a)[:, :3], np.asarray(b)[:, :3]
    return 0.5 * float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def _stage_key(stages: NDArray[np.int8] | None, names: tuple[str, ...]) -> str:
    if stages is None:
        return "all"
    return ",".join(f"{n}={_STAGE_NAMES[int(s)]}" for n, s in zip(names, stages, strict=True))


def validate_dataset(
    path: str | Path,
    episodes: list[int] | None = None,
    chamfer_every: int = 1,
    keep_successful: str | Path | None = None,
    extra_steps: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Replay a generated dataset open-loop in its task env and measure it.

    Args:
        path: the generated dataset.
        episodes: which episodes (all by default).
        chamfer_every: compare clouds every this many frames (0 skips Chamfer).
        keep_successful: write the episodes that succeed to this new dataset.
        extra_steps: hold the last action this many steps after the recorded ones.
        progress: show a progress bar.

    Returns:
        The report: counts, success rate, Chamfer means by frame stage and per episode.
    """
    ds = load_dataset(path)
    if keys.META_TARGET_OBJECT_POSES not in ds.meta:
        raise DatasetError(f"{ds.path}: not a generated dataset (no {keys.META_TARGET_OBJECT_POSES!r})")
    names = ds.info.object_names
    kwargs = {k: v for k, v in ds.info.env_kwargs.items() if k not in ("point_labels", "terminate_on_success")}
    num_points = int(kwargs.pop("num_points", ds.data[keys.DATA_POINT_CLOUD].shape[1]))
    dbscan = kwargs.pop("dbscan", False)
    crop = kwargs.pop("crop", None)
    kwargs.pop("workspace", None)
    # Any backend: the registered id builds the task env; only its raw (depth) env is used,
    # wrapped without the sampler so that the noise floor can draw twice from one render.
    base = gym.make(ds.info.env_id, workspace="generation", terminate_on_success=False, **kwargs).unwrapped
    env = CropPointCloud(BackprojectDepth(base), *(crop or (base.task.crop.low, base.task.crop.high)))
    if dbscan:
        raise DemoGenError("validation of datasets recorded with dbscan=True is not supported yet")
    rng = np.random.default_rng(0)
    by_stage: dict[str, list[tuple[float, float]]] = defaultdict(list)
    per_episode = []
    writer = None
    if keep_successful is not None:
        writer = DemoWriter.create(keep_successful, DatasetInfo(**{**ds.info.__dict__}), overwrite=True)
        for name in (keys.ATTR_WORKSPACES, keys.ATTR_PARSE_DISTANCE, keys.ATTR_GENERATION):
            if name in ds.attrs:
                writer.set_attr(name, ds.attrs[name])
    todo = list(range(ds.num_episodes)) if episodes is None else episodes
    try:
        for i in tqdm(todo, desc="validate", unit="demo", disable=not progress):
            ep = ds.episode(i)
            target = ep.extras[keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]]
            stages = ep.step_extras.get(keys.DATA_OBJECT_STAGES.split("/", 1)[1])
            base.render_observations = bool(chamfer_every)
            obs, info = env.reset(
                seed=i, options={keys.OPT_OBJECT_POSES: dict(zip(names, target.tolist(), strict=True))}
            )
            success, chamfers = False, []
            for t in range(ep.length + extra_steps):
                # Render only the frames that are compared (the next observation is the
                # one read at the top of the following iteration).
                base.render_observations = bool(chamfer_every) and (t + 1) % chamfer_every == 0
                if chamfer_every and t < ep.length and t % chamfer_every == 0:
                    full = obs[keys.POINT_CLOUD][obs[keys.POINT_MASK].astype(bool)]
                    a = full[farthest_point_sample(full, num_points)]
                    b = full[farthest_point_sample(full, num_points, start_idx=int(rng.integers(len(full))))]
                    synth, floor = chamfer_distance(ep.point_cloud[t], a), chamfer_distance(a, b)
                    chamfers.append(synth)
                    by_stage[_stage_key(None if stages is None else stages[t], names)].append((synth, floor))
                    by_stage["all"].append((synth, floor))
                obs, _, _, _, info = env.step(ep.action[min(t, ep.length - 1)])
                success = success or bool(info[keys.IS_SUCCESS])
            per_episode.append(
                {
                    "episode": i,
                    "success": success,
                    "steps": ep.length,
                    "chamfer_mean": float(np.mean(chamfers)) if chamfers else None,
                }
            )
            if success and writer is not None:
                writer.append(ep)
    finally:
        env.close()
    wins = sum(e["success"] for e in per_episode)
    stage_table = {
        k: {
            "synthetic": float(np.mean([s for s, _ in v])),
            "noise_floor": float(np.mean([f for _, f in v])),
            "frames": len(v),
        }
        for k, v in sorted(by_stage.items())
    }
    return {
        "dataset": str(ds.path),
        "env_id": ds.info.env_id,
        "episodes": len(per_episode),
        "successes": wins,
        "success_rate": wins / max(len(per_episode), 1),
        "chamfer_m": stage_table,
        "per_episode": per_episode,
        "kept": str(keep_successful) if keep_successful else None,
    }


def summary(report: dict[str, Any]) -> str:
    """Human-readable lines of a validation report."""
    lines = [
        f"{report['env_id']}: {report['successes']}/{report['episodes']} generated demos succeed open-loop "
        f"({100 * report['success_rate']:.1f} %)"
    ]
    for stage, row in report["chamfer_m"].items():
        lines.append(
            f"  Chamfer [{stage}]: synthetic {1000 * row['synthetic']:.1f} mm vs noise floor "
            f"{1000 * row['noise_floor']:.1f} mm over {row['frames']} frames"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line of ``scripts/validate.py``."""
    parser = argparse.ArgumentParser(description="Replay generated demos open-loop in simulation and measure them.")
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--report", default=None, help="write the JSON report here")
    parser.add_argument("--keep-successful", default=None, help="write the successful episodes to this .zarr")
    parser.add_argument("--chamfer-every", type=int, default=1, help="compare clouds every k frames (0: never)")
    parser.add_argument("--episodes", type=int, default=None, help="validate only the first N episodes")
    a = parser.parse_args(argv)
    try:
        eps = list(range(a.episodes)) if a.episodes else None
        report = validate_dataset(a.dataset, eps, a.chamfer_every, a.keep_successful)
    except DemoGenError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    if a.report:
        Path(a.report).parent.mkdir(parents=True, exist_ok=True)
        Path(a.report).write_text(json.dumps(report, indent=2))
    print(summary(report))
    return 0
