"""The RESULTS.md section of the simulated DP3 table and the budget-study plot, from the cell files alone.

Nothing here computes or reads data: every number comes from the result files under
``benchmarks/results/sim_table/`` (see :mod:`simtable.core`), so ``--report-only`` on any
checkout renders what has been committed. A cell (task, setting) not yet done shows ``…``,
one with some of its seeds done shows how many.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import fisher_exact

from simtable.core import (
    LABELS,
    METAWORLD_TASKS,
    PAPER,
    ROBOSUITE,
    VARIANTS,
    Cell,
    Plan,
    budget_label,
    hms,
    n_objects,
    short,
    visibility_supported,
)

MISSING = "…"
GENERATED = {
    "demogen": "plain",
    "demogen_camera": "camera",
    "demogen_response": "response",
    "demogen_arm": "arm",
    "demogen_simarm": "simulated arm",
}
"""The DemoGen settings, in the generation-cost column's order, with their names there."""

Records = dict[Cell, dict[str, Any]]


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
    """A table cell: ``max/avg``, with the seeds done when not all are, or ``…``."""
    if not rates:
        return MISSING
    return max_avg(rates) + ("" if len(rates) == n_seeds else f" ({len(rates)}/{n_seeds} seeds)")


def mean_text(per_task: Sequence[Sequence[float]], n_tasks: int) -> str:
    """The mean over tasks of the per-task max and avg, with the tasks done when not all are."""
    if not per_task:
        return MISSING
    mx = np.mean([max(r) for r in per_task])
    avg = np.mean([np.mean(r) for r in per_task])
    return f"**{100 * mx:.0f}/{100 * avg:.0f}**" + (
        "" if len(per_task) == n_tasks else f" ({len(per_task)}/{n_tasks} tasks)"
    )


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


def comparison_text(plan: Plan, records: Records, a: str = "demogen", b: str = "sources25") -> list[str]:
    """Setting ``a`` against ``b`` per task: successes pooled over the seeds both have, and Fisher's exact p.

    20 episodes a policy make 17/20 against 19/20 a coin's difference; the two-sided p of
    Fisher's exact test on the pooled counts says which gaps the seeds done can tell apart
    from evaluation noise (it leaves out the spread between training seeds, so it is a
    lower bound on the noise, not a full test). Empty when no task has both settings.
    """
    evals = {(c.task, c.setting, c.seed): r["eval"] for c, r in records.items()}
    rows = []
    for task in plan.tasks:
        seeds = sorted(
            {s for t, x, s in evals if (t, x) == (task, a)} & {s for t, x, s in evals if (t, x) == (task, b)}
        )
        if not seeds:
            continue
        (ka, na), (kb, nb) = (
            (sum(evals[task, x, s]["successes"] for s in seeds), sum(evals[task, x, s]["episodes"] for s in seeds))
            for x in (a, b)
        )
        p = float(fisher_exact([[ka, na - ka], [kb, nb - kb]])[1])
        diff = 100 * (ka / na - kb / nb)
        rows.append(f"| {short(task)} | {len(seeds)} | {ka}/{na} | {kb}/{nb} | {diff:+.0f} | {p:.2f} |")
    if not rows:
        return []
    return [
        f"{LABELS[a]} against {LABELS[b]} per task, on the seeds both have: successes pooled over those seeds, "
        "the difference in points, and the two-sided p of Fisher's exact test on the pooled counts (evaluation "
        "noise only; p > 0.05: the episodes done cannot tell the two apart).",
        "",
        f"| task | seeds | {LABELS[a]} | {LABELS[b]} | difference | Fisher p |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
    ]


GOAL_RATIO = 4.0  # the goal: DemoGen from 1 source at least 4x the 1-source setting


def _seed_span(counts: Sequence[int]) -> str:
    lo, hi = min(counts), max(counts)
    return f"{lo} seed{'s' if hi > 1 else ''}" if lo == hi else f"{lo}-{hi} seeds"


