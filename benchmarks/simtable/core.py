"""Plan, identities, data cache, cell files and the running of cells for the simulated DP3 table.

Three places, on purpose apart:

* **results** (``benchmarks/results/sim_table/<mode>/<Task>/<setting>_seed<k>_<budget>.json``,
  committed): one small JSON file per finished cell (success counts, per-episode successes,
  budget, config hash, commit, wall time, the dataset's size and, for DemoGen cells, the
  generation seconds). A file is written atomically once the evaluation is done; a rerun skips
  every cell whose file exists with the plan's config hash, so the table fills over many runs
  and machines.
* **data** (``data/sim_table/<Task>/``, not in git): the sources and generated datasets, each
  named by the hash of what it depends on and regenerated deterministically from seeds.
* **runs** (``runs/sim_table/<mode>/<Task>/<cell>/``, not in git): checkpoint, training log
  and evaluation report. A finished training is reused if its evaluation was interrupted;
  a cell killed during training resumes it from the cell's last periodic ``ckpt.pt``
  (:func:`demogen_gym.learning.training.train` resumes a partial run with the same arguments), losing
  at most a tenth of its training.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import math
import multiprocessing
import os
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.data import keys
from demogen_gym.robots.arm_calibration import CALIBRATION_SEED, calibrate_arm
from demogen_gym.experts.collect import collect
from demogen_gym.data.dataset import DemoDataset, load_dataset
from demogen_gym.distributed import start_ray, uses_ray
from demogen_gym.envs.robosuite_env import ROBOSUITE_TASKS
from demogen_gym.envs.sim_driver import SensorFaults
from demogen_gym.envs.tasks import TASKS, task_class
from demogen_gym.learning.evaluation import EVALUATION_VERSION, dataset_hold_out, evaluate
from demogen_gym.exceptions import DatasetError, DemoGenError, ProtocolError
from demogen_gym.generation.arm_identification import save_arm_model
from demogen_gym.cli.generate import GenerateArgs, run_generation
from demogen_gym.generation.pipeline import GenerationConfig
from demogen_gym.generation.target_configurations import random_targets
from demogen_gym.data.held_out import (
    EVALUATION_SEED,
    SOURCE_RADIUS,
    TARGET_RADIUS,
    HoldOut,
    as_configurations,
    configurations_digest,
    held_out_configurations,
    nearest_distance,
    reset_configurations,
)
from demogen_gym.policies.dp3 import DP3Config, get_config
from demogen_gym.learning.training import TRAINING_VERSION, train
from demogen_gym.learning.validation import validate_dataset
from demogen_gym.geometry.workspace import Workspace

BENCHMARKS = Path(__file__).resolve().parents[1]
REPO = BENCHMARKS.parent
RESULTS_DIR = BENCHMARKS / "results" / "sim_table"
DATA_DIR = REPO / "data" / "sim_table"
RUNS_DIR = REPO / "runs" / "sim_table"
RECORDING_VERSION = 2
"""The version of the recordings through the driver (the env's observations, the clicks, the operator, the parse).

2: one click on each visible part of an object (``operator_clicks``), the labels' scene reaching below
the safety box to the table, the task's parse threshold and metric stated with the recording, and
:data:`EXTRA_STEPS` recorded after success."""
EXTRA_STEPS = 20
"""Steps recorded through the driver after the operator's "done" (collect()'s default for the sim sources)."""
MANIFEST = "data.json"
"""Per task, beside the cell files: the committed manifest of the data the cells were trained on."""

SETTINGS: tuple[str, ...] = (
    "source1",
    "demogen_published",
    "demogen",
    "demogen_twin",
    "demogen_recipe",
    "sources10",
    "sources25",
    "demogen_simarm",
    "demogen_camera",
    "demogen_response",
    "demogen_arm",
    "demogen_recipe_noisy",
    "sources25_noisy",
)
HEADLINE: tuple[str, ...] = SETTINGS[:8]
"""The headline table's columns (a run without ``--settings``); the other variants run on request."""
ORACLE: frozenset[str] = frozenset({"demogen_simarm"})
"""Columns that read the evaluation simulator itself (an exact twin of its arm): shown, marked, never in a goal."""
LABELS = {
    "source1": "1 source",
    "demogen_published": "DemoGen as published (1 source)",
    "demogen": "DemoGen, project defaults (1 source)",
    "demogen_twin": "DemoGen, fitted twin (1 source)",
    "demogen_recipe": "DemoGen, real-robot recipe (1 source)",
    "demogen_recipe_noisy": "DemoGen, real-robot recipe, noisy driver (1 source)",
    "sources25_noisy": "25 sources, noisy driver",
    "demogen_camera": "DemoGen camera-aware (1 source)",
    "demogen_response": "DemoGen response orientation (1 source)",
    "demogen_arm": "DemoGen identified arm (1 source)",
    "demogen_simarm": "DemoGen exact twin, oracle (1 source)",
    "sources10": "10 sources",
    "sources25": "25 sources",
}
# Which dataset each setting trains on.
SETTING_DATA = {
    "source1": "source_1",
    "demogen_published": "generated_published",
    "demogen": "generated_ok",
    "demogen_twin": "generated_twin_ok",
    "demogen_recipe": "generated_recipe",
    "demogen_recipe_noisy": "generated_recipe_noisy",
    "sources25_noisy": "sources_25_noisy",
    "demogen_camera": "generated_camera_ok",
    "demogen_response": "generated_response_ok",
    "demogen_arm": "generated_arm_ok",
    "demogen_simarm": "generated_simarm_ok",
    "sources10": "sources_10",
    "sources25": "sources_25",
}
# The datasets whose size sets a min_epochs budget: every headline column's, whichever settings a run has, so that
# a run of `--settings sources25` gives its cells the budget (and identity) of a run of every column; a table filled
# over several runs must not mix budgets. The oracle and the optional variants are left out: they hold the plain
# DemoGen demos with other observations (the same actions), so the budget does not wait for them.
VARIANTS = (
    "demogen_recipe",
    "demogen_camera",
    "demogen_response",
    "demogen_arm",
    "demogen_simarm",
    "demogen_recipe_noisy",
    "sources25_noisy",
)
EPOCH_DATASETS: tuple[str, ...] = tuple(SETTING_DATA[s] for s in HEADLINE if s not in VARIANTS)
# The paper's synthesis and timing (Xue et al., 2025): every transformed point kept, no tracking model (the
# observed EE pose is the commanded one moved rigidly), no settle frames before a skill, no lead-in of the
# skill's approach, and no filtering of the generated demos by replay. What stays different is listed in the
# report (the motion planner's interpolation, the point-cloud cropping and sampling of the envs).
PUBLISHED: dict[str, Any] = {"visibility": "none", "tracking_lag": 0, "settle_steps": 0, "skill_lead": 0}
# The fitted twin: the robot's arm simulated with a model started wrong, as a user's model of their robot would
# be, and fitted back from the one source (arm_simulation.fit_twin fits the weld's time constant and the joint
# damping, of those the model has; the masses stay wrong, which no fit from the source's poses recovers).
# robosuite's arms have no mocap weld (a torque-driven arm): there the start is wrong in damping and masses only.
WRONG_TWIN = {"weld_time_constant": 2.0, "joint_damping": 0.5, "body_masses": 1.25}
# The generation config of each DemoGen dataset: GenerationConfig.visibility ("none": the paper's synthesis,
# every transformed point kept; "camera": only what the camera would see from its viewpoint) and, where not
# the paper's, GenerationConfig.ee_orientation ("response": the targets' orientation, without the source's
# wobble) and ARM_IDENTIFICATION: the EE pose predicted by an arm model fitted to a calibration run (calibrate_arm:
# the source adapted to `runs` configurations of `seed`, executed open-loop, with the source's residual added
# back within its fitted reach; the model file is made per task beside the data and handed to the generation as
# its arm_model); and arm_simulation: the EE pose of a simulated arm executing the targets without the scene
# (demogen_gym.robots.arm_simulation), the source's residual added back: the evaluation simulator's own arm (the
# oracle) or the wrong twin fitted from the source.
ARM_IDENTIFICATION = "arm_identification"
TWIN = "twin"  # a config key of this module: the wrong twin's table, resolved per task (see generation_config)
SYNTHESIS: dict[str, dict[str, Any]] = {
    "generated_published": dict(PUBLISHED),
    "generated_ok": {"visibility": "none"},
    "generated_twin_ok": {"visibility": "none", TWIN: True},
    "generated_camera_ok": {"visibility": "camera"},
    "generated_response_ok": {"visibility": "none", "ee_orientation": "response"},
    "generated_arm_ok": {
        "visibility": "none",
        ARM_IDENTIFICATION: {"runs": 10, "seed": CALIBRATION_SEED, "source_residual": True},
    },
    "generated_simarm_ok": {"visibility": "none", "arm_simulation": True},
}
UNFILTERED = frozenset({"generated_published", "generated_recipe", "generated_recipe_noisy"})
"""DemoGen datasets trained on as generated (the paper keeps every demo; a real robot has no simulator to replay
on); the others keep what succeeds on replay."""
# The real-robot recipe (issue 33): the one source recorded through RealRobotEnv(SimDriver) (the scripted expert as
# the operator, first-frame labels from one click on each visible part of an object, the parse the user states),
# the fitted twin's synthesis, every generated demo kept, and the policy evaluated closed loop through the same
# driver. Nothing of it reads the simulator's labels, object poses or success (tests/test_driver_recording.py).
NOISY_FAULTS = SensorFaults(
    depth_noise=0.002, missing=0.02, flying=0.2, extrinsic_mm=2.0, extrinsic_deg=0.5, latency=1, drop=0.05
)
"""The noisy driver: 2 mm depth noise at 1 m, 2 % holes, a fifth of edge pixels flying, the camera's calibration
2 mm and 0.5 degrees off, one control period of latency, 5 % of frames not renewed. Its recipe fits the twin's
latency too (``fit_latency``): without it the fitted twin (PickCube: weld x1.22, damping x0.94, 3.7 mm mean)
rests 6 mm from the source's first pose and the generation refuses (measured)."""
FIT_LATENCY = 3
"""The most control periods of latency the noisy recipe's twin fit tries."""
RECIPES: dict[str, SensorFaults] = {"generated_recipe": SensorFaults(), "generated_recipe_noisy": NOISY_FAULTS}
"""The recipe's datasets and the faults of the driver their source is recorded through."""
DRIVER_SOURCES: dict[str, tuple[int, SensorFaults]] = {"sources_25_noisy": (25, NOISY_FAULTS)}
"""Expert sources recorded through the driver: how many, and the driver's faults."""
SETTING_FAULTS: dict[str, SensorFaults] = {
    "demogen_recipe": SensorFaults(),
    "demogen_recipe_noisy": NOISY_FAULTS,
    "sources25_noisy": NOISY_FAULTS,
}
"""Columns evaluated closed loop through RealRobotEnv(SimDriver(faults)) (the same configurations and reset seeds)."""
DRIVER_EVALUATED = frozenset(SETTING_FAULTS)
DATASETS: tuple[str, ...] = (
    "source_1",
    "generated_published",
    "generated_ok",
    "generated_twin_ok",
    "generated_recipe",
    "generated_camera_ok",
    "generated_response_ok",
    "generated_arm_ok",
    "generated_simarm_ok",
    "generated_recipe_noisy",
    "sources_10",
    "sources_25",
    "sources_25_noisy",
)
# DemoGen (Xue et al., 2025), DP3 on the 8 simulated tasks: max/avg success (%) over 3 seeds, averaged over
# tasks. The paper's DemoGen is its published method; it has no number for this project's variants.
PAPER: dict[str, tuple[int, int] | None] = {s: None for s in SETTINGS} | {
    "source1": (16, 13),
    "demogen_published": (91, 88),
    "sources10": (70, 68),
    "sources25": (94, 91),
}
METAWORLD_TASKS: tuple[str, ...] = tuple(TASKS)
ROBOSUITE: tuple[str, ...] = tuple(ROBOSUITE_TASKS)
ALL_TASKS: tuple[str, ...] = METAWORLD_TASKS + ROBOSUITE
QUICK_TASKS = ("DemoGen/PickCube-v0", "DemoGen/StackCube-v0", "DemoGen/HandlePress-v0")
# The budget study: a one-object and a two-object task, budgets doubling around the quick table's 30k.
STUDY_TASKS = ("DemoGen/PickCube-v0", "DemoGen/StackCube-v0")
STUDY_BUDGETS = (15_000, 30_000, 60_000, 120_000)
# The study measures budgets per dataset size: one column per kind of data.
STUDY_SETTINGS: tuple[str, ...] = ("source1", "demogen", "demogen_camera", "sources10", "sources25")
# The cpu preset keeps the paper's 500 warm-up steps; at a 30k-pair budget (938 steps of 32) that would be
# half the run, so the quick plan warms up for 50 steps (~5 %, like 500 of the paper's 15.6k). And at 1.5 % of
# the paper's budget lr 1e-4 leaves DP3 far from converged (PickCube on DemoGen data: final loss 0.0030 at
# 1e-4, 0.0006 at 1e-3), so the quick plan trains at 1e-3.
QUICK_OVERRIDES: dict[str, Any] = {"lr_warmup_steps": 50, "lr": 1e-3}
QUICK_SET = tuple(f"{k}={v}" for k, v in QUICK_OVERRIDES.items())
"""The same as ``train.py --set`` values, for the benchmarks that train through the CLI."""
# At the quick budget DP3 needs more distinct configurations than the paper's 100 / 200 demos (PickCube, seed 0,
# 30k pairs, 10 episodes: 93 kept demos -> 0 %, 284 -> 40 %); generation is cheap, so the quick plan makes 3x.
QUICK_GENERATED_SCALE = 3
# The paper protocol: every dataset of a task is seen at least this many times (epochs over stored pairs).
PAPER_MIN_EPOCHS = 2000
SOURCE_SEED = 0  # reset seed of the one source demo
MORE_SOURCES_SEED = 1  # the 10 / 25 sources are collected from the seed after the first one
GENERATION_SEED = 0


