"""The paper's simulated results table: DP3 on 1 source, DemoGen from 1 source, 10 and 25 sources.

Per task, DP3 is trained and evaluated on four datasets, every one for the same budget of
obs-action pairs and over several training seeds:

* ``source1``: the single source demo (scripted expert, reset seed 0);
* ``demogen``: DemoGen demos generated from that one source (100 for one-object tasks,
  200 for two-object tasks, random targets over the generation range), replayed open-loop
  in simulation, of which only the successful ones are kept;
* ``sources10`` / ``sources25``: 10 / 25 expert demos collected from reset seed 1 on.

Each policy is evaluated on the fixed, seeded configuration set of
:mod:`demogen_gym.evaluation`, and the section "Simulated results (DP3)" of
``benchmarks/RESULTS.md`` gets max/avg success over the seeds beside the paper's numbers.

Everything is cached under ``--workdir``: the datasets (with ``data.json``), one run folder
per (task, setting, seed) and, next to it, that cell's result JSON; a rerun skips every
finished cell (and reuses a finished training whose evaluation was interrupted), so a long
run can be killed and restarted at will. A cached result is reused only if it was made
with the same configuration, budget, episodes and data.

Usage:
    python benchmarks/sim_table.py --quick              # 2-core CPU: 3 tasks, cpu config, 30k pairs, 20 episodes
    python benchmarks/sim_table.py --quick --dry-run    # the plan (cells, budgets, cache state), no training
    python benchmarks/sim_table.py                      # paper protocol (GPU): 8 tasks, paper config, 2M pairs, 50 ep
    python benchmarks/sim_table.py --report-only        # rewrite the RESULTS section from the cache
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import RESULTS, write_section  # noqa: E402

import demogen_gym  # noqa: E402,F401  (registers the ids)
from demogen_gym.collect import collect  # noqa: E402
from demogen_gym.dataset import load_dataset  # noqa: E402
from demogen_gym.envs.tasks import TASKS, task_class  # noqa: E402
from demogen_gym.evaluation import evaluate  # noqa: E402
from demogen_gym.exceptions import DemoGenError  # noqa: E402
from demogen_gym.generation.cli import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.policies.dp3 import CONFIGS, DP3Config, get_config  # noqa: E402
from demogen_gym.training import train  # noqa: E402
from demogen_gym.validation import validate_dataset  # noqa: E402

SECTION = "Simulated results (DP3)"
SETTINGS: tuple[str, ...] = ("source1", "demogen", "sources10", "sources25")
LABELS = {
    "source1": "1 source",
    "demogen": "DemoGen (1 source)",
    "sources10": "10 sources",
    "sources25": "25 sources",
}
# Which dataset each setting trains on.
SETTING_DATA = {"source1": "source_1", "demogen": "generated_ok", "sources10": "sources_10", "sources25": "sources_25"}
# DemoGen (Xue et al., 2025), DP3 on the 8 simulated tasks: max/avg success (%) over 3 seeds, averaged over tasks.
PAPER = {"source1": (16, 13), "demogen": (91, 88), "sources10": (70, 68), "sources25": (94, 91)}
QUICK_TASKS = ("DemoGen/PickCube-v0", "DemoGen/StackCube-v0", "DemoGen/HandlePress-v0")
# The cpu preset keeps the paper's 500 warm-up steps; at a 30k-pair budget (938 steps of 32) that would be
# half the run, so the quick plan warms up for 50 steps (~5 %, like 500 of the paper's 15.6k). And at 1.5 % of
# the paper's budget lr 1e-4 leaves DP3 far from converged (PickCube on DemoGen data: final loss 0.0030 at
# 1e-4, 0.0006 at 1e-3), so the quick plan trains at 1e-3.
QUICK_OVERRIDES: dict[str, Any] = {"lr_warmup_steps": 50, "lr": 1e-3}
# At the quick budget DP3 needs more distinct configurations than the paper's 100 / 200 demos (PickCube, seed 0,
# 30k pairs, 10 episodes: 93 kept demos -> 0 %, 284 -> 40 %); generation is cheap, so the quick plan makes 3x.
QUICK_GENERATED_SCALE = 3
SOURCE_SEED = 0  # reset seed of the one source demo
MORE_SOURCES_SEED = 1  # the 10 / 25 sources are collected from the seed after the first one
GENERATION_SEED = 0


@dataclass(frozen=True)
class Cell:
    """One (task, setting, seed) training + evaluation."""

    task: str
    setting: str
    seed: int

    def name(self) -> str:
        """Short label for progress lines."""
        return f"{short(self.task)} / {LABELS[self.setting]} / seed {self.seed}"


@dataclass(frozen=True)
class Plan:
    """Everything a table run depends on.

    Attributes:
        mode: ``quick``, ``full`` (only a label for the report).
        tasks: env ids.
        settings: subset of :data:`SETTINGS`.
        seeds: training seeds.
        config_name: DP3 preset.
        config_overrides: fields changed from the preset.
        budget: obs-action pairs per training run (the same for every setting).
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
    budget: int = 30_000
    episodes: int = 20
    generated: int | None = None
    generated_scale: int = 1
    eval_seed: int = 0
    max_episode_steps: int | None = None
    device: str | None = None

    def config(self) -> DP3Config:
        """The DP3 configuration of every cell."""
        return get_config(self.config_name, **self.config_overrides)

    def steps(self) -> int:
        """Optimiser steps per run (what :func:`demogen_gym.training.train` takes for the budget)."""
        return math.ceil(self.budget / self.config().batch_size)

    def n_generated(self, task: str) -> int:
        """DemoGen demos generated for ``task``."""
        if self.generated is not None:
            return self.generated
        return self.generated_scale * (100 if len(task_class(task).objects) == 1 else 200)

    def cells(self) -> list[Cell]:
        """Every cell, task-major (so a task's table row completes before the next task starts)."""
        return [Cell(t, s, k) for t in self.tasks for s in self.settings for k in self.seeds]

    def datasets(self) -> list[str]:
        """Datasets the settings need, in build order (the DemoGen data needs the one source)."""
        need = {SETTING_DATA[s] for s in self.settings}
        if "generated_ok" in need:
            need.add("source_1")
        return [d for d in ("source_1", "generated_ok", "sources_10", "sources_25") if d in need]


