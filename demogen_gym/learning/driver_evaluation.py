"""Closed-loop evaluation through the driver protocol: a policy deployed as on a real robot.

:func:`evaluate_through_driver` runs a policy in a real-robot env
(:func:`~demogen_gym.envs.real_robot.make_real_robot_env`) over a
:class:`~demogen_gym.envs.sim_driver.SimDriver`, on given object configurations: before each
episode the operator arranges the scene (:meth:`SimDriver.arrange`, the configuration and its
reset seed), the policy sees only what the env returns, and success is the benchmark's signal
(:meth:`SimDriver.benchmark_state`), which nothing on the policy's side reads. The episodes,
their reset seeds and the per-episode reseeding of the policy are those of
:func:`demogen_gym.learning.evaluation.evaluate`, so a column evaluated here is paired with the ones
evaluated in the simulator's task env.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data.held_out import HoldOut, as_configurations, nearest_distance
from demogen_gym.envs.sim_driver import SensorFaults, SimDriver
from demogen_gym.learning.evaluation import EpisodeResult

__all__ = ["DriverReport", "evaluate_through_driver"]


@dataclass
class DriverReport:
    """What :func:`evaluate_through_driver` measured (the fields a benchmark cell reads, as an EvalReport has)."""

    episodes: int
    success_rate: float
    results: list[EpisodeResult]
    seconds: float
    hold_out: list[dict[str, Any]] = field(default_factory=list)


def evaluate_through_driver(
    env_id: str,
    policy: str,
    configurations: Sequence[Mapping[str, NDArray[np.float64]]],
    seed: int,
    max_episode_steps: int,
    faults: SensorFaults | None = None,
    hold_out: Sequence[HoldOut] = (),
    device: str | None = None,
) -> DriverReport:
    """Run ``policy`` closed loop through ``RealRobotEnv(SimDriver(env_id))`` on each configuration.

    Args:
        env_id: the simulated task behind the driver.
        policy: a ``--policy`` string (:func:`~demogen_gym.policies.loading.load_policy`: a DP3
            checkpoint, ``expert`` is not one: it would read the simulator).
        configurations: the object poses of each episode (episode ``i`` resets with ``seed + i``).
        seed: the first reset seed, and the policy's noise seed (reseeded with each episode's).
        max_episode_steps: steps before an episode counts as failed.
        faults: the driver's sensor and control faults.
        hold_out: recorded with the nearest distance any configuration came to them.
        device: torch device of a DP3 checkpoint.
    """
    from demogen_gym.envs.real_robot import make_real_robot_env
    from demogen_gym.policies.loading import load_policy

    t0 = time.perf_counter()
    driver = SimDriver(env_id, faults, seed=seed)
    results: list[EpisodeResult] = []
    try:
        driver.reset()
        env = make_real_robot_env(driver, **driver.env_kwargs(), terminate_on_success=False)
        loaded = load_policy(policy, env, seed, device)
        stacked, act = loaded.env, loaded.policy
        for i, poses in enumerate(configurations):
            episode_seed = seed + i
            driver.arrange(episode_seed, poses)
            obs, _ = stacked.reset(seed=episode_seed)
            if hasattr(act, "reset"):
                act.reset()
            if hasattr(act, "reseed"):
                act.reseed(episode_seed)
            first = None
            steps = 0
            for steps in range(1, max_episode_steps + 1):  # noqa: B007 (the count is the result)
                obs, _, terminated, truncated, _ = stacked.step(act(obs))
                if driver.benchmark_state()["is_success"]:
                    first = steps
                    break
                if terminated or truncated:
                    break
            results.append(
                EpisodeResult(
                    {k: np.asarray(v).tolist() for k, v in poses.items()},
                    first is not None,
                    steps,
                    first,
                    seed=episode_seed,
                )
            )
        env.close()
    finally:
        driver.close()
    record = []
    if hold_out:
        workspace = driver.task.workspace("evaluation")
        configs = as_configurations(workspace, [r.object_poses for r in results])
        record = [{**h.to_json(), "nearest_m": float(nearest_distance(configs, h).min())} for h in hold_out]
    n = len(results)
    return DriverReport(n, sum(r.success for r in results) / max(n, 1), results, time.perf_counter() - t0, record)