class SettingUnavailable(DemoGenError):
    """A setting this checkout cannot compute for a task."""


class DataNotBuilt(DemoGenError):
    """A cell's identity needs a dataset that is neither built nor in the committed manifest."""


def generation_config(name: str, task: str | None = None) -> dict[str, Any]:
    """The generation config (``GenerateArgs.config``) of a DemoGen dataset, resolved for ``task``.

    The fitted twin's config is per task: the wrong start of :data:`WRONG_TWIN` has the parameters
    the task's arm model has (no weld time constant for robosuite's torque-driven arms).

    Raises:
        SettingUnavailable: for the fitted twin without a task.
    """
    config = dict(SYNTHESIS[name]) if name in SYNTHESIS else {"visibility": "none", TWIN: True}
    if config.pop(TWIN, None):
        if task is None:
            raise SettingUnavailable(f"{name}: the fitted twin's config depends on the task")
        scales = {k: v for k, v in WRONG_TWIN.items() if k != "weld_time_constant" or task not in ROBOSUITE_TASKS}
        config["arm_simulation"] = {"fit": True, "scales": scales}
        if name in RECIPES:  # the source names the real-robot env: the twin is the task's arm model
            config["arm_simulation"] = {"env": task, **config["arm_simulation"]}
            if RECIPES[name].latency:  # a controller with latency: the twin fits it as well
                config["arm_simulation"]["fit_latency"] = FIT_LATENCY
    return config


@dataclass(frozen=True, order=True)
class Cell:
    """One (task, setting, seed, budget) training + evaluation."""

    task: str
    setting: str
    seed: int
    budget: int

    def name(self) -> str:
        """Short label for progress lines."""
        return f"{short(self.task)} / {LABELS[self.setting]} / seed {self.seed} / {budget_label(self.budget)}"