def short(task: str) -> str:
    """``DemoGen/PickCube-v0`` -> ``PickCube``."""
    return task.split("/")[-1].removesuffix("-v0")


def resolve_task(name: str) -> str:
    """An env id from an id or a short name (``PickCube``)."""
    if name in TASKS:
        return name
    for task in TASKS:
        if short(task).lower() == name.lower():
            return task
    raise ValueError(f"unknown task {name!r}; known: {[short(t) for t in TASKS]}")


# --- cache ---------------------------------------------------------------------------
def task_dir(workdir: Path, task: str) -> Path:
    """The task's folder (its datasets and runs)."""
    return workdir / short(task)


def run_dir(workdir: Path, cell: Cell) -> Path:
    """The cell's run folder (checkpoint, training log, evaluation report)."""
    return task_dir(workdir, cell.task) / cell.setting / f"seed{cell.seed}"


def cell_path(workdir: Path, cell: Cell) -> Path:
    """The cell's cached result, next to its run folder."""
    return run_dir(workdir, cell).with_suffix(".json")


def read_json(path: Path) -> dict[str, Any] | None:
    """The JSON object at ``path``, or None if missing or unreadable (a half-written file counts as missing)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


def write_json(path: Path, value: dict[str, Any]) -> None:
    """Write atomically: a kill mid-write must not leave a file that looks finished."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(value, indent=1))
    os.replace(tmp, path)


def data_identity(plan: Plan, task: str, name: str) -> dict[str, Any]:
    """What a dataset depends on; a cached dataset with another identity is rebuilt."""
    if name == "source_1":
        return {"kind": "collect", "episodes": 1, "seed": SOURCE_SEED}
    if name == "generated_ok":
        return {
            "kind": "demogen",
            "source": data_identity(plan, task, "source_1"),
            "n": plan.n_generated(task),
            "mode": "random",
            "seed": GENERATION_SEED,
            "validated": "open-loop success",
        }
    episodes = int(name.rsplit("_", 1)[1])
    return {"kind": "collect", "episodes": episodes, "seed": MORE_SOURCES_SEED}


