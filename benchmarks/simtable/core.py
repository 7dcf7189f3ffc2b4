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
  (:func:`demogen_gym.training.train` resumes a partial run with the same arguments), losing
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

import numpy as np

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.arm_calibration import CALIBRATION_SEED, calibrate_arm
from demogen_gym.collect import collect
from demogen_gym.dataset import DemoDataset, load_dataset
from demogen_gym.distributed import start_ray, uses_ray
from demogen_gym.envs.robosuite_env import ROBOSUITE_TASKS
from demogen_gym.envs.tasks import TASKS, task_class
from demogen_gym.evaluation import evaluate
from demogen_gym.exceptions import DemoGenError
from demogen_gym.generation import cli as generation_cli
from demogen_gym.generation.arm_identification import save_arm_model
from demogen_gym.generation.cli import GenerateArgs, run_generation
from demogen_gym.policies.dp3 import DP3Config, get_config
from demogen_gym.training import train
from demogen_gym.validation import validate_dataset

BENCHMARKS = Path(__file__).resolve().parents[1]
REPO = BENCHMARKS.parent
RESULTS_DIR = BENCHMARKS / "results" / "sim_table"
DATA_DIR = REPO / "data" / "sim_table"
RUNS_DIR = REPO / "runs" / "sim_table"