@dataclass(frozen=True)
class Plan:
    """Everything a table (or budget-study) run depends on.

    Attributes:
        mode: ``quick``, ``paper``, ``study`` (names the results and runs folders).
        tasks: env ids.
        settings: subset of :data:`SETTINGS`.
        seeds: training seeds.
        config_name: DP3 preset.
        config_overrides: fields changed from the preset.
        budgets: obs-action pairs per training run; one for the table, several for the budget study.
            Within a task every setting gets the same budget.
        min_epochs: raise a task's budget to this many passes over its largest dataset (0: off); the
            paper protocol's guarantee that no setting is under-trained.
        episodes: evaluation episodes per policy.
        generated: DemoGen demos per task; None for ``generated_scale`` x 100 (one object) / 200 (two objects).
        generated_scale: multiplier of the paper's 100 / 200 when ``generated`` is None.
        eval_seed: seed of the fixed evaluation configuration set (its own stream, clear of the training
            side's configurations: :func:`protocol_record`).
        max_episode_steps: evaluation episode limit (None: the task's own).
        device: torch device (None: CUDA when available).
    """

    mode: str
    tasks: tuple[str, ...]
    settings: tuple[str, ...]
    seeds: tuple[int, ...]
    config_name: str
    config_overrides: dict[str, Any] = field(default_factory=dict)
    budgets: tuple[int, ...] = (30_000,)
    min_epochs: int = 0
    episodes: int = 50
    generated: int | None = None
    generated_scale: int = 1
    eval_seed: int = EVALUATION_SEED
    max_episode_steps: int | None = None
    device: str | None = None

    def config(self) -> DP3Config:
        """The DP3 configuration of every cell."""
        return get_config(self.config_name, **self.config_overrides)

    def steps(self, budget: int) -> int:
        """Optimiser steps of a run of ``budget`` pairs (what :func:`demogen_gym.learning.training.train` takes)."""
        return math.ceil(budget / self.config().batch_size)

    def n_generated(self, task: str) -> int:
        """DemoGen demos generated for ``task``."""
        if self.generated is not None:
            return self.generated
        return self.generated_scale * (100 if n_objects(task) == 1 else 200)

    def cells(self) -> list[Cell]:
        """Every cell, task-major, then seed-major within a task.

        A task's data are built by its first cell and its row completes before the next task
        starts (a run that stops early leaves whole rows, and a new machine builds the data of the
        tasks it runs only); within a row every column gets its first seed before any its second.
        """
        return [Cell(t, s, k, b) for t in self.tasks for b in self.budgets for k in self.seeds for s in self.settings]

    def datasets(self) -> list[str]:
        """Datasets the settings need, in build order (the DemoGen data need the one source)."""
        need = {SETTING_DATA[s] for s in self.settings}
        if self.min_epochs:  # the budget is set by the largest of every setting's data, run or not
            need.update(EPOCH_DATASETS)
        if need & set(SYNTHESIS):
            need.add("source_1")
        return [d for d in DATASETS if d in need]


def short(task: str) -> str:
    """``DemoGen/PickCube-v0`` -> ``PickCube``."""
    return task.split("/")[-1].removesuffix("-v0")


def resolve_task(name: str) -> str:
    """An env id from an id or a short name (``PickCube``, ``RobosuiteLift``)."""
    if name in ALL_TASKS:
        return name
    for task in ALL_TASKS:
        if short(task).lower() == name.lower():
            return task
    raise ValueError(f"unknown task {name!r}; known: {[short(t) for t in ALL_TASKS]}")


def n_objects(task: str) -> int:
    """Objects of ``task`` (MetaWorld or robosuite), without making its env."""
    if task in ROBOSUITE_TASKS:
        return len(ROBOSUITE_TASKS[task].objects)
    return len(task_class(task).objects)


def budget_label(budget: int) -> str:
    """``30000`` -> ``30k`` (file names and tables)."""
    if budget % 1_000_000 == 0:
        return f"{budget // 1_000_000}M"
    return f"{budget // 1000}k" if budget % 1000 == 0 else str(budget)


# --- the protocol ------------------------------------------------------------------------
MAX_SOURCES = 25  # the most sources a column collects (sources_25): every one is held out of the evaluation
CALIBRATION_RUNS = SYNTHESIS["generated_arm_ok"][ARM_IDENTIFICATION]["runs"]
POSE_TOLERANCE = 1e-6
"""How far (m) a built dataset's initial object poses may lie from the hold-out's configuration they are made at."""


def task_workspace(task: str, which: str) -> Workspace:
    """The ``"evaluation"`` or ``"generation"`` object ranges of ``task``, without making its env."""
    return task_of(task).workspace(which)


def task_of(task: str) -> Any:
    """The task description of env id ``task`` (its ranges, parse settings), without making its env."""
    cls = ROBOSUITE_TASKS[task] if task in ROBOSUITE_TASKS else task_class(task)
    return cls()


def hold_outs(task: str, n_generated: int) -> tuple[HoldOut, ...]:
    """The configurations of the table's training side that ``task``'s evaluation keeps clear of.

    * ``sources``: every collected source (reset seeds 0 to :data:`MAX_SOURCES`: the one source and
      the 10 / 25), within 1 cm (x-y, every object);
    * ``calibration``: the identified arm's calibration executions, within 1 cm;
    * ``generated targets``: the DemoGen targets (the same for every DemoGen dataset), within 1 mm.

    They come from the recipes (seeds and ranges), so that a cell's identity is known before its
    data exist; :func:`check_hold_out` holds every built dataset to them.
    """
    evaluation, generation = task_workspace(task, "evaluation"), task_workspace(task, "generation")
    seeds = [SOURCE_SEED, *range(MORE_SOURCES_SEED, MORE_SOURCES_SEED + MAX_SOURCES)]
    return (
        HoldOut(
            "sources",
            reset_configurations(evaluation, seeds),
            SOURCE_RADIUS,
            {"reset_seeds": seeds, "range": "evaluation"},
        ),
        HoldOut(
            "calibration",
            random_targets(generation, CALIBRATION_RUNS, CALIBRATION_SEED),
            SOURCE_RADIUS,
            {"runs": CALIBRATION_RUNS, "seed": CALIBRATION_SEED, "range": "generation"},
        ),
        HoldOut(
            "generated targets",
            random_targets(generation, n_generated, GENERATION_SEED),
            TARGET_RADIUS,
            {"n": n_generated, "seed": GENERATION_SEED, "range": "generation"},
        ),
    )


_PROTOCOLS: dict[tuple[str, int, int, int | None], dict[str, Any]] = {}


def protocol_record(plan: Plan, task: str) -> dict[str, Any]:
    """The evaluation protocol of ``task``'s cells: one record, stored in every cell file.

    Episodes, the configuration seed and the reset seeds, the evaluation range, the step limit,
    the hold-out sets (with how near the evaluation came to each), the digest of the evaluation
    configurations themselves and :data:`~demogen_gym.learning.evaluation.EVALUATION_VERSION`.
    """
    key = (task, plan.episodes, plan.eval_seed, plan.max_episode_steps, plan.n_generated(task))
    if key not in _PROTOCOLS:
        workspace = task_workspace(task, "evaluation")
        holds = hold_outs(task, plan.n_generated(task))
        configs = as_configurations(workspace, held_out_configurations(workspace, plan.episodes, plan.eval_seed, holds))
        _PROTOCOLS[key] = _jsonable(
            {
                "episodes": plan.episodes,
                "eval_seed": plan.eval_seed,
                "reset_seeds": [plan.eval_seed, plan.eval_seed + plan.episodes - 1],
                "max_episode_steps": plan.max_episode_steps,
                "evaluation_range": workspace.to_list(),
                "hold_out": [
                    {**h.to_json(), "nearest_m": round(float(nearest_distance(configs, h).min()), 6)} for h in holds
                ],
                "configurations": configurations_digest(configs),
                "evaluation_version": EVALUATION_VERSION,
            }
        )
    return _PROTOCOLS[key]


def record_hold_outs(record: dict[str, Any]) -> tuple[HoldOut, ...]:
    """The hold-out sets of a cell file's protocol, rebuilt (to evaluate its policy again on its episodes).

    Raises:
        ProtocolError: a record without the protocol, or whose hold-out this code does not rebuild.
    """
    try:
        protocol = record["identity"]["protocol"]
        n = next(h["recipe"]["n"] for h in protocol["hold_out"] if h["name"] == "generated targets")
    except (KeyError, StopIteration, TypeError):
        raise ProtocolError(f"{record.get('task')}: a cell file without the held-out protocol (older)") from None
    holds = hold_outs(record["task"], n)
    if [h.to_json()["digest"] for h in holds] != [h["digest"] for h in protocol["hold_out"]]:
        raise ProtocolError(f"{record['task']}: the cell's hold-out is not the one this code makes (stale cell)")
    return holds


