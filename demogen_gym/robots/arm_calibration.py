"""Calibration run for arm identification, at the simulator's edge.

:mod:`demogen_gym.generation.arm_identification` fits a model of where the arm really is
from executions of known target sequences. This module makes those executions in a task
env: the source demo adapted to ``n`` random configurations (the kind of motion synthesis
will have to predict), each executed open-loop from the matching reset while the EE pose is
read before every step. Nothing here is a policy rollout or a rendering: only the arm's
pose is recorded, so a run costs physics steps alone (MetaWorld, 10 runs: ~10 s).

The calibration seed must differ from the generation seed, or the model is fitted on the
very motions it will then predict (the default, 1000, is not one the benchmarks generate
with).

Usage:

    python scripts/identify_arm.py --source SOURCE.zarr --out arm.json [--n 10] [--seed 1000]
"""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.action_adaptation import arm_columns
from demogen_gym.generation.arm_identification import DEFAULT_TAPS, ArmModel, fit_arm_model
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset
from demogen_gym.generation.pipeline import GenerationConfig, generate_one, parse_source
from demogen_gym.generation.target_configurations import random_targets
from demogen_gym.robots.arm_simulation import executed_poses

__all__ = ["CALIBRATION_SEED", "calibrate_arm"]

CALIBRATION_SEED = 1000
"""Default seed of the calibration configurations (not a generation seed of the benchmarks)."""


def calibrate_arm(
    source_path: str | Path,
    n: int = 10,
    seed: int = CALIBRATION_SEED,
    taps: int = DEFAULT_TAPS,
    source_residual: bool = True,
) -> ArmModel:
    """Execute the source adapted to ``n`` random configurations and fit the arm model.

    Args:
        source_path: a source dataset (its first episode is the source, its attributes
            name the env and the parse settings).
        n: calibration executions.
        seed: seed of their configurations.
        taps: the model's look-back.
        source_residual: fit the reach of the source's residual (False: the model alone).

    Raises:
        ConfigError: for an env without a measurable EE pose.
    """
    ds = load_dataset(source_path)
    source = sources_from_dataset(ds)[0]
    cfg = GenerationConfig(
        parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]),
        parse_metric=str(ds.attrs.get(keys.ATTR_PARSE_METRIC, "centre")),
    )
    parsed = parse_source(source, cfg)
    cfg = GenerationConfig(
        parse_threshold=cfg.parse_threshold, parse_metric=cfg.parse_metric, skill_lead=parsed.analysis.lag
    )
    env_id = str(ds.attrs[keys.ATTR_ENV_ID])
    pose, _ = arm_columns(source.action_layout)
    env = gym.make(env_id, workspace="generation", terminate_on_success=False).unwrapped
    if not callable(getattr(env, "ee_pose", None)):
        env.close()
        raise ConfigError(f"{env_id}: arm identification needs an env with ee_pose(); this one has none")
    targets, observed = [], []
    try:
        for i, target in enumerate(random_targets(workspace_from_dataset(ds), n, seed=seed)):
            actions = generate_one(parsed, target, cfg).actions
            poses = dict(zip(ds.info.object_names, target.tolist(), strict=True))
            m = executed_poses(env, actions, seed + i, poses)
            a = np.asarray(actions, float)
            grip = source.action_layout.closed(a, pose.arm).astype(float)
            targets.append((a[:, pose.position], a[:, pose.quaternion], grip))
            observed.append((m[:, :3], m[:, 3:7]))
    finally:
        env.close()
    return fit_arm_model(
        targets, observed, taps=taps, source=f"{n} runs, seed {seed}", env_id=env_id, source_residual=source_residual
    )