def goals_text(plan: Plan, rates: dict[tuple[str, str, int], list[float]], budget: int) -> list[str]:
    """The table's two goals checked on the MetaWorld mean: DemoGen >= 25 sources and >= 4x one source.

    Each comparison averages the per-task avg over seeds on the MetaWorld tasks that have both
    settings; it says met or missed only when all of them are in with every seed of the plan,
    "so far" otherwise, so that a partial table never reads as a verdict. Empty when no MetaWorld task has DemoGen.
    """
    tasks = [t for t in plan.tasks if t in METAWORLD_TASKS]
    mine = [s for s in ("demogen", *VARIANTS) if s in plan.settings]
    if not mine or not tasks:
        return []
    lines = []
    for gen, (other, goal) in itertools.product(mine, (("sources25", ">="), ("source1", f">= {GOAL_RATIO:g}x"))):
        if other not in plan.settings:
            continue
        both = [t for t in tasks if (t, gen, budget) in rates and (t, other, budget) in rates]
        if not both:
            continue
        a = 100 * float(np.mean([np.mean(rates[t, gen, budget]) for t in both]))
        b = 100 * float(np.mean([np.mean(rates[t, other, budget]) for t in both]))
        seeds = _seed_span([len(rates[t, s, budget]) for t in both for s in (gen, other)])
        if other == "sources25":
            met, measure = a >= b, f"{a:.0f} vs {b:.0f} % ({a - b:+.0f} points)"
        else:
            ratio = a / b if b > 0 else float("inf")
            met, measure = ratio >= GOAL_RATIO, f"{a:.0f} vs {b:.0f} % = {ratio:.1f}x"
        seeds_in = {len(rates[t, s, budget]) for t in both for s in (gen, other)}
        if len(both) == len(tasks) and seeds_in == {len(plan.seeds)}:
            verdict = f"**{'met' if met else 'missed'}**"
        elif len(both) == len(tasks):
            verdict = f"{'above' if met else 'below'} it so far (not every seed in)"
        else:
            verdict = f"{'above' if met else 'below'} it so far ({len(both)}/{len(tasks)} tasks)"
        lines.append(
            f"- {LABELS[gen]} {goal} {LABELS[other]}: {measure} on the mean over {len(both)} MetaWorld "
            f"task{'s' if len(both) > 1 else ''} ({seeds} per task): {verdict}."
        )
    if not lines:
        return []
    return ["Goals (MetaWorld mean of the per-task avg over the seeds done, from the cells above):", "", *lines, ""]