def check_hold_out(task: str, name: str, path: str | Path, holds: Sequence[HoldOut]) -> float:
    """Hold a built dataset to its hold-out: every episode starts at one of the set's configurations.

    Returns:
        The largest distance (m) of an episode from its configuration.

    Raises:
        ProtocolError: an episode that starts elsewhere (the evaluation would not hold it out).
    """
    which = "generated targets" if name in SYNTHESIS or name in RECIPES else "sources"
    hold = next(h for h in holds if h.name == which)
    if name in DRIVER_SOURCES:  # their poses are estimated from the labels: the reset seeds are what is held out
        seeds = np.asarray(load_dataset(path).meta[keys.META_EPISODE_SEEDS]).tolist()
        foreign = sorted(set(seeds) - set(hold.recipe["reset_seeds"]))
        if foreign:
            raise ProtocolError(
                f"{short(task)} {name} ({path}): reset seeds {foreign} are not among the held-out sources' "
                f"{hold.recipe['reset_seeds'][0]}-{hold.recipe['reset_seeds'][-1]}"
            )
        return 0.0
    configs = dataset_hold_out(path).configurations
    far = nearest_distance(configs, hold) if len(configs) else np.zeros(0)
    if len(far) and far.max() > POSE_TOLERANCE:
        worst = int(np.argmax(far))
        raise ProtocolError(
            f"{short(task)} {name} ({path}): episode {worst} starts {far[worst] * 1e3:.3f} mm from every one of the "
            f"{which} configurations the evaluation holds out; expected at most {POSE_TOLERANCE * 1e3:g} mm"
        )
    return float(far.max()) if len(far) else 0.0


# --- identities ------------------------------------------------------------------------
def digest(value: Any) -> str:
    """A short stable hash of a JSON-able value (key order does not matter)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _jsonable(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples as lists)."""
    return json.loads(json.dumps(value, default=str))


def _generation_defaults() -> dict[str, Any]:
    """GenerationConfig's defaults: a recipe that leaves a field unsaid depends on its default."""
    out = {}
    for f in dataclasses.fields(GenerationConfig):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
    return out


def data_identity(plan: Plan, task: str, name: str) -> dict[str, Any]:
    """The recipe of a dataset (seeds, counts, generation config with GenerationConfig's defaults).

    A cached dataset with another recipe is not reused; what the recipe made is its content hash
    (:func:`content_digest`), kept in the committed manifest beside the cell files.
    """
    if name == "source_1":
        return {"task": task, "kind": "collect", "episodes": 1, "seed": SOURCE_SEED}
    if name in RECIPES:
        return _jsonable(
            {
                "task": task,
                "kind": "recipe",
                "source": {
                    "seed": SOURCE_SEED,
                    "through": "RealRobotEnv(SimDriver)",
                    "operator": "scripted expert",
                    "labels": "one click on each visible part of each object (labels_from_prompts)",
                    "faults": dataclasses.asdict(RECIPES[name]),
                    "version": RECORDING_VERSION,
                },
                "n": plan.n_generated(task),
                "mode": "random",
                "seed": GENERATION_SEED,
                "config": generation_config(name, task),
                "defaults": _generation_defaults(),
                "validated": None,
            }
        )
    if name in SYNTHESIS:
        # Through JSON, as it is stored: the defaults' tuples must compare equal to the index's lists.
        return _jsonable(
            {
                "task": task,
                "kind": "demogen",
                "source": data_identity(plan, task, "source_1"),
                "n": plan.n_generated(task),
                "mode": "random",
                "seed": GENERATION_SEED,
                "config": generation_config(name, task),
                "defaults": _generation_defaults(),
                "validated": None if name in UNFILTERED else "open-loop success",
            }
        )
    if name in DRIVER_SOURCES:
        episodes, faults = DRIVER_SOURCES[name]
        return _jsonable(
            {
                "task": task,
                "kind": "driver collect",
                "episodes": episodes,
                "seed": MORE_SOURCES_SEED,
                "through": "RealRobotEnv(SimDriver)",
                "faults": dataclasses.asdict(faults),
                "version": RECORDING_VERSION,
            }
        )
    episodes = int(name.rsplit("_", 1)[1])
    return {"task": task, "kind": "collect", "episodes": episodes, "seed": MORE_SOURCES_SEED}


