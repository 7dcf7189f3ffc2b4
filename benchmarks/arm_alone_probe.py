"""Probe: the identified arm without the source's residual, trained and evaluated as a table cell.

The table's ``demogen_arm`` data add the source's residual back within a fitted reach; this
makes the same demos with the model alone (``identify_arm.py --no-source-residual``) and
trains / evaluates them exactly as the 1-epoch table's cell of that task and seed (config,
budget, evaluation episodes). Writes ``benchmarks/results/sim_table_probes/arm_model_alone/
<task>/demogen_arm_seed<k>.json``.

Usage: python benchmarks/arm_alone_probe.py --env Assembly --seed 0
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the table's own package, `simtable`
import sim_table  # noqa: E402
from simtable import core  # noqa: E402

from demogen_gym.arm_calibration import calibrate_arm  # noqa: E402
from demogen_gym.evaluation import evaluate  # noqa: E402
from demogen_gym.generation.arm_identification import save_arm_model  # noqa: E402
from demogen_gym.generation.cli import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.training import train  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_table_probes" / "arm_model_alone"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--data-dir", type=Path, default=core.DATA_DIR)
    p.add_argument("--runs-dir", type=Path, default=core.RUNS_DIR)
    p.add_argument("--generate-only", action="store_true", help="make the data and stop (before parallel seeds)")
    a = p.parse_args()
    task = core.resolve_task(a.env)
    # The 1-epoch quick table's own plan (its config overrides, generated demos and budget floor): a bare
    # Plan would train at the preset's lr and look for 1x the paper's demos, which the table does not build.
    quick = ["--quick", "--min-epochs", "1", "--env", task, "--settings", "demogen_arm"]
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(quick))
    data = core.cached_data(plan, a.data_dir, task)
    missing = [n for n in ("source_1", *core.EPOCH_DATASETS) if n not in data]
    if missing:
        raise SystemExit(f"{core.short(task)}: build the table's data first (missing {missing})")
    cell = core.Cell(task, "demogen_arm", a.seed, plan.budgets[0])
    budget = core.resolved_budget(plan, cell, data)
    root = a.data_dir / core.short(task)
    arm = root / "arm_alone.arm.json"
    out = root / "arm_alone.zarr"
    if not out.exists():
        save_arm_model(calibrate_arm(data["source_1"]["path"], 10, source_residual=False), arm)
        n = plan.n_generated(task)
        # Same seed and targets as the table's DemoGen data, so the same actions (which all succeed open-loop).
        config = {"visibility": "none", "arm_model": str(arm)}
        args = GenerateArgs(data["source_1"]["path"], n, "random", False, core.GENERATION_SEED, config)
        run_generation(args, out, overwrite=False, progress=False, commit_every=10)
    if a.generate_only:
        return
    folder = a.runs_dir / "probes" / core.short(task) / f"arm_alone_seed{a.seed}"
    t0 = time.perf_counter()
    result = train([str(out)], folder, plan.config(), budget, a.seed, None, progress=False)
    report = evaluate(task, str(folder / "ckpt.pt"), plan.episodes, plan.eval_seed, progress=False)
    per_episode = [int(r.success) for r in report.results]
    record = {
        "task": task,
        "seed": a.seed,
        "budget": budget,
        "steps": result.steps,
        "successes": sum(per_episode),
        "episodes": len(per_episode),
        "per_episode": per_episode,
        "seconds": time.perf_counter() - t0,
        "commit": core.git_commit(),
    }
    dest = OUT / core.short(task) / f"demogen_arm_seed{a.seed}.json"
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(record, indent=1) + "\n")
    print(f"{core.short(task)} arm model alone, seed {a.seed}: {sum(per_episode)}/{len(per_episode)}")


if __name__ == "__main__":
    main()