def table_text(plan: Plan, records: Records, commands: Sequence[str] = ()) -> str:
    """The table of ``plan`` (one budget): success beside the paper's, generation cost, data, protocol, times.

    Args:
        plan: the table's plan (its first budget is the table's).
        records: finished cells (others show ``…``).
        commands: the command lines that make the cells and the section, listed under the table.
    """
    budget = plan.budgets[0]
    cfg = plan.config()
    n_seeds = len(plan.seeds)
    mine = {c: r for c, r in records.items() if c.budget == budget and c.task in plan.tasks}
    rates = success_rates(mine)
    gen_settings = [s for s in GENERATED if s in plan.settings]
    gen_head = " | generation (s): " + " / ".join(GENERATED[s] for s in gen_settings) if gen_settings else ""
    head = "| task | " + " | ".join(LABELS[s] for s in plan.settings) + gen_head + " |"
    rule = "|---|" + "---|" * (len(plan.settings) + bool(gen_settings))
    groups = [
        ("MetaWorld", [t for t in plan.tasks if t in METAWORLD_TASKS]),
        ("robosuite", [t for t in plan.tasks if t in ROBOSUITE]),
    ]
    rows = []
    for group, tasks in groups:
        for task in tasks:
            cells = [cell_text(rates.get((task, s, budget)), n_seeds) for s in plan.settings]
            gen = f" | {_generation_cell(mine, plan, task)}" if gen_settings else ""
            rows.append(f"| {short(task)} | " + " | ".join(cells) + gen + " |")
        if tasks:
            means = [
                mean_text([rates[(t, s, budget)] for t in tasks if (t, s, budget) in rates], len(tasks))
                for s in plan.settings
            ]
            rows.append(
                f"| mean over the {len(tasks)} {group} tasks | "
                + " | ".join(means)
                + (" |" if gen_settings else "")
                + " |"
            )
    paper = [f"{PAPER[s][0]}/{PAPER[s][1]}" if PAPER[s] else "–" for s in plan.settings]
    rows.append("| paper: DP3, mean over its 8 tasks | " + " | ".join(paper) + (" |" if gen_settings else "") + " |")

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
            f"- Budget: per task the same number of obs-action pairs for every setting: the larger of "
            f"**{budget:,} pairs** and **{passes} over the task's largest dataset** (so that no "
            "setting is under-trained; the resolved budget per task is in the data table)."
        )
    else:
        budget_line = (
            f"- Budget: the same **{budget:,} obs-action pairs** for every setting ({plan.steps(budget):,} steps x "
            f"batch {cfg.batch_size}), so a small dataset is seen for more epochs, not more."
        )
    n_gen = sorted({plan.n_generated(t) for t in plan.tasks})
    limit = f"{plan.max_episode_steps} steps" if plan.max_episode_steps else "the task's own limit"
    lines = [
        f"Mode `{plan.mode}`: {done}/{total} cells done ({MISSING}: not yet). DP3 per task on the 1 source demo, "
        "DemoGen demos generated from that same source (plain synthesis; camera-aware synthesis: only the "
        "points the camera would see; response orientation: the same demos with the EE orientation of the "
        "targets, not the source hand's replayed wobble; identified arm: the same demos with the EE pose that an "
        "arm model fitted to 10 calibration executions predicts, the robot's points following it; simulated arm: "
        "the same demos with the EE pose of the robot's own simulated arm executing their targets without the "
        "scene, the source's residual added back: a model of the robot, which the paper's synthesis does not "
        "use), and 10 and 25 expert source demos. Each cell: "
        "**max/avg success (%) over "
        f"{n_seeds} training seeds** ({', '.join(map(str, plan.seeds))}), each policy evaluated on "
        f"{plan.episodes} episodes of the fixed configuration set of `demogen_gym.evaluation` (configuration "
        f"seed {plan.eval_seed}, {limit}). "
        "The paper's row is its DP3 average over its 8 tasks, to compare with the MetaWorld mean; a mean with "
        "(k/n tasks) covers only the tasks done. Generation: seconds to generate each task's DemoGen dataset "
        "(its newest build among the cells, before the open-loop check; the identified arm's includes its "
        "calibration run, the simulated arm's its executions); "
        f"measured on: {generation_machines(mine, plan) or MISSING}.",
        "",
        head,
        rule,
        *rows,
        "",
    ]
    lines += goals_text(plan, rates, budget)
    if "demogen" in plan.settings and "sources25" in plan.settings:
        lines += comparison_text(plan, mine)
    for variant in VARIANTS:
        if variant in plan.settings and "demogen" in plan.settings:
            lines += comparison_text(plan, mine, variant, "demogen")
        if variant in plan.settings and "sources25" in plan.settings:  # the goal's comparison, per task
            lines += comparison_text(plan, mine, variant, "sources25")
    if "demogen_camera" in plan.settings and not any(c.setting == "demogen_camera" for c in mine):
        if not visibility_supported():
            lines += [
                "Camera-aware cells: none yet; this checkout's generation has no `visibility` option, so those "
                "cells are skipped until it does.",
                "",
            ]
    lines += [
        "Protocol:",
        "",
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
        + " at random targets over the generation range (seed 0) from the 1 source; **every generated demo was "
        "replayed open-loop in simulation and only the successful ones were kept** for training.",
        f"- Training device(s): {', '.join(devices) if devices else MISSING}; commit(s): "
        f"{', '.join(commits) if commits else MISSING}.",
        "- Each cell is a file `benchmarks/results/sim_table/<mode>/<task>/<setting>_seed<k>_<budget>.json`; this "
        "section is written from those files alone.",
    ]
    lines.append(content_line(mine))
    twins = sum(bool(r.get("same_as")) for r in mine.values())
    if twins and plan.min_epochs:
        lines.append(
            f"- {twins} of the {done} cells are the flat-budget table's own (their file says `same_as`): the floor "
            f"leaves their budget at {budget:,} pairs, so they train and are evaluated exactly as those cells "
            "(DP3 training reproduces bit for bit), and they are not computed twice."
        )
    elif twins:
        lines.append(
            f"- {twins} of the {done} cells are an epoch-floor table's own (their file says `same_as`): that "
            "table's floor left their budget as it is, so they trained and were evaluated exactly as these cells "
            "(DP3 training reproduces bit for bit), and they are not computed twice."
        )
    if commands:
        lines += ["", "Commands:", "", *(f"- `{c}`" for c in commands)]

    data_rows, time_rows, grand = [], [], 0.0
    for task in plan.tasks:
        gen = next((r for r in (_first(mine, task, s) for s in GENERATED) if r is not None), None)
        kept = f"{gen['data']['kept']}/{gen['data']['generated']}" if gen and "kept" in gen["data"] else MISSING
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
        data_rows.append(f"| {short(task)} | {n_objects(task)} | {kept} | {budget_cell} | " + " | ".join(pairs) + " |")
        # A cell that is the flat table's own (same_as) cost nothing here: its time is the flat table's.
        task_records = [r for c, r in mine.items() if c.task == task and not r.get("same_as")]
        if task_records:
            wall = sum(r["wall_s"] for r in task_records)
            grand += wall
            gd = gen["data"] if gen else {}
            time_rows.append(
                f"| {short(task)} | {_seconds(gd.get('generate_s'))} | {_seconds(gd.get('validate_s'))} | "
                f"{np.mean([r['train']['seconds'] for r in task_records]):.0f} | "
                f"{np.mean([r['eval']['seconds'] for r in task_records]):.0f} | "
                f"{np.mean([r['wall_s'] for r in task_records]):.0f} | {len(task_records)} | {hms(wall)} |"
            )
    lines += [
        "",
        "Data per setting: episodes / stored obs-action pairs (budget / pairs: how often each pair is drawn):",
        "",
        "| task | objects | DemoGen kept | budget (pairs) | " + " | ".join(LABELS[s] for s in plan.settings) + " |",
        "|---|---|---|---|" + "---|" * len(plan.settings),
        *data_rows,
    ]
    if time_rows:
        lines += [
            "",
            "Time (s; generate / validate once per DemoGen dataset, the rest means per cell; total: the cells' "
            "wall time):",
            "",
            "| task | generate | validate | train / cell | evaluate / cell | wall / cell | cells | total |",
            "|---|---|---|---|---|---|---|---|",
            *time_rows,
            f"| all tasks | | | | | | {sum(not r.get('same_as') for r in mine.values())} | {hms(grand)} |",
        ]
    return "\n".join(lines)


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
) -> str:
    """The whole section body: the table, then the budget study if it has any cell."""
    text = table_text(plan, records, commands)
    if study is not None and study_records:
        text += "\n\n### Budget study\n\n" + study_text(study, study_records, plot)
    return text