def train_identity(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """What a cell's trained policy depends on: its data's content, config, resolved budget, seed and the code.

    Raises:
        DataNotBuilt: the data (or those that set the budget) are neither built nor in the manifest.
    """
    name = SETTING_DATA[cell.setting]
    missing = [n for n in (name, *(EPOCH_DATASETS if plan.min_epochs else ())) if "content" not in data.get(n, {})]
    if missing:
        raise DataNotBuilt(f"{short(cell.task)}: {sorted(set(missing))} not built and not in the manifest")
    recipe = digest(data_identity(plan, cell.task, name))
    return {
        "data": {"name": name, "recipe": recipe, "content": data[name]["content"]},
        "config": plan.config().to_dict(),
        "budget": resolved_budget(plan, cell, data),
        "seed": cell.seed,
        "training_version": TRAINING_VERSION,
    }


def cell_identity(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A cell's one identity: the protocol record, the training identity (data content, code version) and the cell.

    The budget in it is the resolved one (``min_epochs`` over the data), so two plans whose cell
    trains for the same pairs on the same data share a cell (``same_as``); the evaluation's
    version is in the protocol.

    Raises:
        DataNotBuilt: see :func:`train_identity`.
    """
    # Through JSON, as the cell file stores it, so that a file's identity compares equal to a computed one.
    return _jsonable(
        {
            "task": cell.task,
            "setting": cell.setting,
            "seed": cell.seed,
            "protocol": protocol_record(plan, cell.task),
            "train": train_identity(plan, cell, data),
        }
    )


def config_hash(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]]) -> str:
    """The hash a cell file must carry to be current (:func:`digest` of :func:`cell_identity`)."""
    return digest(cell_identity(plan, cell, data))


# --- files -----------------------------------------------------------------------------
def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object at ``path``, or None if missing or unreadable (a half-written file counts as missing)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def write_json(path: Path, value: dict[str, Any]) -> None:
    """Write atomically: a kill mid-write must not leave a file that looks finished.

    The temporary name carries the pid, so that two processes writing the same file (two
    shards that both ran a cell) cannot interleave their bytes; the last rename wins.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(value, indent=1) + "\n")
    os.replace(tmp, path)


def cell_stem(plan: Plan, cell: Cell) -> str:
    """``demogen_seed0_30k``; ``demogen_seed0_2M_e2000`` with ``min_epochs`` (another budget, another file)."""
    epochs = f"_e{plan.min_epochs}" if plan.min_epochs else ""
    return f"{cell.setting}_seed{cell.seed}_{budget_label(cell.budget)}{epochs}"


def cell_path(results: Path, plan: Plan, cell: Cell) -> Path:
    """The cell's result file."""
    return Path(results) / plan.mode / short(cell.task) / f"{cell_stem(plan, cell)}.json"


def run_dir(runs: Path, plan: Plan, cell: Cell) -> Path:
    """The cell's run folder (checkpoint, training log, evaluation report; not committed)."""
    return Path(runs) / plan.mode / short(cell.task) / cell_stem(plan, cell)


def manifest_path(results: Path, plan: Plan, task: str) -> Path:
    """The committed manifest of ``task``'s data: per dataset, its recipe's digest, content hash, size and costs."""
    return Path(results) / plan.mode / short(task) / MANIFEST


def read_manifest(results: Path, plan: Plan, task: str) -> dict[str, dict[str, Any]]:
    """The datasets of the manifest whose recipe is the plan's (what a cell's identity needs without the data)."""
    manifest = read_json(manifest_path(results, plan, task)) or {}
    out = {}
    for name, entry in manifest.items():
        try:
            recipe = digest(data_identity(plan, task, name))
        except (KeyError, ValueError, SettingUnavailable):
            continue
        if isinstance(entry, dict) and entry.get("recipe") == recipe and "content" in entry:
            out[name] = entry
    return out


def write_manifest(results: Path, plan: Plan, task: str, data: dict[str, dict[str, Any]]) -> list[str]:
    """Record the built datasets in the manifest; returns the names whose content changed under the same recipe.

    A changed content hash is not an error here: it makes every cell trained on the old content
    stale (their identity holds the hash), and the rerun reports it.
    """
    path = manifest_path(results, plan, task)
    manifest = read_json(path) or {}
    changed = []
    for name, entry in data.items():
        recipe = digest(data_identity(plan, task, name))
        row = {"recipe": recipe, **_data_summary(entry)}
        row.pop("machine", None)
        old = manifest.get(name)
        if isinstance(old, dict) and old.get("recipe") == recipe and old.get("content") not in (None, row["content"]):
            changed.append(name)
        if not isinstance(old, dict) or old.get("recipe") != recipe or old.get("content") != row["content"]:
            manifest[name] = {**row, "machine": entry.get("machine")}
    write_json(path, dict(sorted(manifest.items())))
    return changed


def cell_data(plan: Plan, results: Path, data_dir: Path, task: str) -> dict[str, dict[str, Any]]:
    """What the identities of ``task``'s cells are computed from: the built data, else the committed manifest."""
    return {**read_manifest(results, plan, task), **cached_data(plan, data_dir, task)}


def cached_cell(
    plan: Plan, results: Path, cell: Cell, data: dict[str, dict[str, Any]] | None = None
) -> dict[str, Any] | None:
    """The cell's result if its file exists with the current identity, else None.

    ``data`` (default: the committed manifest) holds the datasets' content hashes and sizes.
    """
    record = read_json(cell_path(results, plan, cell))
    if record is None or not record.get("eval"):
        return None
    try:
        wanted = config_hash(plan, cell, read_manifest(results, plan, cell.task) if data is None else data)
    except (DataNotBuilt, SettingUnavailable):
        return None
    return record if record.get("config_hash") == wanted else None


def cell_state(plan: Plan, results: Path, runs: Path, cell: Cell, data: dict[str, dict[str, Any]] | None = None) -> str:
    """``done``, ``trained`` (evaluation missing), ``stale`` (a file of another identity) or ``todo``.

    A cell whose data are neither built nor in the manifest is ``todo`` (or ``stale`` if it has a
    file: a file cannot be current when its identity cannot be computed).
    """
    data = read_manifest(results, plan, cell.task) if data is None else data
    record = read_json(cell_path(results, plan, cell))
    try:
        wanted = config_hash(plan, cell, data)
        train_hash = digest(train_identity(plan, cell, data))
    except (DataNotBuilt, SettingUnavailable):
        return "stale" if record is not None else "todo"
    if record is not None and record.get("config_hash") == wanted and record.get("eval"):
        return "done"
    trained = read_json(run_dir(runs, plan, cell) / "train.json")
    if trained is not None and trained.get("train_hash") == train_hash:
        return "trained"
    return "stale" if record is not None else "todo"


def load_cells(plan: Plan, results: Path) -> dict[Cell, dict[str, Any]]:
    """The current cells of ``plan`` found under ``results`` (identities from the committed manifests)."""
    records = {}
    manifests = {t: read_manifest(results, plan, t) for t in plan.tasks}
    for cell in plan.cells():
        record = cached_cell(plan, results, cell, manifests[cell.task])
        if record is not None:
            records[cell] = record
    return records


def stale_cells(plan: Plan, results: Path) -> list[tuple[Cell, str]]:
    """The plan's cells with a file of another identity, with why (the first part of the identity that differs)."""
    out = []
    manifests = {t: read_manifest(results, plan, t) for t in plan.tasks}
    for cell in plan.cells():
        record = read_json(cell_path(results, plan, cell))
        if record is None or cached_cell(plan, results, cell, manifests[cell.task]) is not None:
            continue
        out.append((cell, stale_reason(plan, cell, manifests[cell.task], record)))
    return out


def stale_reason(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]], record: dict[str, Any]) -> str:
    """Which part of a stale cell's identity differs from the current one."""
    old = record.get("identity") or {}
    try:
        new = cell_identity(plan, cell, data)
    except (DataNotBuilt, SettingUnavailable) as err:
        return f"current identity unknown ({err})"
    if "protocol" not in old:
        return "made before the held-out protocol"
    for part in ("protocol", "train"):
        a, b = old.get(part) or {}, new[part]
        keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        if keys:
            return f"{part}: {', '.join(keys)} differ"
    return "its file carries another hash"


def same_identity(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]], results: Path) -> dict[str, Any] | None:
    """A finished cell of another file (another plan of this mode) with exactly this cell's identity, re-keyed; or None.

    A flat-budget cell and a 1-epoch cell whose floor leaves the budget as it is train for the same
    pairs on the same data and evaluate on the same episodes: one identity, one computation. The
    record names its origin in ``same_as``.
    """
    wanted = config_hash(plan, cell, data)
    own = cell_path(results, plan, cell)
    for path in sorted(own.parent.glob(f"{cell.setting}_seed{cell.seed}_*.json")):
        if path == own:
            continue
        record = read_json(path)
        if record and record.get("config_hash") == wanted and record.get("eval") and not record.get("same_as"):
            return {**record, "same_as": path.name}
    return None


def git_commit() -> str:
    """The checkout's short commit (``+dirty`` if tracked files differ from it), or ``?``."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=REPO, capture_output=True).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "?"
    return head + ("+dirty" if dirty else "")


def probe_budget(
    plan: Plan, task: str, setting: str, seed: int, data_dir: Path
) -> tuple[dict[str, dict[str, Any]], int]:
    """A probe's view of the table's data: the task's built datasets and the budget its ``setting`` cell trains for.

    Raises:
        SystemExit: the table's data of ``task`` are not built yet (a probe only reuses them).
    """
    data = cached_data(plan, data_dir, task)
    missing = [n for n in ("source_1", *EPOCH_DATASETS) if n not in data]
    if missing:
        raise SystemExit(f"{short(task)}: build the table's data first (missing {missing})")
    return data, resolved_budget(plan, Cell(task, setting, seed, plan.budgets[0]), data)


def probe_cell(
    plan: Plan, task: str, seed: int, budget: int, dataset: Path, folder: Path, dest: Path, **extra: Any
) -> dict:
    """Train and evaluate a probe's dataset exactly as the table's cell (config, budget, evaluation); write its record.

    The record (``dest``, JSON) holds ``extra`` too (what the probe changed).
    """
    t0 = time.perf_counter()
    result = train([str(dataset)], folder, plan.config(), budget, seed, None, progress=False)
    report = evaluate(
        task,
        str(folder / "ckpt.pt"),
        plan.episodes,
        plan.eval_seed,
        max_episode_steps=plan.max_episode_steps,
        progress=False,
        hold_out=hold_outs(task, plan.n_generated(task)),
    )
    per_episode = [int(r.success) for r in report.results]
    record = {
        "task": task,
        "seed": seed,
        **extra,
        "budget": budget,
        "steps": result.steps,
        "successes": sum(per_episode),
        "episodes": len(per_episode),
        "per_episode": per_episode,
        "seconds": time.perf_counter() - t0,
        "commit": git_commit(),
        "protocol": protocol_record(plan, task),
    }
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(record, indent=1) + "\n")
    return record


# --- data ------------------------------------------------------------------------------
@contextlib.contextmanager
def task_lock(folder: Path) -> Iterator[None]:
    """An exclusive lock on a task's data folder: shards and jobs may start at once, one builds, the rest wait."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _dataset_summary(path: Path) -> dict[str, Any]:
    ds = load_dataset(path)
    return {"episodes": ds.num_episodes, "pairs": ds.num_steps, "content": content_digest(ds)}