def cell_identity(plan: Plan, cell: Cell) -> dict[str, Any]:
    """What a cell's result depends on; a cached result with another identity is recomputed."""
    return {
        "task": cell.task,
        "setting": cell.setting,
        "seed": cell.seed,
        "data": data_identity(plan, cell.task, SETTING_DATA[cell.setting]),
        "config": plan.config().to_dict(),
        "budget": plan.budget,
        "episodes": plan.episodes,
        "eval_seed": plan.eval_seed,
        "max_episode_steps": plan.max_episode_steps,
    }


def cached_cell(plan: Plan, workdir: Path, cell: Cell) -> dict[str, Any] | None:
    """The cell's cached record if it matches the plan (it may hold the training only)."""
    record = read_json(cell_path(workdir, cell))
    if record is None or record.get("identity") != cell_identity(plan, cell):
        return None
    return record


def cell_state(plan: Plan, workdir: Path, cell: Cell) -> str:
    """``done``, ``trained`` (evaluation missing) or ``todo``."""
    record = cached_cell(plan, workdir, cell)
    if record is None:
        return "todo"
    return "done" if record.get("eval") else "trained"


# --- data ----------------------------------------------------------------------------
def _dataset_summary(path: Path) -> dict[str, Any]:
    ds = load_dataset(path)
    return {"episodes": ds.num_episodes, "pairs": ds.num_steps}


def prepare_data(plan: Plan, workdir: Path, task: str, progress: bool = False) -> dict[str, dict[str, Any]]:
    """Build (or reuse) the datasets of ``task`` the plan needs.

    Returns:
        ``{name: {"path", "identity", "episodes", "pairs", "seconds", ...}}``, also kept in ``data.json``.
    """
    root = task_dir(workdir, task) / "data"
    index_path = root / "data.json"
    index = read_json(index_path) or {}
    for name in plan.datasets():
        identity = data_identity(plan, task, name)
        entry = index.get(name)
        if entry is not None and entry.get("identity") == identity and Path(entry["path"]).exists():
            continue
        t0 = time.perf_counter()
        if name == "generated_ok":
            source = Path(index["source_1"]["path"])
            generated, kept = root / "generated.zarr", root / "generated_ok.zarr"
            n = plan.n_generated(task)
            args = GenerateArgs(str(source), n, "random", False, GENERATION_SEED)
            # run_generation resumes a partial output of the same arguments (recorded before it starts, so that a
            # run killed mid-generation resumes); another count starts over.
            wanted = {"n": n, "source": identity["source"]}
            overwrite = index.get("generated") != wanted
            index["generated"] = wanted
            write_json(index_path, index)
            run_generation(args, generated, overwrite=overwrite, progress=progress, commit_every=10)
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
                f"  {short(task)}: generated {n} DemoGen demos in {t_gen:.0f} s, {report['successes']}/{n} succeed "
                f"open-loop ({entry['validate_s']:.0f} s)",
                flush=True,
            )
        else:
            episodes = identity["episodes"]
            out = root / f"{name}.zarr"
            stats = collect(task, episodes, identity["seed"], out, overwrite=True, progress=progress)
            entry = {"path": str(out), "tried": stats.tried, "lengths": list(stats.lengths)}
            print(
                f"  {short(task)}: collected {episodes} expert demo(s) from seed {identity['seed']} "
                f"({stats.tried} tried) in {time.perf_counter() - t0:.0f} s",
                flush=True,
            )
        entry.update(identity=identity, seconds=time.perf_counter() - t0, **_dataset_summary(Path(entry["path"])))
        index[name] = entry
        write_json(index_path, index)
    return {name: index[name] for name in plan.datasets()}


