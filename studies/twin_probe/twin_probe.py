"""Probe: DemoGen with a mismatched twin of the arm, trained and evaluated as a table cell.

The table's ``demogen_simarm`` data take the EE pose from the simulator's own arm, an exact
twin. A real arm's twin is off; ``benchmarks/arm_twin_mismatch.py`` measures how far its EE
then is. This measures what that costs the policy: the same demos (the table's DemoGen seed and
targets, so the same actions, which all succeed open-loop) synthesised with a twin whose
parameters are scaled (``--scales NAME=FACTOR``, :data:`demogen_gym.robots.arm_simulation.TWIN_PARAMETERS`),
trained and evaluated exactly as the 1-epoch table's cell of that task and seed (config,
budget, evaluation episodes). Writes ``studies/twin_probe/results/<task>/<scales>_seed<k>.json``.

Usage: python studies/twin_probe/twin_probe.py --env PickCube --scales body_masses=1.25 --seed 0 [--generate-only]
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
from demogen_gym.data.dataset import load_dataset  # noqa: E402

OUT = HERE / "results"


def parse_scales(items: list[str]) -> dict[str, float]:
    """``NAME=FACTOR`` items as a table (the generation config's ``arm_simulation.scales``)."""
    scales = {}
    for item in items:
        name, sep, factor = item.partition("=")
        try:
            scales[name] = float(factor)
        except ValueError:
            sep = ""
        if not sep:
            raise SystemExit(f"--scales: expected NAME=FACTOR, got {item!r}")
    return scales


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--scales", nargs="+", required=True, help="NAME=FACTOR of the twin's parameters")
    p.add_argument("--data-dir", type=Path, default=core.DATA_DIR)
    p.add_argument("--runs-dir", type=Path, default=core.RUNS_DIR)
    p.add_argument("--generate-only", action="store_true", help="make the data and stop (before parallel seeds)")
    a = p.parse_args()
    scales = parse_scales(a.scales)
    tag = "_".join(f"{k}{v:g}" for k, v in scales.items())
    task = core.resolve_task(a.env)
    plan = sim_table.probe_plan(task, "demogen_simarm")  # the 1-epoch quick table's own plan
    data, budget = core.probe_budget(plan, task, "demogen_simarm", a.seed, a.data_dir)
    out = a.data_dir / core.short(task) / f"twin_{tag}.zarr"
    # Same seed and targets as the table's DemoGen data, so the same actions. A finished output is resumed with
    # nothing left to do; a killed one is completed (run_generation refuses another run's output).
    config = {"visibility": "none", "arm_simulation": {"scales": scales}}
    n = plan.n_generated(task)
    args = GenerateArgs(data["source_1"]["path"], n, "random", False, core.GENERATION_SEED, config)
    if not out.exists() or load_dataset(out).num_episodes < n:  # seeds run in parallel read a finished output
        run_generation(args, out, overwrite=False, progress=False, commit_every=10)
    if a.generate_only:
        return
    folder = a.runs_dir / "probes" / core.short(task) / f"twin_{tag}_seed{a.seed}"
    dest = OUT / core.short(task) / f"{tag}_seed{a.seed}.json"
    record = core.probe_cell(plan, task, a.seed, budget, out, folder, dest, scales=scales)
    print(f"{core.short(task)} twin {tag}, seed {a.seed}: {record['successes']}/{record['episodes']}")


if __name__ == "__main__":
    main()