def content_digest(ds: DemoDataset) -> str:
    """A hash of what the policy trains on: every per-step array (bytes, dtype, shape) and the episode ends.

    A cell's identity is the recipe of its data (seeds, options), not the code that ran it, so that
    a change elsewhere does not mark every committed cell stale; this hash, kept in each cell file,
    is what shows whether a rebuild of the same recipe gave the same data.
    """
    h = hashlib.sha256()
    for key in sorted(ds.data):
        arr = np.ascontiguousarray(ds.data[key])  # a view where it already is (no copy of the clouds)
        h.update(f"{key}:{arr.dtype.str}:{arr.shape}".encode())
        h.update(memoryview(arr).cast("B"))
    h.update(np.asarray(ds.episode_ends, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def record_through_driver(
    task: str, seeds: Sequence[int], want: int, out: Path, faults: SensorFaults
) -> tuple[Path, int]:
    """``want`` demos of the scripted expert (the operator) recorded through RealRobotEnv(SimDriver(faults)).

    Seeds are tried in order and the successful demos kept (as :func:`~demogen_gym.experts.collect.collect`
    does). The operator sees the scene (the expert reads the simulator to act, and the click on
    each object comes from what the camera shows); the dataset holds only what the env returned.

    Returns:
        The dataset and how many seeds were tried.

    Raises:
        ProtocolError: fewer than ``want`` successes among ``seeds``.
    """
    import shutil
    import tempfile

    from demogen_gym.data.dataset import DemoWriter
    from demogen_gym.robots.driver_recording import record_source
    from demogen_gym.envs.real_robot import make_real_robot_env
    from demogen_gym.envs.sim_driver import SimDriver
    from demogen_gym.experts import make_expert

    limit = gym.spec(task).max_episode_steps or 500
    parse = task_of(task)
    episodes, first, tried = [], None, 0
    driver = SimDriver(task, faults)
    scratch = Path(tempfile.mkdtemp(prefix="driver_sources_", dir=out.parent))
    try:
        driver.reset()
        env = make_real_robot_env(driver, **driver.env_kwargs(), labels=True, terminate_on_success=False)
        expert = make_expert(driver.env, task)
        for seed in seeds:
            if len(episodes) == want:
                break
            tried += 1
            driver.arrange(seed)
            driver.reset()  # the operator looks at the scene and clicks on each object
            prompts = {name: driver.benchmark_click(name) for name in driver.env.object_names}
            driver.arrange(seed)  # the same scene again for the recording's reset
            if hasattr(expert, "reset"):
                expert.reset()
            # The operator's "done": the task succeeded at some step (as collect() counts it).
            succeeded: list[bool] = []

            def done(succeeded: list[bool] = succeeded) -> bool:
                if not succeeded and driver.benchmark_state()[keys.IS_SUCCESS]:
                    succeeded.append(True)
                return bool(succeeded)

            try:
                path = record_source(
                    env,
                    lambda obs: expert(driver.operator_view()),
                    scratch / f"{seed}.zarr",
                    prompts,
                    task_workspace(task, "generation"),
                    done=done,
                    max_steps=limit,
                    extra_steps=EXTRA_STEPS,  # held after success as collect() holds the simulator's sources
                    overwrite=True,
                    seed=seed,
                    # What the user states for the task, as a generation config gives it (the paper's users
                    # give the segments by hand): not read from the simulator.
                    parse_threshold=parse.parse_distance,
                    parse_metric=parse.parse_metric,
                )
            except DatasetError as err:  # the operator would redo this demo
                print(f"  {short(task)}: driver recording of seed {seed} refused: {err}", flush=True)
                continue
            if succeeded:
                ds = load_dataset(path)
                first = first or ds
                episodes.append(ds.episode(0))
        env.close()
        if len(episodes) < want:
            raise ProtocolError(
                f"{short(task)}: {len(episodes)} of {want} demonstrations through the driver succeeded in "
                f"{tried} tries (faults {faults})"
            )
        writer = DemoWriter.create(out, first.info, overwrite=True)
        writer.set_attr(keys.ATTR_WORKSPACES, {"generation": task_workspace(task, "generation").to_list()})
        for name in (keys.ATTR_PARSE_DISTANCE, keys.ATTR_PARSE_METRIC):  # the parse stated with the recordings
            writer.set_attr(name, first.attrs[name])
        writer.append_many(episodes)
        writer.close()
    finally:
        driver.close()
        shutil.rmtree(scratch, ignore_errors=True)
    return out, tried


def build_recipe(task: str, identity: dict[str, Any], source: Path, dest: Path, progress: bool) -> dict[str, Any]:
    """Record the recipe's source through the driver and generate its demos (no replay: every demo kept)."""
    t0 = time.perf_counter()
    faults = SensorFaults(**identity["source"]["faults"])
    record_through_driver(task, range(identity["source"]["seed"], identity["source"]["seed"] + 1), 1, source, faults)
    t_record = time.perf_counter() - t0
    args = GenerateArgs(str(source), identity["n"], "random", False, GENERATION_SEED, dict(identity["config"]))
    run_generation(args, dest, overwrite=False, progress=progress, commit_every=10)
    return {
        "path": str(dest),
        "source": str(source),
        "generated": identity["n"],
        "record_s": t_record,
        "generate_s": time.perf_counter() - t0 - t_record,
    }


def prepare_data(
    plan: Plan,
    data_dir: Path,
    task: str,
    progress: bool = False,
    names: Sequence[str] | None = None,
    results: Path | None = None,
) -> dict[str, dict[str, Any]]:
    """Build (or reuse) the datasets of ``task`` the plan needs, each named by the hash of its identity.

    Args:
        plan: the plan.
        data_dir: the data cache (``data/sim_table``).
        task: env id.
        progress: progress bars.
        names: the datasets to build (default: all the plan's); an unavailable one is left out.
        results: the cell files' folder: the built data go in its manifest of ``task`` too.

    Every dataset, built now or before, is held to the evaluation's hold-out
    (:func:`check_hold_out`: its episodes start at the configurations the evaluation keeps clear of).

    Returns:
        ``{name: {"path", "identity", "episodes", "pairs", "seconds", ...}}``; the index is also kept
        in ``<task>/data.json``.

    Raises:
        ProtocolError: a dataset whose episodes start elsewhere than its hold-out says.
    """
    root = Path(data_dir) / short(task)
    index_path = root / "data.json"
    out: dict[str, dict[str, Any]] = {}
    with task_lock(root):
        index = read_json(index_path) or {}
        names = list(names or plan.datasets())
        # The DemoGen data are made from the one source: build it first (in this same lock; flock would block a
        # nested call of this process on its own lock).
        if set(names) & set(SYNTHESIS) and "source_1" not in names:
            names.insert(0, "source_1")
        for name in names:
            try:
                identity = data_identity(plan, task, name)
            except SettingUnavailable as err:
                print(f"  {short(task)}: {name} skipped: {err}", flush=True)
                continue
            key = f"{name}-{digest(identity)}"
            entry = index.get(key)
            if entry is not None and entry.get("identity") == identity and Path(entry["path"]).exists():
                if "content" not in entry:  # built before the content hash was kept: hash it once
                    entry["content"] = content_digest(load_dataset(entry["path"]))
                    write_json(index_path, index)
                out[name] = entry
                continue
            t0 = time.perf_counter()
            if name in RECIPES:
                try:
                    entry = build_recipe(task, identity, root / f"{key}.source.zarr", root / f"{key}.zarr", progress)
                except DemoGenError as err:  # only the recipe's cells need it: the task's other columns go on
                    print(f"  {short(task)}: {name} not built: {type(err).__name__}: {err}", flush=True)
                    continue
                print(
                    f"  {short(task)}: recorded the source through the driver and generated {identity['n']} demos "
                    f"({name}) in {time.perf_counter() - t0:.0f} s; all kept (no simulator to replay on)",
                    flush=True,
                )
            elif name in DRIVER_SOURCES:
                dest = root / f"{key}.zarr"
                seeds = range(identity["seed"], identity["seed"] + 4 * identity["episodes"])
                faults = SensorFaults(**identity["faults"])
                _, tried = record_through_driver(task, seeds, identity["episodes"], dest, faults)
                entry = {"path": str(dest), "tried": tried}
                print(
                    f"  {short(task)}: recorded {identity['episodes']} expert demos through the driver ({name}, "
                    f"{tried} tried) in {time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
            elif name in SYNTHESIS:
                source = Path(out["source_1"]["path"])
                filtered = identity["validated"] is not None
                generated, kept = root / f"{key}.all.zarr", root / f"{key}.zarr"
                n = identity["n"]
                config = dict(identity["config"])
                calibration = config.pop(ARM_IDENTIFICATION, None)
                if calibration is not None:  # the calibration run is part of what the dataset costs
                    arm = save_arm_model(
                        calibrate_arm(
                            source,
                            calibration["runs"],
                            calibration["seed"],
                            source_residual=calibration["source_residual"],
                        ),
                        root / f"{key}.arm.json",
                    )
                    config["arm_model"] = str(arm)
                args = GenerateArgs(str(source), n, "random", False, GENERATION_SEED, config or None)
                # run_generation resumes a partial output of the same arguments and refuses another run's
                # output; the file name carries the identity, so only a partial run of this one is there.
                run_generation(args, generated, overwrite=False, progress=progress, commit_every=10)
                t_gen = time.perf_counter() - t0
                # Rendering is what makes validation slow; success needs none of it (chamfer_every=0).
                # The paper's data are trained on as generated; the replay only counts what would pass.
                report = validate_dataset(
                    generated, chamfer_every=0, keep_successful=kept if filtered else None, progress=progress
                )
                entry = {
                    "path": str(kept if filtered else generated),
                    "generated": report["episodes"],
                    "kept": report["successes"],
                    "generate_s": t_gen,
                    "validate_s": time.perf_counter() - t0 - t_gen,
                }
                print(
                    f"  {short(task)}: generated {n} DemoGen demos ({name}) in {t_gen:.0f} s, "
                    f"{report['successes']}/{n} succeed open-loop ({entry['validate_s']:.0f} s)"
                    + ("" if filtered else "; all kept (no filter)"),
                    flush=True,
                )
            else:
                dest = root / f"{key}.zarr"
                stats = collect(task, identity["episodes"], identity["seed"], dest, overwrite=True, progress=progress)
                entry = {"path": str(dest), "tried": stats.tried}
                print(
                    f"  {short(task)}: collected {identity['episodes']} expert demo(s) from seed "
                    f"{identity['seed']} ({stats.tried} tried) in {time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
            entry.update(
                identity=identity,
                seconds=time.perf_counter() - t0,
                machine=cpu_model(),  # the timings above are this machine's
                **_dataset_summary(Path(entry["path"])),
            )
            index[key] = entry
            write_json(index_path, index)
            out[name] = entry
        holds = hold_outs(task, plan.n_generated(task))
        for name, entry in out.items():
            check_hold_out(task, name, entry["path"], holds)
        if results is not None:
            changed = write_manifest(results, plan, task, out)
            if changed:
                print(
                    f"  {short(task)}: {changed} rebuilt with another content hash under the same recipe; the cells "
                    "trained on the old content are stale",
                    flush=True,
                )
    return out


def cached_data(plan: Plan, data_dir: Path, task: str) -> dict[str, dict[str, Any]]:
    """The plan's datasets of ``task`` already built under ``data_dir`` (nothing is built)."""
    index = read_json(Path(data_dir) / short(task) / "data.json") or {}
    out = {}
    for name in plan.datasets():
        try:
            entry = index.get(f"{name}-{digest(data_identity(plan, task, name))}")
        except SettingUnavailable:
            continue
        if entry is not None and Path(entry["path"]).exists():
            out[name] = entry
    return out


def resolved_budget(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]]) -> int:
    """The budget the cell trains for: its own, raised to ``min_epochs`` passes over the task's largest dataset."""
    if not plan.min_epochs:
        return cell.budget
    missing = [name for name in EPOCH_DATASETS if name not in data]
    if missing:  # a budget over fewer datasets would be another budget under the same config hash
        raise ValueError(f"the {plan.min_epochs}-epoch budget of {short(cell.task)} needs the data {missing} built")
    largest = max(data[name]["pairs"] for name in EPOCH_DATASETS)
    return max(cell.budget, plan.min_epochs * largest)


# --- cells -----------------------------------------------------------------------------
def cpu_model() -> str:
    """This machine's CPU model (what a timing in a cell file was measured on)."""
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        import platform

        return platform.processor() or "unknown CPU"


def _data_summary(entry: dict[str, Any]) -> dict[str, Any]:
    keep = ("episodes", "pairs", "generated", "kept", "generate_s", "validate_s", "seconds", "machine", "content")
    return {k: entry[k] for k in keep if k in entry}


def run_cell(
    plan: Plan,
    cell: Cell,
    data: dict[str, dict[str, Any]],
    results: Path,
    runs: Path,
    progress: bool = False,
    keep_checkpoint: bool = True,
) -> dict[str, Any]:
    """Train and evaluate one cell and write its result file, reusing whatever of it is done.

    A finished cell of the same identity (another plan's file) is taken over (``same_as``); a
    kept checkpoint whose training identity is this cell's is evaluated again instead of trained.

    Returns:
        The cell's record (the content of its result file).

    Raises:
        ProtocolError: the evaluation ran on other configurations than the protocol record says.
    """
    record = cached_cell(plan, results, cell, data)
    if record is not None:
        return record
    record = same_identity(plan, cell, data, results)
    if record is not None:
        write_json(cell_path(results, plan, cell), record)
        return record
    t_start = time.perf_counter()
    identity = cell_identity(plan, cell, data)
    wanted = digest(identity)
    train_hash = digest(identity["train"])
    folder = run_dir(runs, plan, cell)
    ckpt, trained_path = folder / "ckpt.pt", folder / "train.json"
    dataset = data[SETTING_DATA[cell.setting]]
    trained = read_json(trained_path)
    if trained is None or trained.get("train_hash") != train_hash or not ckpt.is_file():
        budget = identity["train"]["budget"]
        result = train([dataset["path"]], folder, plan.config(), budget, cell.seed, plan.device, progress=progress)
        log = read_json(folder / "train_log.json") or {}
        trained = {
            "train_hash": train_hash,
            "train": {
                "budget": budget,
                "steps": result.steps,
                "obs_action_pairs": result.obs_action_pairs,
                "epochs": result.obs_action_pairs / max(dataset["pairs"], 1),
                "seconds": result.seconds,
                "final_loss": float(np.mean(result.losses[-50:])),
                "windows": log.get("windows"),
                "device": log.get("device"),
                "device_name": _device_name(log.get("device")),
                "torch_threads": _torch_threads(),
                "machine": cpu_model(),
                "commit": git_commit(),
            },
        }
        # The training is kept on its own (in the runs folder), so a run killed during evaluation does not
        # train again, and a changed evaluation re-evaluates the same policy.
        write_json(trained_path, trained)
    protocol = identity["protocol"]
    holds = hold_outs(cell.task, plan.n_generated(cell.task))
    if cell.setting in DRIVER_EVALUATED:  # closed loop through RealRobotEnv(SimDriver), the same episodes
        from demogen_gym.learning.driver_evaluation import evaluate_through_driver

        workspace = task_workspace(cell.task, "evaluation")
        report = evaluate_through_driver(
            cell.task,
            str(ckpt),
            held_out_configurations(workspace, protocol["episodes"], protocol["eval_seed"], holds),
            protocol["eval_seed"],
            protocol["max_episode_steps"] or gym.spec(cell.task).max_episode_steps,
            faults=SETTING_FAULTS[cell.setting],
            hold_out=holds,
            device=plan.device,
        )
    else:
        report = evaluate(
            cell.task,
            str(ckpt),
            protocol["episodes"],
            protocol["eval_seed"],
            max_episode_steps=protocol["max_episode_steps"],
            device=plan.device,
            report=folder / "eval.json",
            progress=progress,
            hold_out=holds,
        )
    evaluated = configurations_digest(
        as_configurations(task_workspace(cell.task, "evaluation"), [r.object_poses for r in report.results])
    )
    if evaluated != protocol["configurations"]:
        raise ProtocolError(
            f"{cell.name()}: evaluated on configurations {evaluated}, but the protocol record has "
            f"{protocol['configurations']} (the env's evaluation range or reset differs from the task's)"
        )
    per_episode = [int(r.success) for r in report.results]
    record = {
        "task": cell.task,
        "setting": cell.setting,
        "seed": cell.seed,
        "budget": cell.budget,
        "mode": plan.mode,
        "config_name": plan.config_name,
        "config_hash": wanted,
        "oracle": cell.setting in ORACLE,
        "evaluated_through": "RealRobotEnv(SimDriver)" if cell.setting in DRIVER_EVALUATED else "task env",
        "commit": git_commit(),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "wall_s": time.perf_counter() - t_start,
        "data": _data_summary(dataset),
        "generation_s": dataset.get("generate_s"),
        "train": trained["train"],
        "eval": {
            "successes": int(sum(per_episode)),
            "episodes": report.episodes,
            "success_rate": report.success_rate,
            "per_episode": per_episode,
            "seconds": report.seconds,
            "nearest_m": {h["name"]: h["nearest_m"] for h in report.hold_out},
        },
        "identity": identity,
    }
    write_json(cell_path(results, plan, cell), record)
    if not keep_checkpoint:
        ckpt.unlink(missing_ok=True)
    return record


def _torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def _device_name(device: str | None) -> str | None:
    if not device or not device.startswith("cuda"):
        return device
    import torch

    return torch.cuda.get_device_name(torch.device(device))


@dataclass(frozen=True)
class Options:
    """How a run is carried out (not what it measures): folders, processes, output."""

    results: Path = RESULTS_DIR
    data: Path = DATA_DIR
    runs: Path = RUNS_DIR
    jobs: int = 1
    threads: int | None = None
    progress: bool = False
    keep_checkpoints: bool = True
    workers: int = 1
    ray_address: str | None = None


def _init_worker(threads: int | None) -> None:
    import torch

    # One process per core: torch's default of one thread per core would oversubscribe the machine.
    torch.set_num_threads(threads or 1)


def _cell_job(plan: Plan, cell: Cell, options: Options) -> tuple[Cell, dict[str, Any] | None, str | None, dict]:
    """Build (or reuse) the cell's task data, then train and evaluate it; a failure is returned, not raised."""
    data: dict[str, dict[str, Any]] = {}
    try:
        data = prepare_data(plan, options.data, cell.task, options.progress, results=options.results)
        record = run_cell(plan, cell, data, options.results, options.runs, options.progress, options.keep_checkpoints)
        return cell, record, None, data
    except Exception as err:  # noqa: BLE001 (one cell's failure must not stop the others; it is reported)
        return cell, None, f"{type(err).__name__}: {err}\n{traceback.format_exc(limit=3)}", data


def run(plan: Plan, options: Options = Options(), shard: tuple[int, int] = (0, 1)) -> dict[Cell, dict[str, Any]]:
    """Run every cell of ``plan`` (in this shard) that has no current result file.

    Each cell job first builds (or reuses) its task's data, under a per-task lock, so the first
    cell of a task builds them while the other jobs go on with the cells of tasks already built,
    and concurrent shards are safe; the cells run ``options.jobs`` at a time in 'spawn' worker
    processes (or as Ray tasks), in :meth:`Plan.cells` order. The committed manifest of each
    task's data is written as they are built.

    Args:
        plan: what to compute.
        options: folders, processes, progress.
        shard: ``(k, n)``: only the cells whose index in :meth:`Plan.cells` is k mod n.

    Returns:
        The records of this shard's finished cells (computed now or before).
    """
    k, n = shard
    cells = [c for j, c in enumerate(plan.cells()) if j % n == k]
    data = {t: cell_data(plan, options.results, options.data, t) for t in dict.fromkeys(c.task for c in cells)}
    records = {c: r for c in cells if (r := cached_cell(plan, options.results, c, data[c.task])) is not None}
    todo = [c for c in cells if c not in records]
    stale = [c for c in todo if cell_state(plan, options.results, options.runs, c, data[c.task]) == "stale"]
    print(
        f"{len(cells)} cells: {len(records)} done, {len(todo)} to run, of which {len(stale)} stale "
        f"(results {options.results}, {options.jobs} job(s))",
        flush=True,
    )
    t_start = time.perf_counter()
    errors: dict[str, str] = {}
    on_ray = uses_ray(options.workers, options.ray_address)
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(options.jobs, _init_worker, (options.threads,)) if options.jobs > 1 and not on_ray else None
    try:
        jobs = [(plan, c, options) for c in todo]
        if on_ray:
            outcomes = _ray_cell_jobs(plan, jobs, options)
        else:
            outcomes = pool.imap(_star_cell_job, jobs) if pool else (_cell_job(*j) for j in jobs)
        durations: list[float] = []
        for i, (cell, record, error, _) in enumerate(outcomes, 1):
            if record is None:
                errors[cell.name()] = error or "?"
                print(f"[{i}/{len(jobs)}] {cell.name()} failed: {error}", flush=True)
                continue
            records[cell] = record
            if record.get("same_as"):
                print(f"[{i}/{len(jobs)}] {cell.name()}: the same cell as {record['same_as']}", flush=True)
                continue
            durations.append(record["wall_s"])
            ev, tr = record["eval"], record["train"]
            left = len(jobs) - i
            eta = np.mean(durations) * left / max(options.workers if on_ray else options.jobs, 1)
            print(
                f"[{i}/{len(jobs)}] {cell.name()}: success {ev['successes']}/{ev['episodes']} (train "
                f"{tr['steps']} steps"
                + (f" = {budget_label(tr['budget'])} pairs" if tr.get("budget", cell.budget) != cell.budget else "")
                + f" {tr['seconds']:.0f} s, eval {ev['seconds']:.0f} s); "
                f"{hms(time.perf_counter() - t_start)} elapsed, ETA {hms(eta)}",
                flush=True,
            )
    except BaseException:
        # Killed or interrupted (SIGTERM arrives as SystemExit, see install_sigterm_exit): the workers
        # must stop with the run, not finish their cells unseen. A cell's files are written
        # atomically and a partial training resumes, so stopping them loses at most that.
        if pool is not None:
            pool.terminate()
        raise
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    print(f"done in {hms(time.perf_counter() - t_start)}; {len(errors)} failure(s)", flush=True)
    return records


def install_sigterm_exit() -> None:
    """Make SIGTERM raise SystemExit(143), so that :func:`run` stops its workers before the process ends.

    Python's default SIGTERM action ends the process at once, without ``finally`` blocks; a
    'spawn' pool's workers are separate processes and would go on computing their cells.
    """
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))


