"""Source-demonstration collection: run a scripted expert in the Gym loop, keep successes.

Example:
    >>> from demogen_gym.experts.collect import collect
    >>> stats = collect("DemoGen/PickCube-v0", episodes=1, seed=0, out="data/source/pick_cube.zarr")  # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.data.layout import SINGLE_ARM
from demogen_gym.exceptions import DatasetError, DemoGenError
from demogen_gym.experts import make_expert

__all__ = ["CollectStats", "collect", "record_episode"]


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

    An ``out`` left by a killed run of the same arguments is resumed: the tries after its
    last kept episode are run again (the expert and the env are deterministic in the
    seed), so the finished dataset equals that of an uninterrupted run.

    Raises:
        DemoGenError: if fewer than ``episodes`` succeed within ``max_tries``
            (default ``3 * episodes``); the successes found are still written. Also for an
            ``out`` made by different arguments (without ``overwrite``).
    """
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    if max_tries is not None and max_tries <= 0:
        raise ValueError(f"max_tries must be positive, got {max_tries}")
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    max_tries = max_tries or 3 * episodes
    kwargs = {**(env_kwargs or {}), "point_labels": True}
    out = Path(out)
    identity = {
        "env_id": env_id,
        "env_kwargs": kwargs,
        "episodes": episodes,
        "seed": seed,
        "max_tries": max_tries,
        "extra_steps": extra_steps,
    }
    writer = None
    if out.exists() and not overwrite:
        writer = DemoWriter.open(out)  # checks the lock and the committed part before the env starts
        previous = load_dataset(out, repair=True).attrs.get(keys.ATTR_COLLECTION)
        if previous != identity:
            writer.close()
            raise DatasetError(
                f"{out}: exists and was made by a different collection ({previous}); use --overwrite or another --out"
            )
    env = gym.make(env_id, **{**kwargs, "terminate_on_success": False})
    try:
        expert = make_expert(env, env_id)
        base = env.unwrapped
        if writer is None:
            info = DatasetInfo(
                env_id=env_id,
                env_kwargs=kwargs,
                object_names=base.object_names,
                camera_intrinsics=base.camera_intrinsics,
                camera_extrinsics=base.camera_extrinsics,
                camera_resolution=(base.camera.width, base.camera.height),
                # An env whose actions / proprio are not the 8-D single-arm layout says so.
                action_layout=getattr(base, "action_layout", SINGLE_ARM),
                agent_pos_layout=getattr(base, "agent_pos_layout", SINGLE_ARM),
            )
            # What generation needs from the task, so that it runs without the simulator; set
            # before the dataset appears, so that a resumed run always finds them.
            attrs = {
                keys.ATTR_PARSE_DISTANCE: base.task.parse_distance,
                keys.ATTR_PARSE_METRIC: base.task.parse_metric,
                keys.ATTR_WORKSPACES: {w: base.task.workspace(w).to_list() for w in ("evaluation", "generation")},
                keys.ATTR_COLLECTION: identity,
            }
            writer = DemoWriter.create(out, info, overwrite=overwrite, attrs=attrs)
        done = load_dataset(out, repair=True)
        kept_seeds = [int(s) for s in done.meta.get(keys.META_EPISODE_SEEDS, [])][: writer.num_episodes]
        lengths = [int(n) for n in np.diff(np.concatenate([[0], done.episode_ends]))]
        tried = kept_seeds[-1] - seed + 1 if kept_seeds else 0
        bar = tqdm(total=episodes, initial=len(kept_seeds), desc=f"collect {env_id}", disable=not progress, unit="ep")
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
        if writer is not None:
            writer.close()
    stats = CollectStats(len(kept_seeds), tried, tuple(kept_seeds), tuple(lengths))
    if stats.kept < episodes:
        raise DemoGenError(
            f"{env_id}: only {stats.kept} of {episodes} episodes succeeded in {tried} tries (kept in {out})"
        )
    return stats


PICTURE_SUFFIXES = (".png", ".jpg", ".jpeg", ".pdf", ".svg")
"""What ``--png`` may be named (the formats the picture is written in, by its suffix)."""
