"""The paper's simulated DP3 table, held-out protocol: 1 source, DemoGen from 1 source, 10 and 25 sources.

Per task (the 8 MetaWorld tasks and the 3 robosuite tasks), DP3 is trained and evaluated on
the headline columns (:data:`simtable.core.HEADLINE`), every one for the same budget of
obs-action pairs and over 3 training seeds:

* ``source1``: the single source demo (scripted expert, reset seed 0);
* ``demogen_published``: DemoGen as published: the paper's synthesis and timing (generation
  config ``visibility="none"``, ``tracking_lag=0``, ``settle_steps=0``, ``skill_lead=0``), every
  generated demo trained on (100 demos for one-object tasks, 200 for two-object tasks, x3 quick,
  random targets over the generation range);
* ``demogen``: DemoGen with this project's defaults (fitted tracking lag, settle frames, skill
  lead-in), replayed open-loop in simulation, only the successful demos kept;
* ``demogen_twin``: the same with the EE pose of a simulated arm started wrong (weld time constant
  x2 where the arm has a weld, joint damping x0.5, masses x1.25) and fitted from the one source
  (:func:`demogen_gym.robots.arm_simulation.fit_twin`): what a user with a real robot can reproduce;
* ``sources10`` / ``sources25``: 10 / 25 expert demos collected from reset seed 1 on;
* ``demogen_simarm`` (**oracle**): the EE pose of the evaluation simulator's own arm, an exact
  twin; shown, marked, never in a goal.

On request (``--settings``): ``demogen_camera`` (camera-aware synthesis), ``demogen_response``
(the targets' EE orientation), ``demogen_arm`` (an arm model identified from 10 calibration runs).

Each policy is evaluated on 50 configurations of the evaluation's own seed stream, held out of
every training configuration (sources within 1 cm, calibration runs within 1 cm, generated
targets within 1 mm: :func:`simtable.core.protocol_record`); the protocol record is stored in
every cell file. The report gives every figure with a 95 % interval from resampling seeds and
episodes, and each goal's verdict from the interval of its difference or ratio.

Results accumulate: each finished cell writes one small JSON file (atomically) under
``benchmarks/results/sim_table/<mode>/<task>/``, beside the task's data manifest ``data.json``
(content hashes), all to be committed; a rerun skips every cell whose file carries the current
identity (protocol, data content, training config and budget, code versions), so the table fills
over several runs and machines, and ``--report-only`` writes the section "Simulated results
(DP3)" of its page ``benchmarks/results/sim_table.md``, and the headline table and goals first in the
index ``benchmarks/RESULTS.md``, from those files alone. Data are regenerated
deterministically from seeds under ``data/sim_table/``; checkpoints go to ``runs/sim_table/``
(neither is in git).

Resuming: a killed run loses only its unfinished cells; a cell whose training finished but whose
evaluation did not is evaluated without training again (so is a kept checkpoint whose training
identity is unchanged under a new evaluation), and a cell killed while training resumes from its
last periodic checkpoint, so a kill costs at most a tenth of a cell's training. A cell of
another plan with exactly the same identity (a flat-budget cell whose 1-epoch floor does not
raise it) is taken over (``same_as``) instead of computed again.

Modes:

* ``--quick``: the 2-core CPU protocol: ``cpu`` config (lr 1e-3, 50 warm-up steps), the larger of
  30k pairs and 1 epoch over the task's largest dataset, 50 evaluation episodes, 3x the paper's
  generated demos.
* default (``paper``): the GPU protocol: ``paper`` config (the paper's horizons To/H/Ta 2/4/3,
  U-Net 512/1024/2048, batch 128), 50 episodes, and per task a budget of the larger of 2M pairs
  and **2,000 epochs over the task's largest dataset** (``--min-epochs``).
* ``--budget-study``: success against budget for two tasks (PickCube, StackCube), each setting,
  budgets 15k / 30k / 60k / 120k pairs (quick); its 30k cells are the quick table's.

Usage:
    python benchmarks/sim_table.py --quick --dry-run                 # the plan and what is done
    python benchmarks/sim_table.py --quick --jobs 2 --background     # run, 2 processes, log in logs/
    python benchmarks/sim_table.py --quick --budget-study --jobs 2 --background
    python benchmarks/sim_table.py --quick --shard K/N               # machine K of N (commit the cell files)
    python benchmarks/sim_table.py --quick --workers 8 [--ray-address A]  # one Ray task per cell
    python benchmarks/sim_table.py --quick --report-only             # page, index entry + plot from the cell files
    python benchmarks/sim_table.py --jobs 1 --background             # the paper protocol, on a GPU
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).parent))
from _results import RESULTS, page_path, write_section  # noqa: E402
from simtable.core import (  # noqa: E402
    ALL_TASKS,
    DATA_DIR,
    EPOCH_DATASETS,
    HEADLINE,
    ORACLE,
    PAPER_MIN_EPOCHS,
    QUICK_GENERATED_SCALE,
    QUICK_OVERRIDES,
    RESULTS_DIR,
    RUNS_DIR,
    SETTINGS,
    STUDY_BUDGETS,
    STUDY_SETTINGS,
    STUDY_TASKS,
    Cell,
    Options,
    Plan,
    budget_label,
    cell_data,
    cell_state,
    data_identity,
    install_sigterm_exit,
    load_cells,
    n_objects,
    prepare_data,
    resolve_task,
    resolved_budget,
    run,
    same_identity,
    short,
    stale_cells,
)
from simtable.report import section_text, study_plot, table_text  # noqa: E402

from demogen_gym.distributed import add_worker_args, uses_ray  # noqa: E402
from demogen_gym.exceptions import DemoGenError  # noqa: E402
from demogen_gym.policies.dp3 import CONFIGS  # noqa: E402

SECTION = "Simulated results (DP3)"
PAGE = "sim_table"
"""Its page, ``benchmarks/results/sim_table.md``; the index shows the headline table first."""
PAPER_BUDGET = 2_000_000
# The paper-config study: the same doubling, around the paper protocol's 2M floor.
PAPER_STUDY_BUDGETS = (500_000, 1_000_000, 2_000_000, 4_000_000)
SCRIPT = "python benchmarks/sim_table.py"
QUICK_MIN_EPOCHS = 1
"""The quick table's floor: every column at least one epoch over the task's largest dataset."""
EPISODES = 50
"""Evaluation episodes per cell (both protocols)."""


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


def probe_plan(task: str, setting: str) -> Plan:
    """The 1-epoch quick table's plan of one task and setting: what a probe trains and evaluates under."""
    return plan_from_args(
        build_parser().parse_args(["--quick", "--min-epochs", "1", "--env", task, "--settings", setting])
    )


