"""The section of the simulated DP3 table (its page, the index's headline) and the budget-study plot, from the cells.

Nothing here computes or reads data: every number comes from the result files under
``benchmarks/results/sim_table/`` and the data manifests beside them (see
:mod:`simtable.core`), so ``--report-only`` on any checkout renders what has been committed.
Only current cells count (their identity is the current one); stale ones are listed.

Every success figure is a mean with a 95 % interval from resampling training seeds and
evaluation episodes (:mod:`demogen_gym.learning.intervals`); a goal is met only when the interval of its
difference or ratio clears it. Oracle columns (:data:`~simtable.core.ORACLE`) are shown and
marked but enter no goal.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import fisher_exact

from demogen_gym.learning.intervals import interval, mean_replicates, task_replicates, verdict
from simtable.core import (
    LABELS,
    METAWORLD_TASKS,
    ORACLE,
    PAPER,
    ROBOSUITE,
    Cell,
    Plan,
    budget_label,
    hms,
    n_objects,
    short,
)

MISSING = "…"
GENERATED = {
    "demogen_published": "published",
    "demogen": "defaults",
    "demogen_twin": "fitted twin",
    "demogen_recipe": "recipe",
    "demogen_recipe_noisy": "recipe, noisy",
    "demogen_camera": "camera",
    "demogen_response": "response",
    "demogen_arm": "arm",
    "demogen_simarm": "exact twin",
}
"""The DemoGen settings, in the generation-cost column's order, with their names there."""
GOAL_RATIO = 4.0  # the goal: DemoGen from 1 source at least 4x the 1-source setting
GOALS: tuple[tuple[str, str, str, float], ...] = (
    ("demogen", "sources25", "difference", 0.0),
    ("demogen", "source1", "ratio", GOAL_RATIO),
    ("demogen_twin", "sources25", "difference", 0.0),
    ("demogen_recipe", "sources25", "difference", 0.0),
    ("demogen_recipe", "demogen_twin", "difference", -0.05),
)
"""The table's goals on the MetaWorld mean: (setting, against, kind, the least the difference or ratio may be);
the real-robot recipe within 5 points of the same synthesis from the simulator's source."""
REPORTED: tuple[tuple[str, str, str], ...] = (
    ("demogen_published", "sources25", "difference"),
    ("demogen_published", "source1", "ratio"),
    ("demogen_twin", "source1", "ratio"),
    ("demogen", "demogen_published", "difference"),
    ("demogen_simarm", "sources25", "difference"),
    ("demogen_recipe_noisy", "sources25_noisy", "difference"),
)
"""Comparisons reported with their intervals beside the goals, without a verdict (the paper's own gap, the oracle)."""
PAIRED: tuple[tuple[str, str], ...] = (
    ("demogen", "sources25"),
    ("demogen_twin", "sources25"),
    ("demogen", "demogen_published"),
    ("demogen_twin", "demogen"),
    ("demogen_recipe", "demogen_twin"),
    ("demogen_recipe", "sources25"),
    ("demogen_recipe_noisy", "sources25_noisy"),
    ("demogen_recipe_noisy", "demogen_recipe"),
    ("demogen_simarm", "demogen"),
    ("demogen_camera", "demogen"),
    ("demogen_response", "demogen"),
    ("demogen_arm", "demogen"),
)
"""Per-task paired comparisons (Fisher's exact test on pooled counts and a paired bootstrap)."""

Records = dict[Cell, dict[str, Any]]


def label(setting: str) -> str:
    """A column's label, marked when it is an oracle."""
    return LABELS[setting] + (" **[oracle]**" if setting in ORACLE else "")


def success_rates(records: Records) -> dict[tuple[str, str, int], list[float]]:
    """``{(task, setting, budget): [success rate of each finished seed]}``."""
    rates: dict[tuple[str, str, int], list[float]] = {}
    for cell in sorted(records):
        rates.setdefault((cell.task, cell.setting, cell.budget), []).append(records[cell]["eval"]["success_rate"])
    return rates


def max_avg(rates: Sequence[float]) -> str:
    """``[0.5, 0.7]`` -> ``70/60`` (max / mean over seeds, %)."""
    return f"{100 * max(rates):.0f}/{100 * float(np.mean(rates)):.0f}"


