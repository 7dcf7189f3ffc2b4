"""Open-loop success and point-cloud fidelity of generated demos, for every task.

Per task: collect one source demo (seed 0), generate 100 demos (one-object tasks) or 200
(two-object tasks) at random targets over the paper's generation range, replay them
open-loop in the simulator and compare the synthetic clouds with re-rendered ones.

Usage: python benchmarks/validation_figures.py [--env ID ...] [--chamfer-every 2]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

import demogen_gym  # noqa: E402,F401
from demogen_gym.collect import collect  # noqa: E402
from demogen_gym.envs.robosuite_env import ROBOSUITE_TASKS  # noqa: E402
from demogen_gym.envs.tasks import TASKS, task_class  # noqa: E402
from demogen_gym.generation.cli import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.validation import validate_dataset  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", nargs="*", default=sorted(TASKS))
    parser.add_argument("--chamfer-every", type=int, default=2)
    parser.add_argument("--scale", type=float, default=1.0, help="fraction of the 100/200 demos (for quick runs)")
    parser.add_argument("--json", default=None, help="also write all reports here")
    parser.add_argument("--section", default="Generated-demo validation", help="RESULTS.md section to (re)write")
    args = parser.parse_args()
    rows, reports = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for env_id in args.env:
            t0 = time.perf_counter()
            k = len(task_class(env_id).objects) if env_id in TASKS else len(ROBOSUITE_TASKS[env_id].objects)
            n = max(1, round((100 if k == 1 else 200) * args.scale))
            src, gen = Path(tmp) / "src.zarr", Path(tmp) / "gen.zarr"
            collect(env_id, 1, 0, src, overwrite=True, progress=False)
            run_generation(GenerateArgs(str(src), n, "random", False, 0), gen, overwrite=True, progress=False)
            report = validate_dataset(gen, chamfer_every=args.chamfer_every, progress=False)
            reports[env_id] = report
            stages = report["chamfer_m"]
            per_stage = "; ".join(
                f"{s}: {1e3 * v['synthetic']:.1f} / {1e3 * v['noise_floor']:.1f}"
                for s, v in stages.items()
                if s != "all"
            )
            rows.append(
                f"| {env_id} | {n} | {report['successes']}/{n} ({100 * report['success_rate']:.1f} %) | "
                f"{1e3 * stages['all']['synthetic']:.1f} | {1e3 * stages['all']['noise_floor']:.1f} | {per_stage} | "
                f"{time.perf_counter() - t0:.0f} |"
            )
            print(rows[-1], flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(reports, indent=2))
    body = [
        "One source demo per task (expert, seed 0), demos generated at random targets over the generation "
        f"range (seed 0), replayed open-loop in MuJoCo. Chamfer (mm) between each synthetic cloud and the "
        f"re-rendered one every {args.chamfer_every} frames, next to the noise floor (two FPS draws of the same "
        "render). Goal: ≥ 98 % open-loop success.",
        "",
        "| env | demos | open-loop success | Chamfer all (mm) | noise floor (mm) "
        "| by stage: synthetic / floor (mm) | s |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]
    command = "python benchmarks/validation_figures.py" + (
        "" if args.env == sorted(TASKS) else " --env " + " ".join(args.env)
    )
    write_section(args.section, command, "\n".join(body))


if __name__ == "__main__":
    main()