# --- cells ---------------------------------------------------------------------------
def run_cell(
    plan: Plan,
    workdir: Path,
    cell: Cell,
    data: dict[str, dict[str, Any]],
    progress: bool = False,
    keep_checkpoint: bool = True,
) -> dict[str, Any]:
    """Train and evaluate one cell, reusing whatever of it is cached.

    Returns:
        The cell's record: ``identity``, ``train`` and ``eval`` summaries.
    """
    path, folder = cell_path(workdir, cell), run_dir(workdir, cell)
    record = cached_cell(plan, workdir, cell)
    if record is not None and record.get("eval"):
        return record
    ckpt = folder / "ckpt.pt"
    if record is None or not ckpt.is_file():
        dataset = data[SETTING_DATA[cell.setting]]
        result = train([dataset["path"]], folder, plan.config(), plan.budget, cell.seed, plan.device, progress=progress)
        log = read_json(folder / "train_log.json") or {}
        record = {
            "identity": cell_identity(plan, cell),
            "train": {
                "steps": result.steps,
                "obs_action_pairs": result.obs_action_pairs,
                "seconds": result.seconds,
                "final_loss": float(np.mean(result.losses[-50:])),
                "episodes": dataset["episodes"],
                "windows": log.get("windows"),
                "device": log.get("device"),
                "device_name": _device_name(log.get("device")),
                "torch_threads": _torch_threads(),
            },
        }
        # The training is cached on its own, so a run killed during evaluation does not train again.
        write_json(path, record)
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
    record["eval"] = {
        "success_rate": report.success_rate,
        "successes": int(sum(r.success for r in report.results)),
        "episodes": report.episodes,
        "seconds": report.seconds,
    }
    write_json(path, record)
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


def run(
    plan: Plan,
    workdir: str | Path,
    results_path: str | Path | None = RESULTS,
    command: str = "python benchmarks/sim_table.py",
    progress: bool = False,
    keep_checkpoints: bool = True,
    shard: tuple[int, int] = (0, 1),
) -> dict[Cell, dict[str, Any]]:
    """Run every cell of ``plan`` not already cached, writing the RESULTS section after each task.

    Args:
        plan: the table to compute.
        workdir: datasets, run folders and cached results.
        results_path: the RESULTS.md to update (None: do not write).
        command: the reproduce command written in the section.
        progress: show the training / evaluation progress bars.
        keep_checkpoints: keep each ``ckpt.pt`` after its evaluation (a ``paper`` one is 1 GB).
        shard: ``(k, n)``: run only the cells whose index in :meth:`Plan.cells` is k mod n, so that
            n processes share a machine's cores (the datasets must be built first: they are
            shared, and building them is not safe to run twice at once).

    Returns:
        The finished cells' records.
    """
    workdir = Path(workdir)
    k, n = shard
    cells = [c for j, c in enumerate(plan.cells()) if j % n == k]
    records: dict[Cell, dict[str, Any]] = {}
    data_by_task: dict[str, dict[str, dict[str, Any]]] = {}
    errors: dict[str, str] = {}
    computed: list[float] = []  # wall time of the cells computed now, for the ETA
    t_start = time.perf_counter()
    todo = sum(cell_state(plan, workdir, c) != "done" for c in cells)
    print(f"{SECTION}: {len(cells)} cells, {len(cells) - todo} cached, {todo} to run under {workdir}", flush=True)
    i = 0
    for task in plan.tasks:
        try:
            data_by_task[task] = prepare_data(plan, workdir, task, progress)
            for cell in (c for c in cells if c.task == task):
                i += 1
                state = cell_state(plan, workdir, cell)
                t0 = time.perf_counter()
                record = run_cell(plan, workdir, cell, data_by_task[task], progress, keep_checkpoints)
                records[cell] = record
                tr, ev = record["train"], record["eval"]
                line = (
                    f"[{i}/{len(cells)}] {cell.name()}: success {ev['successes']}/{ev['episodes']} "
                    f"(train {tr['steps']} steps {tr['seconds']:.0f} s, eval {ev['seconds']:.0f} s)"
                )
                if state == "done":
                    print(line + " [cached]", flush=True)
                    continue
                computed.append(time.perf_counter() - t0)
                todo -= 1
                eta = np.mean(computed) * todo
                print(f"{line}; {_hms(time.perf_counter() - t_start)} elapsed, ETA {_hms(eta)}", flush=True)
        except DemoGenError as err:
            # One task's failure (e.g. no generated demo survives validation) must not stop the others.
            errors[task] = f"{type(err).__name__}: {err}"
            print(f"  {short(task)} failed: {errors[task]}", flush=True)
        if results_path is not None:
            body = section_text(plan, records, data_by_task, errors)
            write_section(SECTION, command, body, Path(results_path))
    print(f"{SECTION}: done in {_hms(time.perf_counter() - t_start)}", flush=True)
    if results_path is not None:
        print(f"section written to {results_path}", flush=True)
    return records