def plan_from_args(args: argparse.Namespace, study: bool | None = None) -> Plan:
    """The table plan (``study=False``) or the budget-study plan (``study=True``) of the command line.

    ``--env``, ``--budget`` / ``--budgets`` and ``--min-epochs`` apply to the plan that
    ``--budget-study`` selects; the other one keeps its defaults (so that ``--report-only``
    renders both).
    """
    study = args.budget_study if study is None else study
    own = study == args.budget_study
    quick = args.quick
    mode = "quick" if quick else "paper"
    default_tasks = STUDY_TASKS if study else ALL_TASKS
    tasks = tuple(resolve_task(t) for t in args.env) if own and args.env else default_tasks
    config_name = args.config or ("cpu" if quick else "paper")
    overrides = dict(QUICK_OVERRIDES) if quick and config_name == "cpu" else {}
    overrides.update(dict(_parse_override(s) for s in args.set))
    if own and args.budgets:
        budgets = tuple(args.budgets)
    elif study:
        budgets = STUDY_BUDGETS if quick else PAPER_STUDY_BUDGETS
    else:
        budgets = (30_000 if quick else PAPER_BUDGET,)
    if not study and len(budgets) != 1:
        raise ValueError("the table takes one --budgets value (several are for --budget-study)")
    if own and args.min_epochs is not None:
        min_epochs = args.min_epochs
    else:
        # The study measures the budget itself; only the paper table raises it to an epoch count.
        # The table trains every setting at least one epoch over the task's largest dataset (quick) or the paper's
        # 2,000 (paper), so no column is under-trained by its size.
        min_epochs = 0 if study else (QUICK_MIN_EPOCHS if quick else PAPER_MIN_EPOCHS)
    plan = Plan(
        mode=mode,
        tasks=tasks,
        settings=tuple(args.settings or (STUDY_SETTINGS if study else HEADLINE)),
        seeds=tuple(range(args.seeds)),
        config_name=config_name,
        config_overrides=overrides,
        budgets=budgets,
        min_epochs=min_epochs,
        episodes=args.episodes or EPISODES,
        generated=args.generated,
        generated_scale=args.generated_scale or (QUICK_GENERATED_SCALE if quick else 1),
        max_episode_steps=args.max_episode_steps,
        device=args.device,
    )
    plan.config()  # fail now on a bad override, not after the data are built
    return plan


