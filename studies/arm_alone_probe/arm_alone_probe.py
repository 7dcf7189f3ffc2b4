"""Probe: the identified arm without the source's residual, trained and evaluated as a table cell.

The table's ``demogen_arm`` data add the source's residual back within a fitted reach; this
makes the same demos with the model alone (``identify_arm.py --no-source-residual``) and
trains / evaluates them exactly as the 1-epoch table's cell of that task and seed (config,
budget, evaluation episodes). Writes ``studies/arm_alone_probe/results/<task>/demogen_arm_seed<k>.json``.

Usage: python studies/arm_alone_probe/arm_alone_probe.py --env Assembly --seed 0
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# The table's entry point and its own package, `simtable`, as the table imports them; the root for `demogen_gym`
# when run as a file.
sys.path[:0] = [str(HERE.parents[1] / "benchmarks"), str(HERE.parents[1])]
import sim_table  # noqa: E402
from simtable import core  # noqa: E402

from demogen_gym.cli.generate import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.generation.arm_identification import save_arm_model  # noqa: E402
from demogen_gym.robots.arm_calibration import calibrate_arm  # noqa: E402

OUT = HERE / "results"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--data-dir", type=Path, default=core.DATA_DIR)
    p.add_argument("--runs-dir", type=Path, default=core.RUNS_DIR)
    p.add_argument("--generate-only", action="store_true", help="make the data and stop (before parallel seeds)")
    a = p.parse_args()
    task = core.resolve_task(a.env)
    plan = sim_table.probe_plan(task, "demogen_arm")  # the 1-epoch quick table's own plan
    data, budget = core.probe_budget(plan, task, "demogen_arm", a.seed, a.data_dir)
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
    dest = OUT / core.short(task) / f"demogen_arm_seed{a.seed}.json"
    record = core.probe_cell(plan, task, a.seed, budget, out, folder, dest)
    print(f"{core.short(task)} arm model alone, seed {a.seed}: {record['successes']}/{record['episodes']}")


if __name__ == "__main__":
    main()