def cached_records(plan: Plan, workdir: str | Path) -> tuple[dict[Cell, dict[str, Any]], dict[str, dict[str, Any]]]:
    """The finished cells and the datasets found in ``workdir`` for ``plan`` (nothing is computed)."""
    workdir = Path(workdir)
    records = {}
    for cell in plan.cells():
        record = cached_cell(plan, workdir, cell)
        if record is not None and record.get("eval"):
            records[cell] = record
    data = {}
    for task in plan.tasks:
        index = read_json(task_dir(workdir, task) / "data" / "data.json") or {}
        data[task] = {n: index[n] for n in plan.datasets() if n in index}
    return records, data


# --- report --------------------------------------------------------------------------
def _hms(seconds: float) -> str:
    seconds = int(round(seconds))
    h, m, s = seconds // 3600, seconds // 60 % 60, seconds % 60
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def _times(x: float) -> str:
    return f"{x:.1f}x" if x < 10 else f"{x:.0f}x"


def _max_avg(rates: Sequence[float]) -> str:
    return f"{100 * max(rates):.0f}/{100 * float(np.mean(rates)):.0f}"


def section_text(
    plan: Plan,
    records: dict[Cell, dict[str, Any]],
    data: dict[str, dict[str, dict[str, Any]]],
    errors: dict[str, str] | None = None,
) -> str:
    """The RESULTS.md section body: the success table beside the paper's, the data, the protocol and the timings.

    Cells missing from ``records`` show as ``–`` (or with the number of seeds done), so a
    partial run reports what it has.
    """
    errors = errors or {}
    cfg = plan.config()
    n_seeds = len(plan.seeds)
    rates: dict[tuple[str, str], list[float]] = {}
    for cell, record in records.items():
        rates.setdefault((cell.task, cell.setting), []).append(record["eval"]["success_rate"])
    done = sum(len(v) for v in rates.values())

    head = "| task | " + " | ".join(LABELS[s] for s in plan.settings) + " |"
    rule = "|---|" + "---|" * len(plan.settings)
    rows = []
    for task in plan.tasks:
        cells = []
        for s in plan.settings:
            r = rates.get((task, s))
            text = "–" if not r else _max_avg(r) + ("" if len(r) == n_seeds else f" ({len(r)}/{n_seeds} seeds)")
            cells.append(text)
        note = " (failed, see below)" if task in errors else ""
        rows.append(f"| {short(task)}{note} | " + " | ".join(cells) + " |")
    mean_cells = []
    for s in plan.settings:
        per_task = [rates[(t, s)] for t in plan.tasks if (t, s) in rates]
        if not per_task:
            mean_cells.append("–")
            continue
        mx = np.mean([max(r) for r in per_task])
        avg = np.mean([np.mean(r) for r in per_task])
        mean_cells.append(f"**{100 * mx:.0f}/{100 * avg:.0f}**" + ("" if len(per_task) == len(plan.tasks) else "*"))
    rows.append("| mean over tasks (this run) | " + " | ".join(mean_cells) + " |")
    rows.append(
        "| paper: DP3, mean over 8 tasks | " + " | ".join(f"{PAPER[s][0]}/{PAPER[s][1]}" for s in plan.settings) + " |"
    )

    overrides = ", ".join(f"{k}={v}" for k, v in plan.config_overrides.items()) or "none"
    devices = sorted(
        {
            f"{r['train'].get('device_name') or r['train'].get('device')}"
            + (f" ({r['train']['torch_threads']} torch threads)" if r["train"].get("torch_threads") else "")
            for r in records.values()
        }
    )
    n_gen = {plan.n_generated(t) for t in plan.tasks}
    limit = f"{plan.max_episode_steps} steps" if plan.max_episode_steps else "the task's own limit"
    lines = [
        f"Mode `{plan.mode}`: {done}/{len(plan.cells())} cells done. DP3 per task on (a) the 1 source demo, "
        "(b) DemoGen demos generated from that same source, (c) 10 and (d) 25 expert source demos. Each cell: "
        "**max/avg success (%) over "
        f"{n_seeds} training seeds** ({', '.join(map(str, plan.seeds))}), each policy evaluated on "
        f"{plan.episodes} episodes of the fixed configuration set of `demogen_gym.evaluation` (evaluation range, "
        f"configuration seed {plan.eval_seed}, {limit}). The paper's row is its DP3 average over its 8 tasks; "
        "the mean row here averages the tasks above (`*`: not every task has that setting yet).",
        "",
        head,
        rule,
        *rows,
        "",
        "Protocol:",
        "",
        f"- Budget: the same **{plan.budget:,} obs-action pairs** for every setting "
        f"({plan.steps():,} steps x batch {cfg.batch_size}), so a small dataset is seen for more epochs, not more.",
        f"- DP3 config `{plan.config_name}` (overrides: {overrides}): U-Net {list(cfg.down_dims)}, point encoder "
        f"{list(cfg.encoder_channels)} -> {cfg.encoder_output_dim}, To/H/Ta {cfg.n_obs_steps}/{cfg.horizon}/"
        f"{cfg.n_action_steps}, lr {cfg.lr:g} (warm-up {cfg.lr_warmup_steps} steps, {cfg.lr_scheduler}), "
        f"EMA {'on' if cfg.use_ema else 'off'}, DDIM {cfg.num_inference_steps} inference steps.",
        f"- Sources: the scripted expert's successful episodes on the evaluation range; the 1 source is reset seed "
        f"{SOURCE_SEED}, the 10 / 25 sources are the first successes from reset seed {MORE_SOURCES_SEED} on.",
        f"- DemoGen: {' / '.join(map(str, sorted(n_gen)))} demos per task"
        + (
            f" ({plan.generated_scale} x the paper's 100 for one-object tasks, 200 for two-object tasks)"
            if plan.generated is None
            else ""
        )
        + f" at random targets over the generation range (seed {GENERATION_SEED}) from the 1 source; "
        "**every generated demo was replayed open-loop in simulation and only the successful ones were kept** "
        "for training.",
        f"- Training device(s): {', '.join(devices) if devices else '–'}.",
    ]

    data_rows = []
    for task in plan.tasks:
        d = data.get(task, {})
        gen = d.get("generated_ok")
        kept = f"{gen['kept']}/{gen['generated']}" if gen else "–"
        pairs = []
        for s in plan.settings:
            entry = d.get(SETTING_DATA[s])
            pairs.append(
                f"{entry['episodes']} / {entry['pairs']:,} ({_times(plan.budget / max(entry['pairs'], 1))})"
                if entry
                else "–"
            )
        data_rows.append(f"| {short(task)} | {len(task_class(task).objects)} | {kept} | " + " | ".join(pairs) + " |")
    lines += [
        "",
        "Data per setting: episodes / stored obs-action pairs (budget / pairs: how often each pair is drawn):",
        "",
        "| task | objects | DemoGen kept | " + " | ".join(LABELS[s] for s in plan.settings) + " |",
        "|---|---|---|" + "---|" * len(plan.settings),
        *data_rows,
    ]

    time_rows, grand_total = [], 0.0
    for task in plan.tasks:
        d = data.get(task, {})
        collect_s = sum(d[n]["seconds"] for n in ("source_1", "sources_10", "sources_25") if n in d)
        gen = d.get("generated_ok", {})
        mine = [r for c, r in records.items() if c.task == task]
        train_s = [r["train"]["seconds"] for r in mine]
        eval_s = [r["eval"]["seconds"] for r in mine]
        total = collect_s + gen.get("generate_s", 0) + gen.get("validate_s", 0) + sum(train_s) + sum(eval_s)
        grand_total += total
        time_rows.append(
            f"| {short(task)} | {collect_s:.0f} | {gen.get('generate_s', 0):.0f} | {gen.get('validate_s', 0):.0f} | "
            f"{np.mean(train_s) if train_s else 0:.0f} | {np.mean(eval_s) if eval_s else 0:.0f} | {len(mine)} | "
            f"{_hms(total)} |"
        )
    lines += [
        "",
        "Time (s; train and evaluation are means per cell, total is everything for the task):",
        "",
        "| task | collect (all sources) | generate | validate | train / cell | evaluate / cell | cells | total |",
        "|---|---|---|---|---|---|---|---|",
        *time_rows,
        f"| all tasks | | | | | | {len(records)} | {_hms(grand_total)} |",
    ]
    if errors:
        lines += ["", "Failures:", "", *(f"- {short(t)}: {e}" for t, e in errors.items())]
    return "\n".join(lines)