def _star_cell_job(job: tuple[Plan, Cell, Options]) -> Any:
    return _cell_job(*job)


def _ray_job(fn: Any, threads: int | None, *args: Any) -> Any:
    """``fn(*args)`` in a Ray worker, with the torch threads of a pool worker."""
    _init_worker(threads)
    return fn(*args)


def _ray_cell_jobs(
    plan: Plan, jobs: Sequence[tuple[Plan, Cell, Options]], options: Options
) -> Iterator[tuple[Cell, dict[str, Any] | None, str | None, dict]]:
    """One Ray task per cell, yielded as they finish; the driver writes each finished cell's file and manifest too.

    A worker writes its cell file and its task's manifest where it runs; on a cluster without a
    shared filesystem that is not the driver's disk, so the driver writes them again (the same
    content on one machine, atomically).
    """
    ray = start_ray(options.workers, options.ray_address, py_modules=[Path(__file__).parent])
    remote = ray.remote(num_cpus=1)(_ray_job)
    pending = [remote.remote(_cell_job, options.threads, *job) for job in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        cell, record, error, data = ray.get(done[0])
        if data:
            write_manifest(options.results, plan, cell.task, data)
        if record is not None:
            write_json(cell_path(options.results, plan, cell), record)
        yield cell, record, error, data


def hms(seconds: float) -> str:
    """``3725`` -> ``1h02m``, ``125`` -> ``2m05s``."""
    seconds = int(round(seconds))
    h, m, s = seconds // 3600, seconds // 60 % 60, seconds % 60
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def replace_plan(plan: Plan, **changes: Any) -> Plan:
    """A copy of ``plan`` with some fields changed."""
    return dataclasses.replace(plan, **changes)