def cell_text(rates: Sequence[float] | None, n_seeds: int) -> str:
    """A budget-study cell: ``max/avg``, with the seeds done when not all are, or ``…``."""
    if not rates:
        return MISSING
    return max_avg(rates) + ("" if len(rates) == n_seeds else f" ({len(rates)}/{n_seeds} seeds)")


def matrices(records: Records, budget: int) -> dict[str, dict[str, np.ndarray]]:
    """Per task and setting the ``(seeds done, episodes)`` 0/1 success matrix of the table's budget."""
    out: dict[str, dict[str, list[list[int]]]] = {}
    for cell in sorted(records):
        if cell.budget == budget:
            out.setdefault(cell.task, {}).setdefault(cell.setting, []).append(records[cell]["eval"]["per_episode"])
    return {t: {s: np.asarray(m, float) for s, m in by.items()} for t, by in out.items()}


def replicates(mats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
    """Per task the bootstrap replicates of every setting's mean (episodes shared across settings: paired).

    The resampling seed is the task's name (crc32), so a report is the same every time it is written.
    """
    return {t: task_replicates(by, seed=zlib.crc32(t.encode())) for t, by in mats.items()}


def pct_interval(reps: np.ndarray, point: float) -> str:
    """``62 [55, 70]`` (%): the point estimate with its 95 % interval."""
    lo, hi = interval(reps)
    return f"{100 * point:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def _ratio_text(point: float, lo: float, hi: float) -> str:
    def x(v: float) -> str:
        return "inf" if not np.isfinite(v) else f"{v:.2f}x"

    return f"{x(point)} [{x(lo)}, {x(hi)}]"


def comparison(
    mats: dict[str, dict[str, np.ndarray]],
    reps: dict[str, dict[str, np.ndarray]],
    tasks: Sequence[str],
    a: str,
    b: str,
    kind: str,
) -> tuple[list[str], float, float, float] | None:
    """The mean over ``tasks`` of ``a`` against ``b``: (tasks with both, point, lo, hi) of the difference or ratio."""
    both = [t for t in tasks if a in mats.get(t, {}) and b in mats.get(t, {})]
    if not both:
        return None
    ra = mean_replicates([reps[t][a] for t in both])
    rb = mean_replicates([reps[t][b] for t in both])
    pa = float(np.mean([mats[t][a].mean() for t in both]))
    pb = float(np.mean([mats[t][b].mean() for t in both]))
    with np.errstate(divide="ignore", invalid="ignore"):
        stat = ra - rb if kind == "difference" else ra / rb
        point = pa - pb if kind == "difference" else (pa / pb if pb > 0 else float("inf"))
    lo, hi = interval(stat)
    return both, point, lo, hi


def _first(records: Records, task: str, setting: str) -> dict[str, Any] | None:
    return next((records[c] for c in sorted(records) if c.task == task and c.setting == setting), None)


def _generation_cell(records: Records, plan: Plan, task: str) -> str:
    parts = []
    for setting in GENERATED:
        if setting not in plan.settings:
            continue
        # The newest build's figure: a dataset rebuilt on another machine is timed again, and the cells trained
        # on it carry the new figure; the first cell's would keep the oldest machine's.
        record = _newest(records, task, setting)
        parts.append(_seconds(None if record is None else record.get("generation_s")))
    return " / ".join(parts)


def _newest(records: Records, task: str, setting: str) -> dict[str, Any] | None:
    built = [r for c, r in records.items() if c.task == task and c.setting == setting]
    return max(built, key=lambda r: r.get("finished", ""), default=None)


def content_line(records: Records) -> str:
    """Whether the cells of each (task, setting) trained on the same data, by the content hash they record."""
    hashes: dict[tuple[str, str], set[str]] = {}
    named = 0
    for cell, record in records.items():
        content = record.get("data", {}).get("content")
        if content:
            named += 1
            hashes.setdefault((cell.task, cell.setting), set()).add(content)
    if not named:
        return "- Data content: no cell file names the content hash of its data (older files)."
    split = [f"{short(t)} {LABELS[s]} ({len(h)} builds)" for (t, s), h in sorted(hashes.items()) if len(h) > 1]
    return f"- Data content: {named} of the {len(records)} cells name the content hash of their data; " + (
        "every task and setting among them trained on one build."
        if not split
        else "**cells of one recipe trained on different data**: " + ", ".join(split) + "."
    )


def generation_machines(records: Records, plan: Plan) -> str:
    """Where the generation column's figures were measured: each machine with its count of figures."""
    counts: dict[str, int] = {}
    for task in plan.tasks:
        for setting in GENERATED:
            record = _newest(records, task, setting) if setting in plan.settings else None
            if record is not None and record.get("generation_s") is not None:
                name = record.get("data", {}).get("machine") or "a machine that older cell files do not name"
                counts[name] = counts.get(name, 0) + 1
    return "; ".join(f"{name} ({n} figure{'s' * (n != 1)})" for name, n in sorted(counts.items()))


def _seconds(x: float | None) -> str:
    return MISSING if x is None else f"{x:.0f}"


def _times(x: float) -> str:
    return f"{x:.1f}x" if x < 10 else f"{x:.0f}x"


def _complete(
    plan: Plan, mats: dict[str, dict[str, np.ndarray]], tasks: Sequence[str], settings: Sequence[str]
) -> bool:
    return all(len(mats.get(t, {}).get(s, ())) == len(plan.seeds) for t in tasks for s in settings)


def _measure(kind: str, point: float, lo: float, hi: float) -> str:
    if kind == "difference":
        return f"{100 * point:+.1f} points [{100 * lo:+.1f}, {100 * hi:+.1f}]"
    return _ratio_text(point, lo, hi)


def goals_text(plan: Plan, mats: dict[str, dict[str, np.ndarray]], reps: dict[str, dict[str, np.ndarray]]) -> list[str]:
    """The goals on the MetaWorld mean, each with the 95 % interval of its difference or ratio and a verdict.

    A verdict is ``met`` only when the interval clears the goal (difference >= 0, ratio >= 4x),
    ``missed`` when it lies below, ``undecided`` otherwise; while some MetaWorld task or seed is
    missing it is marked provisional. Oracle columns are never a goal's setting.
    """
    tasks = [t for t in plan.tasks if t in METAWORLD_TASKS]
    lines = []
    reported = tuple((a, b, kind, 0.0 if kind == "difference" else GOAL_RATIO) for a, b, kind in REPORTED)
    for rows, judged in ((GOALS, True), (reported, False)):
        for a, b, kind, goal in rows:
            if a not in plan.settings or b not in plan.settings:
                continue
            assert not (judged and a in ORACLE), "an oracle column is never a goal"
            target = "≥" + (f" {goal:g}x" if kind == "ratio" else (f" {100 * goal:+g} points" if goal else ""))
            what = f"{LABELS[a]} {target} {LABELS[b]}" if judged else f"{LABELS[a]} against {LABELS[b]}"
            got = comparison(mats, reps, tasks, a, b, kind)
            if got is None:
                lines.append(f"- {what}: {MISSING} (no MetaWorld task has both yet)")
                continue
            both, point, lo, hi = got
            scope = f"{len(both)}/{len(tasks)} MetaWorld tasks"
            if not _complete(plan, mats, tasks, (a, b)):
                scope += ", **provisional**: not every task and seed is in"
            if judged:
                tail = f": **{verdict(lo, hi, goal)}**"
            elif a in ORACLE:
                tail = " (oracle: reported, not a goal)"
            else:
                tail = " (reported, no goal)"
            lines.append(f"- {what}: {_measure(kind, point, lo, hi)} ({kind}, {scope}){tail}.")
    if not lines:
        return []
    paper = (
        "The paper's own gap (DP3, its 8 tasks): DemoGen 88 % against 25 sources' 91 % (-3 points) and 6.8x "
        "one source's 13 %."
    )
    return [
        "Goals (MetaWorld mean over tasks of the mean over seeds and episodes; 95 % interval from resampling "
        "seeds and episodes, episodes paired across the columns of a task; met: the interval clears the goal, "
        "missed: it lies below, undecided: it straddles it):",
        "",
        *lines,
        "",
        paper,
        "",
    ]


def paired_text(
    plan: Plan, mats: dict[str, dict[str, np.ndarray]], reps: dict[str, dict[str, np.ndarray]]
) -> list[str]:
    """Per task, each comparison of :data:`PAIRED`: pooled counts, the paired-bootstrap difference, Fisher's p."""
    rows = []
    for a, b in PAIRED:
        if a not in plan.settings or b not in plan.settings:
            continue
        for task in plan.tasks:
            by = mats.get(task, {})
            if a not in by or b not in by:
                continue
            ka, na = int(by[a].sum()), by[a].size
            kb, nb = int(by[b].sum()), by[b].size
            p = float(fisher_exact([[ka, na - ka], [kb, nb - kb]])[1])
            lo, hi = interval(reps[task][a] - reps[task][b])
            rows.append(
                f"| {label(a)} − {label(b)} | {short(task)} | {ka}/{na} | {kb}/{nb} | "
                f"{100 * (ka / na - kb / nb):+.0f} [{100 * lo:+.0f}, {100 * hi:+.0f}] | {p:.2g} |"
            )
    if not rows:
        return []
    return [
        "Paired comparisons per task: successes pooled over the seeds done, the difference (points) with its 95 % "
        "interval from the paired bootstrap (seeds and episodes resampled, episodes shared), and the two-sided p "
        "of Fisher's exact test on the pooled counts (evaluation noise only).",
        "",
        "| comparison | task | a | b | a − b | Fisher p |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def stale_text(stale: Sequence[tuple[Cell, str]]) -> list[str]:
    """The stale cells (a file of another identity: not shown above, to be rerun), grouped by why."""
    if not stale:
        return ["- Stale cells: none."]
    by_why: dict[str, list[Cell]] = {}
    for cell, why in stale:
        by_why.setdefault(why, []).append(cell)
    parts = [f"{len(cells)} ({why})" for why, cells in sorted(by_why.items())]
    return [f"- Stale cells (files of another identity; not in the table, to be rerun): {'; '.join(parts)}."]


DIFFERENT = (
    "What remains different from the paper in the column *DemoGen as published*: the DP3 budget and config "
    "(the 2-core `quick` protocol trains for max(30k pairs, 1 epoch), about 1.5 % of the paper's, with the `cpu` "
    "preset; the `paper` mode runs the paper's config and 2,000 epochs where a GPU is lent); 3x the paper's "
    "100 / 200 generated demos (at the quick budget DP3 needs more configurations); the tasks, sources "
    "(a scripted expert) and point clouds (the envs' crop and sampling) are this project's MetaWorld- and "
    "robosuite-based reproductions, not the paper's scenes; the evaluation is 50 held-out random "
    "configurations per policy, not the paper's grid. The synthesis itself is the paper's: skill segments "
    "moved with their object, motions re-planned by interpolation, segment-and-transform clouds with every "
    "point kept, no tracking lag, no settle frames, no skill lead-in, and every "
    "generated demo trained on."
)


def table_text(
    plan: Plan,
    records: Records,
    commands: Sequence[str] = (),
    stale: Sequence[tuple[Cell, str]] = (),
    view: str = "section",
) -> str:
    """The table of ``plan`` (one budget): success with intervals, goals with verdicts, paired comparisons, data, times.

    Args:
        plan: the table's plan (its first budget is the table's).
        records: current cells (others show ``…``).
        commands: the command lines that make the cells and the section, listed under the table.
        stale: cells whose file is of another identity (listed, not shown).
        view: ``"section"``, the whole section (its page); ``"headline"``, what the index shows first: the
            table and the goals' verdicts; ``"goals"``, the verdicts only (a table beside the headline).
    """
    budget = plan.budgets[0]
    cfg = plan.config()
    n_seeds = len(plan.seeds)
    mine = {c: r for c, r in records.items() if c.budget == budget and c.task in plan.tasks}
    mats = matrices(mine, budget)
    reps = replicates(mats)
    gen_settings = [s for s in GENERATED if s in plan.settings]
    gen_head = " | generation (s): " + " / ".join(GENERATED[s] for s in gen_settings) if gen_settings else ""
    head = "| task | " + " | ".join(label(s) for s in plan.settings) + gen_head + " |"
    rule = "|---|" + "---|" * (len(plan.settings) + bool(gen_settings))
    groups = [
        ("MetaWorld", [t for t in plan.tasks if t in METAWORLD_TASKS]),
        ("robosuite", [t for t in plan.tasks if t in ROBOSUITE]),
    ]
    rows = []
    for group, tasks in groups:
        for task in tasks:
            cells = []
            for s in plan.settings:
                m = mats.get(task, {}).get(s)
                if m is None:
                    cells.append(MISSING)
                    continue
                part = "" if len(m) == n_seeds else f" ({len(m)}/{n_seeds} seeds)"
                cells.append(pct_interval(reps[task][s], float(m.mean())) + part)
            gen = f" | {_generation_cell(mine, plan, task)}" if gen_settings else ""
            rows.append(f"| {short(task)} | " + " | ".join(cells) + gen + " |")
        if tasks:
            means = []
            for s in plan.settings:
                done = [t for t in tasks if s in mats.get(t, {})]
                if not done:
                    means.append(MISSING)
                    continue
                point = float(np.mean([mats[t][s].mean() for t in done]))
                text = "**" + pct_interval(mean_replicates([reps[t][s] for t in done]), point) + "**"
                if len(done) != len(tasks):
                    text += f" ({len(done)}/{len(tasks)} tasks)"
                means.append(text)
            rows.append(
                f"| mean over the {len(tasks)} {group} tasks | "
                + " | ".join(means)
                + (" |" if gen_settings else "")
                + " |"
            )
    paper = [f"{PAPER[s][1]}" if PAPER[s] else "–" for s in plan.settings]
    rows.append(
        "| paper: DP3, mean over its 8 tasks (avg) | " + " | ".join(paper) + (" |" if gen_settings else "") + " |"
    )

    done = len(mine)
    total = len([c for c in plan.cells() if c.budget == budget])
    overrides = ", ".join(f"{k}={v}" for k, v in plan.config_overrides.items()) or "none"
    devices = sorted(
        {
            f"{r['train'].get('device_name') or r['train'].get('device')}"
            + (f" ({r['train']['torch_threads']} torch threads)" if r["train"].get("torch_threads") else "")
            for r in mine.values()
        }
    )
    commits = sorted({r.get("commit", "?") for r in mine.values()})
    if plan.min_epochs:
        passes = f"{plan.min_epochs:,} pass{'es' if plan.min_epochs != 1 else ''}"
        budget_line = (
            f"- Budget: per task the same number of obs-action pairs for every column: the larger of "
            f"**{budget:,} pairs** and **{passes} over the task's largest headline dataset** (so that no "
            "column is under-trained; the resolved budget per task is in the data table)."
        )
    else:
        budget_line = (
            f"- Budget: the same **{budget:,} obs-action pairs** for every column ({plan.steps(budget):,} steps x "
            f"batch {cfg.batch_size}), so a small dataset is seen for more epochs, not more."
        )
    n_gen = sorted({plan.n_generated(t) for t in plan.tasks})
    limit = f"{plan.max_episode_steps} steps" if plan.max_episode_steps else "the task's own limit"
    protocol = next((r["identity"]["protocol"] for r in mine.values()), None)
    nearest = _nearest(mine)
    lead = (
        f"Mode `{plan.mode}`: {done}/{total} current cells ({MISSING}: not yet). Each cell: **mean success (%) over "
        f"{n_seeds} training seeds x {plan.episodes} evaluation episodes, with its 95 % interval** from resampling "
        "seeds and episodes; a column marked **[oracle]** reads the evaluation simulator itself (the exact twin of "
        "its arm, which no user with a real robot has) and enters no goal."
    )
    if view != "section":
        table = [head, rule, *rows, ""] if view == "headline" else []
        lead += (
            f" The {'columns' if table else 'table'}, the protocol, the paired comparisons per task, the data and "
            "the times: the whole section."
        )
        return "\n".join([lead, "", *table, *goals_text(plan, mats, reps)]).rstrip()
    lines = [
        lead + " Columns: the one source; DemoGen as "
        "published (the paper's synthesis and timing, every generated demo trained on); DemoGen with this "
        "project's defaults (settle frames before each skill, the skill lead-in, the fitted tracking lag, demos "
        "kept only if they succeed on replay); DemoGen with a fitted twin (the arm simulated with a model started "
        "wrong — weld time constant x2 where the arm has one, joint damping x0.5, masses x1.25 — and fitted "
        "from the one source: what a user with a real robot can reproduce); DemoGen, real-robot recipe (the same "
        "synthesis from a source recorded through the driver protocol, `RealRobotEnv(SimDriver)`, labelled from one "
        "click per object, every demo kept, the policy evaluated closed loop through the same driver); 10 and 25 "
        "expert sources; "
        "the exact twin [oracle]. The paper's row is its DP3 average over its 8 tasks, to compare with the "
        "MetaWorld mean. Generation: seconds to generate each DemoGen dataset (newest build, before the replay "
        f"check); measured on: {generation_machines(mine, plan) or MISSING}.",
        "",
        head,
        rule,
        *rows,
        "",
    ]
    lines += goals_text(plan, mats, reps)
    lines += paired_text(plan, mats, reps)
    lines += [
        "Protocol:",
        "",
        f"- Evaluation: {plan.episodes} configurations per policy from the evaluation's own seed stream "
        f"(`demogen_gym.data.held_out`, seed {plan.eval_seed}, reset seeds {plan.eval_seed}+i), {limit}, every one "
        "held out of the training side: no configuration within 1 cm (x-y, every object) of any source "
        "(reset seeds 0-25) or calibration execution, or within 1 mm of a generated demo's target; the "
        "nearest any evaluation came: "
        + (nearest or MISSING)
        + ". Every cell file stores this protocol record"
        + (f" (configurations digest `{protocol['configurations']}` on the first task)" if protocol else "")
        + "; the same episodes for every column of a task.",
        budget_line,
        f"- DP3 config `{plan.config_name}` (overrides: {overrides}): U-Net {list(cfg.down_dims)}, point encoder "
        f"{list(cfg.encoder_channels)} -> {cfg.encoder_output_dim}, To/H/Ta {cfg.n_obs_steps}/{cfg.horizon}/"
        f"{cfg.n_action_steps}, batch {cfg.batch_size}, lr {cfg.lr:g} (warm-up {cfg.lr_warmup_steps} steps, "
        f"{cfg.lr_scheduler}), EMA {'on' if cfg.use_ema else 'off'}, DDIM {cfg.num_inference_steps} inference steps.",
        "- Sources: the scripted expert's successful episodes on the evaluation range; the 1 source is reset seed "
        "0, the 10 / 25 sources are the first successes from reset seed 1 on.",
        f"- DemoGen: {' / '.join(map(str, n_gen))} demos per task"
        + (
            f" ({plan.generated_scale} x the paper's 100 for one-object tasks, 200 for two-object tasks)"
            if plan.generated is None
            else ""
        )
        + " at random targets over the generation range (seed 0) from the 1 source; every generated demo is "
        "replayed open-loop in simulation; the published column trains on all of them, the others on the "
        "successful ones.",
        "- Identity: a cell is current when its file's hash is that of the protocol record, the training "
        "identity (its data's content hash from the committed manifest `<task>/data.json`, the DP3 config, the "
        "resolved budget, the seed, `TRAINING_VERSION`) and `EVALUATION_VERSION`; `same_as` only between "
        "cells of one identity.",
        f"- Training device(s): {', '.join(devices) if devices else MISSING}; commit(s): "
        f"{', '.join(commits) if commits else MISSING}.",
        *stale_text(stale),
        "",
        DIFFERENT,
    ]
    twins = sum(bool(r.get("same_as")) for r in mine.values())
    if twins:
        lines.append(
            f"\n{twins} of the {done} cells are another plan's cell of the same identity (their file says `same_as`)."
        )
    if commands:
        lines += ["", "Commands:", "", *(f"- `{c}`" for c in commands)]
    lines += _data_and_time(plan, mine)
    return "\n".join(lines)


def _nearest(records: Records) -> str:
    """The smallest distance (mm) any evaluation configuration came to each hold-out, over the cells."""
    best: dict[str, float] = {}
    for r in records.values():
        for h in r["identity"]["protocol"]["hold_out"]:
            best[h["name"]] = min(best.get(h["name"], np.inf), h["nearest_m"])
    return ", ".join(f"{name} {1e3 * d:.1f} mm" for name, d in sorted(best.items()))


def _data_and_time(plan: Plan, mine: Records) -> list[str]:
    data_rows, time_rows, grand = [], [], 0.0
    for task in plan.tasks:
        kept = []
        for s in GENERATED:
            r = _first(mine, task, s) if s in plan.settings else None
            if r is not None and "kept" in r["data"]:
                kept.append(f"{GENERATED[s]} {r['data']['kept']}/{r['data']['generated']}")
        pairs = []
        for s in plan.settings:
            r = _first(mine, task, s)
            if r is None:
                pairs.append(MISSING)
                continue
            d, b = r["data"], r["train"]["budget"]
            pairs.append(f"{d['episodes']} / {d['pairs']:,} ({_times(b / max(d['pairs'], 1))})")
        budgets = sorted({r["train"]["budget"] for c, r in mine.items() if c.task == task})
        budget_cell = ", ".join(f"{b:,}" for b in budgets) or MISSING
        data_rows.append(
            f"| {short(task)} | {n_objects(task)} | {', '.join(kept) or MISSING} | {budget_cell} | "
            + " | ".join(pairs)
            + " |"
        )
        task_records = [r for c, r in mine.items() if c.task == task and not r.get("same_as")]
        if task_records:
            wall = sum(r["wall_s"] for r in task_records)
            grand += wall
            time_rows.append(
                f"| {short(task)} | {np.mean([r['train']['seconds'] for r in task_records]):.0f} | "
                f"{np.mean([r['eval']['seconds'] for r in task_records]):.0f} | "
                f"{np.mean([r['wall_s'] for r in task_records]):.0f} | {len(task_records)} | {hms(wall)} |"
            )
    lines = [
        "",
        "Data per column: episodes / stored obs-action pairs (budget / pairs: how often each pair is drawn); "
        "DemoGen kept: generated demos that succeed on replay (the published column trains on all):",
        "",
        "| task | objects | DemoGen kept on replay | budget (pairs) | "
        + " | ".join(LABELS[s] for s in plan.settings)
        + " |",
        "|---|---|---|---|" + "---|" * len(plan.settings),
        *data_rows,
    ]
    if time_rows:
        lines += [
            "",
            "Time (s, means per cell; total: the cells' wall time):",
            "",
            "| task | train / cell | evaluate / cell | wall / cell | cells | total |",
            "|---|---|---|---|---|---|",
            *time_rows,
            f"| all tasks | | | | {sum(not r.get('same_as') for r in mine.values())} | {hms(grand)} |",
        ]
    return lines


def study_text(plan: Plan, records: Records, plot: Path | None, commands: Sequence[str] = ()) -> str:
    """The budget study: success (max/avg over seeds) against budget for each task and setting."""
    rates = success_rates({c: r for c, r in records.items() if c.task in plan.tasks})
    n_seeds = len(plan.seeds)
    done = sum(len(v) for v in rates.values())
    lines = [
        f"Budget study (mode `{plan.mode}`, DP3 config `{plan.config_name}`): {done}/{len(plan.cells())} cells "
        f"done. Max/avg success (%) over {n_seeds} seeds against the obs-action-pair budget, the same budget for "
        "every setting; the table's budget should be one past which no setting still gains.",
        "",
    ]
    head = "| task | setting | " + " | ".join(budget_label(b) for b in plan.budgets) + " |"
    rule = "|---|---|" + "---|" * len(plan.budgets)
    rows = [
        f"| {short(t)} | {LABELS[s]} | "
        + " | ".join(cell_text(rates.get((t, s, b)), n_seeds) for b in plan.budgets)
        + " |"
        for t in plan.tasks
        for s in plan.settings
    ]
    lines += [head, rule, *rows]
    if plot is not None:
        lines += ["", f"![success against budget]({plot.name})"]
    if commands:
        lines += ["", "Commands:", "", *(f"- `{c}`" for c in commands)]
    return "\n".join(lines)


def _seed_list(seeds: Sequence[int]) -> str:
    """``[0, 1, 2]`` -> ``seeds 0-2``; ``[0]`` -> ``seed 0``; ``[0, 2]`` -> ``seeds 0, 2``."""
    seeds = sorted(seeds)
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(map(str, seeds))


def study_curves(
    records: Records, task: str, setting: str
) -> tuple[list[int], list[tuple[int, float, float, float, float | None]]]:
    """One setting's budget curve over the seeds that every budget done has.

    A curve that averaged whatever seeds each point has would mix the seeds' spread into the budget's
    effect (the 30k points with 3 seeds beside others with seed 0 alone), so the curve is drawn over
    the common seeds and the mean over all seeds done is given beside it where a point has more.

    Returns:
        The common seeds, and per budget ``(budget, avg, min, max)`` over them (%) with the mean over
        every seed of that budget when it has more than the common ones (else None).
    """
    by_budget: dict[int, dict[int, float]] = {}
    for cell, record in records.items():
        if cell.task == task and cell.setting == setting:
            by_budget.setdefault(cell.budget, {})[cell.seed] = 100 * record["eval"]["success_rate"]
    if not by_budget:
        return [], []
    common = sorted(set.intersection(*(set(v) for v in by_budget.values())))
    points = []
    for budget in sorted(by_budget):
        mine = [by_budget[budget][k] for k in common]
        every = list(by_budget[budget].values())
        extra = float(np.mean(every)) if len(every) > len(common) else None
        if mine:
            points.append((budget, float(np.mean(mine)), min(mine), max(mine), extra))
        else:
            points.append((budget, float("nan"), float("nan"), float("nan"), extra))
    return common, points


def study_plot(plan: Plan, records: Records, path: Path) -> Path | None:
    """Write the budget-study PNG: one panel per task, per setting the avg over the seeds every budget has.

    The band is those seeds' min-max; an open marker is the avg over all seeds done, where a budget has
    more seeds than the curve's.
    """
    mine = {c: r for c, r in records.items() if c.task in plan.tasks}
    if not mine:
        return None
    import matplotlib

    matplotlib.use("Agg")  # no display; the plot only goes to a file
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(plan.tasks), figsize=(5 * len(plan.tasks), 3.8), squeeze=False)
    for ax, task in zip(axes[0], plan.tasks, strict=True):
        for j, setting in enumerate(plan.settings):
            color = f"C{j}"  # one colour per setting in every panel
            common, points = study_curves(mine, task, setting)
            if not points:
                continue
            x = np.array([p[0] for p in points])
            label = f"{LABELS[setting]}: {_seed_list(common) if common else 'no seed at every budget'}"
            ax.plot(x, [p[1] for p in points], marker="o", color=color, label=label)
            ax.fill_between(x, [p[2] for p in points], [p[3] for p in points], color=color, alpha=0.15)
            extra = [(p[0], p[4]) for p in points if p[4] is not None]
            if extra:
                ax.scatter(*zip(*extra, strict=True), facecolors="none", edgecolors=color, s=60, zorder=3)
        ax.set_xscale("log")
        ax.set_xticks(list(plan.budgets), [budget_label(b) for b in plan.budgets])
        ax.minorticks_off()
        ax.set_ylim(-2, 102)
        ax.set_xlabel("obs-action pairs (budget)")
        ax.set_ylabel("success (%)")
        ax.set_title(
            f"{short(task)}: avg over the seeds of the legend, band min-max;\nopen: avg over all seeds done", fontsize=9
        )
        ax.grid(alpha=0.3)
    # The legend goes on the panel with the most settings drawn: the first may have none yet.
    max(axes[0], key=lambda a: len(a.get_lines())).legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def section_text(
    plan: Plan,
    records: Records,
    commands: Sequence[str] = (),
    study: Plan | None = None,
    study_records: Records | None = None,
    plot: Path | None = None,
    stale: Sequence[tuple[Cell, str]] = (),
) -> str:
    """The whole section body: the table, then the budget study if it has any cell."""
    text = table_text(plan, records, commands, stale)
    if study is not None and study_records:
        text += "\n\n### Budget study\n\n" + study_text(study, study_records, plot)
    return text