# --- command line --------------------------------------------------------------------
def _parse_override(text: str) -> tuple[str, Any]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise ValueError(f"--set expects NAME=VALUE, got {text!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value  # a bare string, e.g. --set lr_scheduler=constant
    # DP3Config's sequence fields are tuples; JSON gives lists.
    return name, tuple(parsed) if isinstance(parsed, list) else parsed


def plan_from_args(args: argparse.Namespace) -> Plan:
    """The plan of the command line: the quick or full defaults, then the explicit options."""
    quick = args.quick
    tasks = tuple(resolve_task(t) for t in args.env) if args.env else (QUICK_TASKS if quick else tuple(TASKS))
    config_name = args.config or ("cpu" if quick else "paper")
    overrides = dict(QUICK_OVERRIDES) if quick and config_name == "cpu" else {}
    overrides.update(dict(_parse_override(s) for s in args.set))
    plan = Plan(
        mode="quick" if quick else "full",
        tasks=tasks,
        settings=tuple(args.settings or SETTINGS),
        seeds=tuple(range(args.seeds)),
        config_name=config_name,
        config_overrides=overrides,
        budget=args.budget or (30_000 if quick else 2_000_000),
        episodes=args.episodes or (20 if quick else 50),
        generated=args.generated,
        generated_scale=args.generated_scale or (QUICK_GENERATED_SCALE if quick else 1),
        max_episode_steps=args.max_episode_steps,
        device=args.device,
    )
    plan.config()  # fail now on a bad override, not after the data are built
    return plan


def describe(plan: Plan, workdir: Path) -> str:
    """The plan as text: protocol, datasets and cells with their cache state."""
    cfg = plan.config()
    lines = [
        f"mode {plan.mode}: {len(plan.tasks)} tasks x {len(plan.settings)} settings x {len(plan.seeds)} seeds "
        f"= {len(plan.cells())} cells",
        f"config {plan.config_name} {plan.config_overrides or ''}: U-Net {list(cfg.down_dims)}, batch "
        f"{cfg.batch_size}, warm-up {cfg.lr_warmup_steps}",
        f"budget {plan.budget:,} obs-action pairs = {plan.steps():,} steps per cell (every setting)",
        f"evaluation: {plan.episodes} episodes, configuration seed {plan.eval_seed}, "
        f"limit {plan.max_episode_steps or 'task default'}",
        f"workdir {workdir}",
    ]
    for task in plan.tasks:
        data = []
        for name in plan.datasets():
            ident = data_identity(plan, task, name)
            data.append(
                f"{name} ({plan.n_generated(task)} generated, validated)"
                if name == "generated_ok"
                else f"{name} ({ident['episodes']} from seed {ident['seed']})"
            )
        lines.append(f"{short(task)} ({len(task_class(task).objects)} object(s)): data {', '.join(data)}")
        for cell in (c for c in plan.cells() if c.task == task):
            lines.append(
                f"  {LABELS[cell.setting]:<20} seed {cell.seed}: {plan.budget:,} pairs, {plan.episodes} episodes "
                f"[{cell_state(plan, workdir, cell)}]"
            )
    states = [cell_state(plan, workdir, c) for c in plan.cells()]
    lines.append(f"cache: {states.count('done')} done, {states.count('trained')} trained, {states.count('todo')} todo")
    return "\n".join(lines)


_RUN_ONLY = {"--report-only": 0, "--prepare-only": 0, "--dry-run": 0, "--shard": 1, "--threads": 1}
"""Options that say how a run is carried out, not what it measures (with their value counts)."""


def reproduce_command(tokens: Sequence[str]) -> str:
    """The section's reproduce line: the plan's own options, in one process and in shards.

    ``--report-only``, ``--shard`` and the like are dropped, so the section written by a
    ``--report-only`` after sharded runs names the commands that make the results, not itself.
    """
    kept, skip = [], 0
    for token in tokens:
        if skip:
            skip -= 1
            continue
        name = token.split("=", 1)[0]
        if name in _RUN_ONLY:
            skip = 0 if "=" in token else _RUN_ONLY[name]
            continue
        kept.append(token)
    base = " ".join(["python benchmarks/sim_table.py", *kept])
    # write_section puts the whole line in backquotes; the inner ones split it into commands.
    return (
        f"{base}` in one process, or `{base} --prepare-only`, then `{base} --threads 1 --shard K/2` for "
        f"K = 0, 1 in parallel, then `{base} --report-only"
    )


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring); returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2-core CPU plan (cpu config, 30k pairs, 20 episodes)")
    parser.add_argument("--env", nargs="+", default=None, help="tasks (ids or short names; default by mode)")
    parser.add_argument("--settings", nargs="+", choices=SETTINGS, default=None, help="subset of the settings")
    parser.add_argument("--seeds", type=int, default=3, help="training seeds 0..N-1")
    parser.add_argument("--workdir", default="runs/sim_table", help="datasets, runs and cached results")
    parser.add_argument("--config", choices=sorted(CONFIGS), default=None, help="DP3 preset (cpu quick, paper full)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a DP3Config field")
    parser.add_argument("--budget", type=int, default=None, help="obs-action pairs per run (30k quick, 2M full)")
    parser.add_argument("--episodes", type=int, default=None, help="evaluation episodes (20 quick, 50 full)")
    parser.add_argument("--generated", type=int, default=None, help="DemoGen demos per task (default 100 / 200)")
    parser.add_argument(
        "--generated-scale", type=int, default=None, help="x the paper's 100 / 200 demos (3 quick, 1 full)"
    )
    parser.add_argument(
        "--shard",
        default=None,
        metavar="K/N",
        help="run only cells K, K+N, K+2N, ... (0-based; after --prepare-only, run N shards in parallel)",
    )
    parser.add_argument("--prepare-only", action="store_true", help="build every task's datasets and stop")
    parser.add_argument("--max-episode-steps", type=int, default=None, help="evaluation limit (the task's own)")
    parser.add_argument("--device", default=None, help="torch device (CUDA when available)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (torch's default)")
    parser.add_argument(
        "--keep-checkpoints",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep ckpt.pt after evaluation (default: yes quick, no full: a paper checkpoint is 1 GB)",
    )
    parser.add_argument("--results", default=str(RESULTS), help="RESULTS.md to update")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and the cache state, run nothing")
    parser.add_argument("--report-only", action="store_true", help="rewrite the section from the cache")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bars")
    args = parser.parse_args(argv)
    try:
        plan = plan_from_args(args)
    except (ValueError, TypeError) as err:
        parser.error(str(err))
    shard = (0, 1)
    if args.shard:
        try:
            k, n = (int(v) for v in args.shard.split("/"))
            if not 0 <= k < n:
                raise ValueError
        except ValueError:
            parser.error(f"--shard must be K/N with 0 <= K < N, got {args.shard!r}")
        shard = (k, n)
    workdir = Path(args.workdir)
    command = reproduce_command(sys.argv[1:] if argv is None else [])
    if args.dry_run:
        print(describe(plan, workdir))
        return 0
    if args.report_only:
        records, data = cached_records(plan, workdir)
        write_section(SECTION, command, section_text(plan, records, data), Path(args.results))
        print(f"{len(records)}/{len(plan.cells())} cells from {workdir} -> {args.results}")
        return 0
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    keep = plan.mode == "quick" if args.keep_checkpoints is None else args.keep_checkpoints
    if args.prepare_only:
        for task in plan.tasks:
            prepare_data(plan, workdir, task, progress)
        print(describe(plan, workdir), flush=True)
        return 0
    print(describe(plan, workdir), flush=True)
    # A shard writes no section (it knows only its own cells): --report-only after all shards.
    run(plan, workdir, None if shard[1] > 1 else args.results, command, progress, keep, shard)
    return 0


if __name__ == "__main__":
    sys.exit(main())