def describe(plan: Plan, options: Options) -> str:
    """The plan as text: protocol, datasets and cells with their state."""
    cfg = plan.config()
    budgets = ", ".join(f"{b:,} ({plan.steps(b):,} steps)" for b in plan.budgets)
    lines = [
        f"mode {plan.mode}: {len(plan.tasks)} tasks x {len(plan.settings)} settings x {len(plan.seeds)} seeds"
        + (f" x {len(plan.budgets)} budgets" if len(plan.budgets) > 1 else "")
        + f" = {len(plan.cells())} cells",
        f"config {plan.config_name} {plan.config_overrides or ''}: U-Net {list(cfg.down_dims)}, To/H/Ta "
        f"{cfg.n_obs_steps}/{cfg.horizon}/{cfg.n_action_steps}, batch {cfg.batch_size}, warm-up {cfg.lr_warmup_steps}",
        f"budget(s): {budgets} obs-action pairs per cell (every setting)"
        + (f", raised to {plan.min_epochs} epochs over the task's largest dataset" if plan.min_epochs else ""),
        f"evaluation: {plan.episodes} episodes, configuration seed {plan.eval_seed} (held-out stream), "
        f"limit {plan.max_episode_steps or 'task default'}; oracle columns: {sorted(ORACLE & set(plan.settings))}",
        f"results {options.results}, data {options.data}, runs {options.runs}",
    ]
    states_all = []
    for task in plan.tasks:
        data = []
        for name in plan.datasets():
            try:
                ident = data_identity(plan, task, name)
            except Exception as err:  # noqa: BLE001 (the dry run reports, it does not stop)
                data.append(f"{name} (unavailable: {type(err).__name__})")
                continue
            if ident["kind"] in ("demogen", "recipe"):
                through = f", source through {ident['source']['through']}" if ident["kind"] == "recipe" else ""
                data.append(
                    f"{name} ({ident['n']} generated, {ident['config'] or 'plain'}, "
                    f"{'validated' if ident['validated'] else 'unfiltered'}{through})"
                )
            else:
                data.append(f"{name} ({ident['episodes']} from seed {ident['seed']})")
        lines.append(f"{short(task)} ({n_objects(task)} object(s)): data {', '.join(data)}")
        built = cell_data(plan, options.results, options.data, task)
        floor_known = all(name in built for name in EPOCH_DATASETS)
        if plan.min_epochs:
            if floor_known:
                b = resolved_budget(plan, Cell(task, plan.settings[0], 0, plan.budgets[0]), built)
                lines.append(f"  resolved budget {b:,} pairs = {plan.steps(b):,} steps per cell")
            else:
                lines.append("  resolved budget: known once the data are built (--prepare-only) or in the manifest")
        states: dict[str, list[str]] = {}
        for cell in (c for c in plan.cells() if c.task == task):
            state = cell_state(plan, options.results, options.runs, cell, built)
            if state in ("todo", "stale") and (floor_known or not plan.min_epochs):
                try:
                    if same_identity(plan, cell, built, options.results):
                        state = "same"  # another plan's cell of the same identity: taken over, not trained
                except DemoGenError:
                    pass  # the identity needs the data
            states_all.append(state)
            states.setdefault(f"{cell.setting} {budget_label(cell.budget)}", []).append(f"seed {cell.seed} {state}")
        lines += [f"  {key:<24} {', '.join(v)}" for key, v in states.items()]
    counts = {s: states_all.count(s) for s in ("done", "same", "trained", "todo", "stale")}
    lines.append("cells: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    for cell, why in stale_cells(plan, options.results):
        lines.append(f"  stale: {cell.name()}: {why}")
    return "\n".join(lines)


_RUN_ONLY = {
    "--report-only": 0,
    "--prepare-only": 0,
    "--dry-run": 0,
    "--background": 0,
    "--shard": 1,
    "--threads": 1,
    "--jobs": 1,
    "--workers": 1,
    "--ray-address": 1,
    "--log": 1,
    "--progress": 0,
    "--no-progress": 0,
    # Where the report, the plot, the data and the checkpoints go changes no result.
    "--results": 1,
    "--plot": 1,
    "--data-dir": 1,
    "--runs-dir": 1,
}
"""Options that say how a run is carried out, not what it measures (with their value counts)."""


def plan_options(tokens: Sequence[str]) -> list[str]:
    """``tokens`` without the options of :data:`_RUN_ONLY` (what the plan is, not how it runs)."""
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
    return kept


def reproduce_command(tokens: Sequence[str]) -> str:
    """The section's reproduce line: run in the background with parallel jobs, then the report.

    ``--report-only``, ``--shard``, ``--jobs`` and the like are dropped, so the section written
    by a ``--report-only`` names the commands that make the results, not itself.
    """
    base = " ".join([SCRIPT, *plan_options(tokens)])
    # write_section puts the whole line in backquotes; the inner ones split it into commands.
    return f"{base} --jobs 2 --background` (or `--shard K/N` on N machines), then `{base} --report-only"


def commands(tokens: Sequence[str]) -> list[str]:
    """The command lines listed under the table: the table, its shards, the study, the report."""
    kept = [t for t in plan_options(tokens) if t != "--budget-study"]
    base = " ".join([SCRIPT, *kept])
    return [
        f"{base} --jobs 2 --background",
        f"{base} --shard K/N   # machine K of N; commit benchmarks/results/sim_table/",
        f"{base} --budget-study --jobs 2 --background",
        f"{base} --report-only",
    ]


def background(argv: Sequence[str], log: Path) -> int:
    """Start this command again, detached, without ``--background``, its output going to ``log``."""
    tokens = [t for t in argv if t != "--background"]
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as out:
        proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--no-progress", *tokens],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,  # survives the shell that started it
        )
    print(f"started pid {proc.pid}; log {log} (follow it with: tail -f {log})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The command-line options (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="2-core CPU protocol (cpu config, 30k pairs or 1 epoch, 50 episodes)"
    )
    parser.add_argument("--budget-study", action="store_true", help="success against budget on two tasks")
    parser.add_argument("--env", nargs="+", default=None, help="tasks (ids or short names; default: all 11)")
    parser.add_argument("--settings", nargs="+", choices=SETTINGS, default=None, help="subset of the settings")
    parser.add_argument("--seeds", type=int, default=3, help="training seeds 0..N-1")
    parser.add_argument("--config", choices=sorted(CONFIGS), default=None, help="DP3 preset (cpu quick, else paper)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a DP3Config field")
    parser.add_argument(
        "--budgets", "--budget", type=int, nargs="+", default=None, help="obs-action pairs per cell (30k quick, 2M)"
    )
    parser.add_argument(
        "--min-epochs",
        type=int,
        default=None,
        help=f"raise the budget to N epochs of the largest dataset ({PAPER_MIN_EPOCHS} paper, "
        f"{QUICK_MIN_EPOCHS} quick, 0 budget study)",
    )
    parser.add_argument("--episodes", type=int, default=None, help=f"evaluation episodes ({EPISODES})")
    parser.add_argument("--generated", type=int, default=None, help="DemoGen demos per task (default 100 / 200)")
    parser.add_argument("--generated-scale", type=int, default=None, help="x the paper's 100 / 200 (3 quick, 1)")
    parser.add_argument("--max-episode-steps", type=int, default=None, help="evaluation limit (the task's own)")
    parser.add_argument("--device", default=None, help="torch device (CUDA when available)")
    parser.add_argument("--jobs", type=int, default=1, help="cells run at once, in 'spawn' processes")
    # --workers N / --ray-address: the cells as Ray tasks (one cell per task) instead of --jobs' processes.
    add_worker_args(parser)
    parser.add_argument("--threads", type=int, default=None, help="torch threads per process (1 with --jobs > 1)")
    parser.add_argument("--shard", default=None, metavar="K/N", help="only cells K, K+N, ... (0-based)")
    parser.add_argument("--background", action="store_true", help="run detached, output to --log")
    parser.add_argument("--log", default=None, help="log of --background (default logs/sim_table-<mode>.log)")
    parser.add_argument("--prepare-only", action="store_true", help="build the datasets and stop")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and what is done, run nothing")
    parser.add_argument("--report-only", action="store_true", help="write the section and plot from the cell files")
    parser.add_argument("--results-dir", default=str(RESULTS_DIR), help="cell files (committed)")
    parser.add_argument("--data-dir", default=str(DATA_DIR), help="datasets (not committed)")
    parser.add_argument("--runs-dir", default=str(RUNS_DIR), help="checkpoints and logs (not committed)")
    parser.add_argument("--results", default=str(RESULTS), help="the index to update (the page: results/ beside it)")
    parser.add_argument(
        "--plot", default=None, help="budget-study PNG (default benchmarks/results/sim_table_budget_<mode>.png)"
    )
    parser.add_argument(
        "--keep-checkpoints",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="keep ckpt.pt after evaluation (default: yes quick, no paper: a paper checkpoint is 1 GB)",
    )
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None, help="progress bars")
    return parser