SETTINGS: tuple[str, ...] = (
    "source1",
    "demogen",
    "demogen_camera",
    "demogen_response",
    "demogen_arm",
    "demogen_simarm",
    "sources10",
    "sources25",
)
LABELS = {
    "source1": "1 source",
    "demogen": "DemoGen (1 source)",
    "demogen_camera": "DemoGen camera-aware (1 source)",
    "demogen_response": "DemoGen response orientation (1 source)",
    "demogen_arm": "DemoGen identified arm (1 source)",
    "demogen_simarm": "DemoGen simulated arm (1 source)",
    "sources10": "10 sources",
    "sources25": "25 sources",
}
# Which dataset each setting trains on.
SETTING_DATA = {
    "source1": "source_1",
    "demogen": "generated_ok",
    "demogen_camera": "generated_camera_ok",
    "demogen_response": "generated_response_ok",
    "demogen_arm": "generated_arm_ok",
    "demogen_simarm": "generated_simarm_ok",
    "sources10": "sources_10",
    "sources25": "sources_25",
}
# The datasets whose size sets a min_epochs budget: every setting's, whichever settings a run
# has, so that a run of `--settings sources25` gives its cells the budget (and config hash) of
# a run of every setting; a table filled over several runs must not mix budgets. The
# camera-aware and response-orientation data are left out: they hold the same demos as the plain DemoGen
# data (their synthesis changes the observations, not the actions, so the same demos pass the open-loop
# check), which keeps every cell's budget the same whether or not those variants exist yet.
VARIANTS = ("demogen_camera", "demogen_response", "demogen_arm", "demogen_simarm")
EPOCH_DATASETS: tuple[str, ...] = tuple(SETTING_DATA[s] for s in SETTINGS if s not in VARIANTS)
# The generation config of each DemoGen dataset: GenerationConfig.visibility ("none": the paper's synthesis,
# every transformed point kept; "camera": only what the camera would see from its viewpoint) and, where not
# the paper's, GenerationConfig.ee_orientation ("response": the targets' orientation, without the source's
# wobble; the paper's is left unsaid, so that the plain data keep the identity they were made under) and
# ARM_IDENTIFICATION: the EE pose predicted by an arm model fitted to a calibration run (calibrate_arm: the
# source adapted to `runs` configurations of `seed`, executed open-loop, with the source's residual added
# back within its fitted reach; the model file is made per task beside the data and handed to the
# generation as its arm_model); and arm_simulation: the EE pose of the robot's own arm executing the targets
# without the scene (demogen_gym.arm_simulation), the source's residual added back.
ARM_IDENTIFICATION = "arm_identification"
SYNTHESIS: dict[str, dict[str, Any]] = {
    "generated_ok": {"visibility": "none"},
    "generated_camera_ok": {"visibility": "camera"},
    "generated_response_ok": {"visibility": "none", "ee_orientation": "response"},
    "generated_arm_ok": {
        "visibility": "none",
        ARM_IDENTIFICATION: {"runs": 10, "seed": CALIBRATION_SEED, "source_residual": True},
    },
    "generated_simarm_ok": {"visibility": "none", "arm_simulation": True},
}
DATASETS: tuple[str, ...] = (
    "source_1",
    "generated_ok",
    "generated_camera_ok",
    "generated_response_ok",
    "generated_arm_ok",
    "generated_simarm_ok",
    "sources_10",
    "sources_25",
)
# DemoGen (Xue et al., 2025), DP3 on the 8 simulated tasks: max/avg success (%) over 3 seeds, averaged over
# tasks. The paper has no camera-aware synthesis, hence no number for it.
PAPER: dict[str, tuple[int, int] | None] = {
    "source1": (16, 13),
    "demogen": (91, 88),
    "demogen_camera": None,
    "demogen_response": None,
    "demogen_arm": None,
    "demogen_simarm": None,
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
# The study measures budgets per dataset size; the response-orientation and identified-arm data are the plain
# data (same demos).
STUDY_SETTINGS: tuple[str, ...] = tuple(
    s for s in SETTINGS if s not in ("demogen_response", "demogen_arm", "demogen_simarm")
)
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
    """A setting this checkout cannot compute (e.g. camera-aware synthesis before it exists)."""


def visibility_supported() -> bool:
    """Whether the generation takes ``visibility`` from a generation config (camera-aware synthesis exists).

    Probed through the same function :func:`~demogen_gym.generation.cli.run_generation` uses to build its
    :class:`~demogen_gym.generation.pipeline.GenerationConfig`, so that a field the config has but the
    generation does not forward counts as missing: a "camera-aware" dataset made without it would be
    plain DemoGen under another name.
    """
    build = getattr(generation_cli, "_generation_config", None)
    if build is None:
        return False
    try:
        cfg = build({"visibility": "camera"}, 0.05, 0)
    except (TypeError, ValueError, DemoGenError):
        return False
    return getattr(cfg, "visibility", None) == "camera"


def generation_config(name: str) -> dict[str, Any]:
    """The generation config (``GenerateArgs.config``) of a DemoGen dataset.

    Raises:
        SettingUnavailable: for the camera-aware and response-orientation datasets when the generation has no
            ``visibility``.
    """
    config = SYNTHESIS[name]
    if visibility_supported():
        return dict(config)
    if "ee_orientation" in config or ARM_IDENTIFICATION in config or "arm_simulation" in config:
        raise SettingUnavailable(
            "response-orientation and identified-arm synthesis need the generation config's 'visibility'; this "
            "checkout's generation has none, so their cells are skipped"
        )
    if config["visibility"] != "none":
        raise SettingUnavailable(
            "camera-aware synthesis is not available: GenerationConfig has no 'visibility' field that the "
            "generation forwards (demogen_gym/generation/pipeline.py); its cells are skipped until it lands"
        )
    # Before the field exists the synthesis is the plain one; the config then says nothing, so that the data
    # are made again (with visibility="none" written) once it lands.
    return {}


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
        eval_seed: seed of the fixed evaluation configuration set.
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
    episodes: int = 20
    generated: int | None = None
    generated_scale: int = 1
    eval_seed: int = 0
    max_episode_steps: int | None = None
    device: str | None = None

    def config(self) -> DP3Config:
        """The DP3 configuration of every cell."""
        return get_config(self.config_name, **self.config_overrides)

    def steps(self, budget: int) -> int:
        """Optimiser steps of a run of ``budget`` pairs (what :func:`demogen_gym.training.train` takes)."""
        return math.ceil(budget / self.config().batch_size)

    def n_generated(self, task: str) -> int:
        """DemoGen demos generated for ``task``."""
        if self.generated is not None:
            return self.generated
        return self.generated_scale * (100 if n_objects(task) == 1 else 200)

    def cells(self) -> list[Cell]:
        """Every cell, task-major (so a task's table row completes before the next task starts)."""
        return [Cell(t, s, k, b) for t in self.tasks for b in self.budgets for s in self.settings for k in self.seeds]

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


# --- identities ------------------------------------------------------------------------
def digest(value: Any) -> str:
    """A short stable hash of a JSON-able value (key order does not matter)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:16]


def data_identity(plan: Plan, task: str, name: str) -> dict[str, Any]:
    """What a dataset depends on; a cached dataset with another identity is not reused.

    Raises:
        SettingUnavailable: for the camera-aware dataset before camera-aware synthesis exists.
    """
    if name == "source_1":
        return {"task": task, "kind": "collect", "episodes": 1, "seed": SOURCE_SEED}
    if name in SYNTHESIS:
        return {
            "task": task,
            "kind": "demogen",
            "source": data_identity(plan, task, "source_1"),
            "n": plan.n_generated(task),
            "mode": "random",
            "seed": GENERATION_SEED,
            "config": generation_config(name),
            "validated": "open-loop success",
        }
    episodes = int(name.rsplit("_", 1)[1])
    return {"task": task, "kind": "collect", "episodes": episodes, "seed": MORE_SOURCES_SEED}


def cell_identity(plan: Plan, cell: Cell) -> dict[str, Any]:
    """What a cell's result depends on (its config hash is :func:`digest` of this).

    The requested budget and ``min_epochs`` are in it, not the budget they resolve to: that one
    follows from the data, which follow deterministically from the rest.
    """
    return {
        "task": cell.task,
        "setting": cell.setting,
        "seed": cell.seed,
        "data": data_identity(plan, cell.task, SETTING_DATA[cell.setting]),
        "config": plan.config().to_dict(),
        "budget": cell.budget,
        "min_epochs": plan.min_epochs,
        "min_epochs_over": list(EPOCH_DATASETS) if plan.min_epochs else None,
        "episodes": plan.episodes,
        "eval_seed": plan.eval_seed,
        "max_episode_steps": plan.max_episode_steps,
    }


def config_hash(plan: Plan, cell: Cell) -> str:
    """The hash a cell file must carry to count as done for ``plan``."""
    return digest(cell_identity(plan, cell))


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


def cached_cell(plan: Plan, results: Path, cell: Cell) -> dict[str, Any] | None:
    """The cell's result if its file exists with the plan's config hash, else None."""
    record = read_json(cell_path(results, plan, cell))
    try:
        wanted = config_hash(plan, cell)
    except SettingUnavailable:
        return None
    if record is None or record.get("config_hash") != wanted or not record.get("eval"):
        return None
    return record


def cell_state(plan: Plan, results: Path, runs: Path, cell: Cell) -> str:
    """``done``, ``trained`` (evaluation missing), ``stale`` (a file of another config), ``unavailable`` or ``todo``."""
    try:
        wanted = config_hash(plan, cell)
    except SettingUnavailable:
        return "unavailable"
    record = read_json(cell_path(results, plan, cell))
    if record is not None and record.get("config_hash") == wanted and record.get("eval"):
        return "done"
    trained = read_json(run_dir(runs, plan, cell) / "train.json")
    if trained is not None and trained.get("config_hash") == wanted:
        return "trained"
    return "stale" if record is not None else "todo"


def load_cells(plan: Plan, results: Path) -> dict[Cell, dict[str, Any]]:
    """The finished cells of ``plan`` found under ``results`` (nothing is computed)."""
    records = {}
    for cell in plan.cells():
        record = cached_cell(plan, results, cell)
        if record is not None:
            records[cell] = record
    return records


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
    report = evaluate(task, str(folder / "ckpt.pt"), plan.episodes, plan.eval_seed, progress=False)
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


def prepare_data(
    plan: Plan, data_dir: Path, task: str, progress: bool = False, names: Sequence[str] | None = None
) -> dict[str, dict[str, Any]]:
    """Build (or reuse) the datasets of ``task`` the plan needs, each named by the hash of its identity.

    Args:
        plan: the plan.
        data_dir: the data cache (``data/sim_table``).
        task: env id.
        progress: progress bars.
        names: the datasets to build (default: all the plan's); an unavailable one is left out.

    Returns:
        ``{name: {"path", "identity", "episodes", "pairs", "seconds", ...}}``; the index is also kept
        in ``<task>/data.json``.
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
            if name in SYNTHESIS:
                source = Path(out["source_1"]["path"])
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
                report = validate_dataset(generated, chamfer_every=0, keep_successful=kept, progress=progress)
                entry = {
                    "path": str(kept),
                    "generated": report["episodes"],
                    "kept": report["successes"],
                    "generate_s": t_gen,
                    "validate_s": time.perf_counter() - t0 - t_gen,
                }
                print(
                    f"  {short(task)}: generated {n} DemoGen demos ({name}) in {t_gen:.0f} s, "
                    f"{report['successes']}/{n} succeed open-loop ({entry['validate_s']:.0f} s)",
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


def flat_twin(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]], results: Path) -> dict[str, Any] | None:
    """The flat-budget table's record of a floor cell whose floor does not raise its budget, re-keyed; or None.

    Such a cell trains for the same pairs, on the same data, with the same config and seed, and is
    evaluated on the same episodes as the flat-budget cell (``--quick`` without ``--min-epochs``);
    DP3 training reproduces bit for bit, so computing it again would repeat the flat cell. The
    record keeps the flat cell's figures and commit, takes this plan's hash and identity, and
    names its origin in ``same_as`` (the report counts such cells).
    """
    if not plan.min_epochs or resolved_budget(plan, cell, data) != cell.budget:
        return None
    flat = replace_plan(plan, min_epochs=0)
    record = cached_cell(flat, results, cell)
    if record is None:
        return None
    return {
        **record,
        "config_hash": config_hash(plan, cell),
        "identity": cell_identity(plan, cell),
        "same_as": f"{cell_stem(flat, cell)}.json",
    }


def floor_twin(plan: Plan, cell: Cell, results: Path) -> dict[str, Any] | None:
    """The epoch-floor table's record of a flat-budget cell that floor left at the flat budget, re-keyed; or None.

    The converse of :func:`flat_twin`, for a floor cell computed before its flat-budget cell (the
    budget study's 30k cells of a one-object task, whose 1-epoch cells trained for the same 30k
    pairs): the floor record counts only if it carries its own plan's config hash (the same cell but
    for ``min_epochs``) and says it trained for exactly this cell's budget.
    """
    if plan.min_epochs:
        return None
    stem = cell_stem(plan, cell)
    for path in sorted(cell_path(results, plan, cell).parent.glob(f"{stem}_e*.json")):
        epochs = path.stem[len(stem) + 2 :]
        if not epochs.isdigit() or int(epochs) < 1:
            continue
        record = cached_cell(replace_plan(plan, min_epochs=int(epochs)), results, cell)
        if record is None or record.get("same_as") or record.get("train", {}).get("budget") != cell.budget:
            continue
        return {
            **record,
            "config_hash": config_hash(plan, cell),
            "identity": cell_identity(plan, cell),
            "same_as": path.name,
        }
    return None


def twin(plan: Plan, cell: Cell, data: dict[str, dict[str, Any]], results: Path) -> dict[str, Any] | None:
    """The record of the other table's cell that trains and evaluates exactly as ``cell``, re-keyed; or None."""
    return flat_twin(plan, cell, data, results) if plan.min_epochs else floor_twin(plan, cell, results)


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

    Returns:
        The cell's record (the content of its result file).
    """
    record = cached_cell(plan, results, cell)
    if record is not None:
        return record
    record = twin(plan, cell, data, results)
    if record is not None:
        write_json(cell_path(results, plan, cell), record)
        return record
    t_start = time.perf_counter()
    wanted = config_hash(plan, cell)
    folder = run_dir(runs, plan, cell)
    ckpt, trained_path = folder / "ckpt.pt", folder / "train.json"
    dataset = data[SETTING_DATA[cell.setting]]
    trained = read_json(trained_path)
    if trained is None or trained.get("config_hash") != wanted or not ckpt.is_file():
        budget = resolved_budget(plan, cell, data)
        result = train([dataset["path"]], folder, plan.config(), budget, cell.seed, plan.device, progress=progress)
        log = read_json(folder / "train_log.json") or {}
        trained = {
            "config_hash": wanted,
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
            },
        }
        # The training is kept on its own (in the runs folder), so a run killed during evaluation does not
        # train again.
        write_json(trained_path, trained)
    report = evaluate(
        cell.task,
        str(ckpt),
        plan.episodes,
        plan.eval_seed,
        max_episode_steps=plan.max_episode_steps,
        device=plan.device,
        report=folder / "eval.json",
        progress=progress,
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
        },
        "identity": cell_identity(plan, cell),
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


def _data_job(plan: Plan, task: str, options: Options) -> tuple[str, dict[str, dict[str, Any]] | None, str | None]:
    try:
        return task, prepare_data(plan, options.data, task, options.progress), None
    except DemoGenError as err:
        return task, None, f"{type(err).__name__}: {err}"


def _cell_job(
    plan: Plan, cell: Cell, data: dict[str, dict[str, Any]], options: Options
) -> tuple[Cell, dict[str, Any] | None, str | None]:
    try:
        record = run_cell(plan, cell, data, options.results, options.runs, options.progress, options.keep_checkpoints)
        return cell, record, None
    except Exception as err:  # noqa: BLE001 (one cell's failure must not stop the others; it is reported)
        return cell, None, f"{type(err).__name__}: {err}\n{traceback.format_exc(limit=3)}"


def run(plan: Plan, options: Options = Options(), shard: tuple[int, int] = (0, 1)) -> dict[Cell, dict[str, Any]]:
    """Run every cell of ``plan`` (in this shard) that has no result file of the plan's config hash.

    The data of each task with work left are built first (in parallel across tasks with
    ``options.jobs`` > 1, under a per-task lock so that concurrent shards are safe), then the
    cells run, ``options.jobs`` at a time in 'spawn' worker processes.

    Args:
        plan: what to compute.
        options: folders, processes, progress.
        shard: ``(k, n)``: only the cells whose index in :meth:`Plan.cells` is k mod n.

    Returns:
        The records of this shard's finished cells (computed now or before).
    """
    k, n = shard
    cells = [c for j, c in enumerate(plan.cells()) if j % n == k]
    states = {c: cell_state(plan, options.results, options.runs, c) for c in cells}
    records = {c: r for c in cells if (r := cached_cell(plan, options.results, c)) is not None}
    unavailable = [c for c in cells if states[c] == "unavailable"]
    todo = [c for c in cells if states[c] not in ("done", "unavailable")]
    print(
        f"{len(cells)} cells: {len(records)} done, {len(unavailable)} unavailable, {len(todo)} to run "
        f"(results {options.results}, {options.jobs} job(s))",
        flush=True,
    )
    for cell in unavailable:
        print(f"  skip {cell.name()}: camera-aware synthesis is not available in this checkout", flush=True)
    t_start = time.perf_counter()
    tasks = list(dict.fromkeys(c.task for c in todo))
    data_by_task: dict[str, dict[str, dict[str, Any]]] = {}
    errors: dict[str, str] = {}
    on_ray = uses_ray(options.workers, options.ray_address)
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(options.jobs, _init_worker, (options.threads,)) if options.jobs > 1 and not on_ray else None
    try:
        if on_ray:
            data_jobs = _ray_data_jobs(plan, tasks, options)
        else:
            data_jobs = (
                pool.starmap(_data_job, [(plan, t, options) for t in tasks])
                if pool
                else [_data_job(plan, t, options) for t in tasks]
            )
        for task, data, error in data_jobs:
            if error is not None:
                # One task's failure (e.g. no generated demo survives validation) must not stop the others.
                errors[task] = error
                print(f"  {short(task)} failed: {error}", flush=True)
            else:
                data_by_task[task] = data
        jobs = [(plan, c, data_by_task[c.task], options) for c in todo if c.task in data_by_task]
        if on_ray:
            outcomes = _ray_cell_jobs(plan, jobs, options)
        else:
            outcomes = pool.imap_unordered(_star_cell_job, jobs) if pool else (_cell_job(*j) for j in jobs)
        durations: list[float] = []
        for i, (cell, record, error) in enumerate(outcomes, 1):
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


def _star_cell_job(job: tuple[Plan, Cell, dict[str, dict[str, Any]], Options]) -> Any:
    return _cell_job(*job)


def _ray_job(fn: Any, threads: int | None, *args: Any) -> Any:
    """``fn(*args)`` in a Ray worker, with the torch threads of a pool worker."""
    _init_worker(threads)
    return fn(*args)


def _ray_data_jobs(
    plan: Plan, tasks: Sequence[str], options: Options
) -> list[tuple[str, dict[str, dict[str, Any]] | None, str | None]]:
    """Each task's data built by one Ray task (in task order; the per-task lock still guards the folder)."""
    ray = start_ray(options.workers, options.ray_address, py_modules=[Path(__file__).parent])
    remote = ray.remote(num_cpus=1)(_ray_job)
    return ray.get([remote.remote(_data_job, options.threads, plan, t, options) for t in tasks])


def _ray_cell_jobs(
    plan: Plan, jobs: Sequence[tuple[Plan, Cell, dict[str, dict[str, Any]], Options]], options: Options
) -> Iterator[tuple[Cell, dict[str, Any] | None, str | None]]:
    """One Ray task per cell, yielded as they finish; the driver writes each finished cell's file too.

    A worker writes its cell file where it runs; on a cluster without a shared filesystem that is
    not the driver's disk, so the driver writes the returned record again (the same record on one
    machine, atomically).
    """
    ray = start_ray(options.workers, options.ray_address, py_modules=[Path(__file__).parent])
    remote = ray.remote(num_cpus=1)(_ray_job)
    pending = [remote.remote(_cell_job, options.threads, *job) for job in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        cell, record, error = ray.get(done[0])
        if record is not None:
            write_json(cell_path(options.results, plan, cell), record)
        yield cell, record, error


def hms(seconds: float) -> str:
    """``3725`` -> ``1h02m``, ``125`` -> ``2m05s``."""
    seconds = int(round(seconds))
    h, m, s = seconds // 3600, seconds // 60 % 60, seconds % 60
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def replace_plan(plan: Plan, **changes: Any) -> Plan:
    """A copy of ``plan`` with some fields changed."""
    return dataclasses.replace(plan, **changes)
