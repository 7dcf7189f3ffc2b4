"""Source-demonstration collection: run a scripted expert in the Gym loop, keep successes.

Example:
    >>> from demogen_gym.collect import collect
    >>> stats = collect("DemoGen/PickCube-v0", episodes=1, seed=0, out="data/source/pick_cube.zarr")  # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym import keys
from demogen_gym.cli_args import env_kwargs_arg, registered_env_arg
from demogen_gym.dataset import DatasetInfo, DemoWriter, Episode
from demogen_gym.exceptions import DemoGenError
from demogen_gym.policies import make_expert

__all__ = ["CollectStats", "collect", "record_episode", "main"]


@dataclass(frozen=True)
class CollectStats:
    """What a collection run did.

    Attributes:
        kept: successful episodes written.
        tried: episodes run.
        seeds: reset seeds of the kept episodes.
        lengths: steps of the kept episodes.
    """

    kept: int
    tried: int
    seeds: tuple[int, ...]
    lengths: tuple[int, ...]


def record_episode(
    env: gym.Env, policy: Any, seed: int, options: dict[str, Any] | None = None, extra_steps: int = 0
) -> tuple[Episode, bool]:
    """Run ``policy`` for one episode in the standard Gym loop and record it.

    Args:
        env: an env with ``point_cloud``, ``agent_pos`` and ``point_labels`` observations.
        policy: ``obs -> action`` callable (with an optional ``reset()``).
        seed: reset seed.
        options: reset options (e.g. object poses).
        extra_steps: steps to keep recording after the first success (with an env that
            does not terminate on success), so a replay does not end on the success
            threshold itself.

    Returns:
        The recorded episode (one obs-action pair per step) and whether it succeeded.
    """
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset"):
        policy.reset()
    initial = np.stack([info[keys.OBJECT_POSES][n] for n in env.unwrapped.object_names])
    clouds, agent, actions, labels = [], [], [], []
    success = False
    after = 0
    while True:
        action = np.asarray(policy(obs), dtype=np.float32)
        clouds.append(obs[keys.POINT_CLOUD])
        agent.append(obs[keys.AGENT_POS])
        labels.append(obs[keys.POINT_LABELS])
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        success = success or bool(info[keys.IS_SUCCESS])
        after += success
        if terminated or truncated or (success and after > extra_steps):
            break
    episode = Episode(
        point_cloud=np.stack(clouds),
        agent_pos=np.stack(agent),
        action=np.stack(actions),
        initial_object_poses=initial,
        first_frame_labels=labels[0],
        seed=seed,
        point_labels=np.stack(labels),
    )
    return episode, success


def collect(
    env_id: str,
    episodes: int,
    seed: int,
    out: str | Path,
    env_kwargs: dict[str, Any] | None = None,
    max_tries: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    extra_steps: int = 20,
) -> CollectStats:
    """Collect ``episodes`` successful expert demonstrations of ``env_id`` into ``out``.

    Episode ``i`` tried is reset with seed ``seed + i``; failures are dropped and counted.
    Each kept episode runs ``extra_steps`` past its first success (the expert holds).

    Raises:
        DemoGenError: if fewer than ``episodes`` succeed within ``max_tries``
            (default ``3 * episodes``); the successes found are still written.
    """
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    max_tries = max_tries or 3 * episodes
    kwargs = {**(env_kwargs or {}), "point_labels": True}
    env = gym.make(env_id, **{**kwargs, "terminate_on_success": False})
    try:
        expert = make_expert(env, env_id)
        base = env.unwrapped
        info = DatasetInfo(
            env_id=env_id,
            env_kwargs=kwargs,
            object_names=base.object_names,
            camera_intrinsics=base.camera_intrinsics,
            camera_extrinsics=base.camera_extrinsics,
            camera_resolution=(base.camera.width, base.camera.height),
        )
        writer = DemoWriter.create(out, info, overwrite=overwrite)
        # What generation needs from the task, so that it runs without the simulator.
        writer.set_attr(keys.ATTR_PARSE_DISTANCE, base.task.parse_distance)
        writer.set_attr(keys.ATTR_PARSE_METRIC, base.task.parse_metric)
        writer.set_attr(
            keys.ATTR_WORKSPACES, {w: base.task.workspace(w).to_list() for w in ("evaluation", "generation")}
        )
        kept_seeds, lengths, tried = [], [], 0
        bar = tqdm(total=episodes, desc=f"collect {env_id}", disable=not progress, unit="ep")
        while len(kept_seeds) < episodes and tried < max_tries:
            episode, success = record_episode(env, expert, seed + tried, extra_steps=extra_steps)
            tried += 1
            if success:
                writer.append(episode)
                kept_seeds.append(episode.seed)
                lengths.append(episode.length)
                bar.update(1)
            bar.set_postfix(tried=tried)
        bar.close()
        writer.set_attr(keys.ATTR_EPISODES_TRIED, tried)
    finally:
        env.close()
    stats = CollectStats(len(kept_seeds), tried, tuple(kept_seeds), tuple(lengths))
    if stats.kept < episodes:
        raise DemoGenError(
            f"{env_id}: only {stats.kept} of {episodes} episodes succeeded in {tried} tries (kept in {out})"
        )
    return stats


def main(argv: list[str] | None = None) -> int:
    """Command line: ``scripts/collect.py --env ID --episodes N --seed S --out PATH``."""
    parser = argparse.ArgumentParser(description="Record successful scripted-expert demos to a zarr dataset.")
    parser.add_argument("--env", required=True, help="env id, e.g. DemoGen/PickCube-v0")
    parser.add_argument("--episodes", type=int, default=1, help="successful episodes to keep")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode (then +1 per try)")
    parser.add_argument("--out", required=True, help="output .zarr path")
    parser.add_argument("--max-tries", type=int, default=None, help="give up after this many episodes (3x --episodes)")
    parser.add_argument(
        "--env-kwargs", default="{}", help='JSON dict for gym.make, e.g. \'{"workspace": "generation"}\''
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument("--png", default=None, help="also save a picture of the first episode here")
    args = parser.parse_args(argv)
    env_kwargs = env_kwargs_arg(parser, args.env_kwargs)
    registered_env_arg(parser, args.env)
    try:
        stats = collect(args.env, args.episodes, args.seed, args.out, env_kwargs, args.max_tries, args.overwrite)
    except DemoGenError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(
        f"{args.env}: kept {stats.kept} of {stats.tried} episodes tried (lengths {list(stats.lengths)}) -> {args.out}"
    )
    if args.png:
        from demogen_gym.visualize import plot_episode

        plot_episode(args.out, 0, args.png)
        print(f"picture -> {args.png}")
    return 0