def section_name(plan: Plan) -> str:
    """The section of ``plan``'s table: one per budget protocol, so that each keeps its own.

    The mode's own protocol (quick: a 1-epoch floor; paper: its 2,000-epoch floor) writes
    :data:`SECTION`; a table with another epoch floor (``--quick --min-epochs 2``), or of
    columns outside the headline (the noisy driver's), writes a section of its own beside it
    instead of replacing it.
    """
    default = QUICK_MIN_EPOCHS if plan.mode == "quick" else PAPER_MIN_EPOCHS
    name = SECTION
    if plan.min_epochs != default:
        name += f", at least {plan.min_epochs} epoch{'s' if plan.min_epochs != 1 else ''}"
    if set(plan.settings) - set(HEADLINE):  # a run of other columns (the noisy driver's) writes beside the headline
        name += f" ({', '.join(plan.settings)})"
    return name


def report(args: argparse.Namespace, options: Options, tokens: Sequence[str]) -> str:
    """Write the section (table, and budget study if it has cells) on its page, its index entry and the plot.

    The index entry is the headline: the table and the goals' verdicts. Returns a summary line.
    """
    table, study = plan_from_args(args, study=False), plan_from_args(args, study=True)
    records, study_records = load_cells(table, options.results), load_cells(study, options.results)
    name = section_name(table)
    if name != SECTION:  # the budget study lives in the mode's own section only
        study_records = {}
    # Beside the page, which links to it by its name.
    plot_path = (
        Path(args.plot)
        if args.plot
        else page_path(PAGE, Path(args.results)).with_name(f"sim_table_budget_{table.mode}.png")
    )
    plot = study_plot(study, study_records, plot_path)
    stale = stale_cells(table, options.results)
    body = section_text(table, records, commands(tokens), study, study_records, plot, stale)
    # The index shows the headline's table first; a table beside it (the noisy driver's) only its goals.
    entry = table_text(table, records, stale=stale, view="headline" if name == SECTION else "goals")
    write_section(name, reproduce_command(tokens), body, Path(args.results), page=PAGE, summary=entry)
    return (
        f"table {len(records)}/{len(table.cells())} cells, budget study {len(study_records)}/{len(study.cells())} "
        f"cells from {options.results} -> {args.results}" + (f", {plot}" if plot else "")
    )


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring); returns the exit status."""
    parser = build_parser()
    tokens = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(tokens)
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
    if args.jobs < 1:
        parser.error(f"--jobs must be positive, got {args.jobs}")
    if args.workers < 1:
        parser.error(f"--workers must be positive, got {args.workers}")
    if args.jobs > 1 and uses_ray(args.workers, args.ray_address):
        parser.error("--jobs runs local processes, --workers / --ray-address Ray tasks: give one of them")
    if args.background:
        name = f"sim_table-{plan.mode}{'-study' if args.budget_study else ''}"
        return background(
            tokens, Path(args.log or f"logs/{name}{f'-{shard[0]}of{shard[1]}' if args.shard else ''}.log")
        )
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    options = Options(
        results=Path(args.results_dir),
        data=Path(args.data_dir),
        runs=Path(args.runs_dir),
        jobs=args.jobs,
        threads=args.threads,
        # Bars of several processes would overwrite each other.
        progress=progress and args.jobs == 1 and not uses_ray(args.workers, args.ray_address),
        keep_checkpoints=plan.mode == "quick" if args.keep_checkpoints is None else args.keep_checkpoints,
        workers=args.workers,
        ray_address=args.ray_address,
    )
    if args.dry_run:
        print(describe(plan, options))
        return 0
    if args.report_only:
        print(report(args, options, tokens))
        return 0
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    if args.prepare_only:
        for task in plan.tasks:
            prepare_data(plan, options.data, task, progress, results=options.results)
        print(describe(plan, options), flush=True)
        return 0
    print(describe(plan, options), flush=True)
    install_sigterm_exit()
    run(plan, options, shard)
    print(f"now: {SCRIPT} {' '.join(plan_options(tokens))} --report-only  (and commit {options.results})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
