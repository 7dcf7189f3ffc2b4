"""Wall time of ``validate.py`` on 1 and 2 Ray workers, and that both give the same report.

Collects one PickCube source (seed 0), generates ``--n`` demos from it (random targets, seed 0)
in a scratch folder, then replays them open-loop with ``validate_dataset(..., workers=N)`` for
N = 1 and 2. The reports must be identical but for their times; the figure is the wall-time
ratio (issue #13's goal: <= 0.75 with 2 workers). Ray's start and the actors' env builds are
inside the 2-worker time.

Usage: python benchmarks/parallel_validation.py [--n 100] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import machine, write_section  # noqa: E402
from demogen_gym.learning.validation import validate_dataset  # noqa: E402

SECTION = "Parallel validation (Ray)"
ENV = "DemoGen/PickCube-v0"
ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "parallel_validation" / "pick_cube.json"


def _timed(dataset: Path, workers: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """One validation: its timing row and its report without the times."""
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    report = validate_dataset(dataset, progress=False, workers=workers)
    row = {
        "workers": workers,
        "wall_s": round(time.perf_counter() - t0, 2),
        "success_rate": report["success_rate"],
        "load_1min_before": round(load_before, 2),
        "load_1min_after": round(os.getloadavg()[0], 2),
    }
    # Times and the worker count are the only fields allowed to differ between the two runs.
    same = {k: v for k, v in report.items() if k not in ("seconds", "workers", "seconds_per_episode")}
    return row, same


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100, help="generated demos to validate")
    parser.add_argument("--workdir", default=None, help="scratch folder (a temporary one by default)")
    args = parser.parse_args()
    work = Path(args.workdir or tempfile.mkdtemp(prefix="parallel_validation_"))
    work.mkdir(parents=True, exist_ok=True)
    source, generated = work / "source.zarr", work / "generated.zarr"
    py = sys.executable
    for cmd in (
        [py, "scripts/collect.py", "--env", ENV, "--episodes", "1", "--seed", "0", "--out", str(source),
         "--overwrite"],
        [py, "scripts/generate.py", "--source", str(source), "--n", str(args.n), "--mode", "random", "--seed", "0",
         "--out", str(generated), "--overwrite"],
    ):  # fmt: skip
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
    one, rep1 = _timed(generated, 1)
    two, rep2 = _timed(generated, 2)
    import ray

    ray.shutdown()
    if rep1 != rep2:
        raise SystemExit("the 2-worker validation report differs from the 1-worker one")
    ratio = round(two["wall_s"] / one["wall_s"], 3)
    result = {
        "env_id": ENV,
        "demos": args.n,
        "cores": os.cpu_count(),
        "machine": machine(),
        "identical_reports": True,
        "runs": [one, two],
        "ratio_wall_2_over_1": ratio,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    rows = "\n".join(
        f"| {r['workers']} | {r['wall_s']:.1f} | {r['success_rate']:.0%} | "
        f"{r['load_1min_before']:.1f} / {r['load_1min_after']:.1f} |"
        for r in result["runs"]
    )
    body = (
        f"`validate_dataset(generated, workers=N)` on {args.n} PickCube demos generated from one source (seed 0); "
        "the two reports are identical but for their times (checked). Wall: the whole call, Ray's start and the "
        "actors' env builds included.\n\n"
        "| workers | wall (s) | open-loop success | load 1 min before / after |\n|---|---|---|---|\n"
        f"{rows}\n\n2 workers / 1: **{ratio:.2f}x** wall on {result['cores']} cores (goal <= 0.75x) "
        f"(`{OUT.relative_to(ROOT)}`)."
    )
    key = (
        f"2 workers / 1: {ratio:.2f}x wall on {args.n} demos, {result['cores']} cores (goal ≤ 0.75x; reports identical)"
    )
    command = f"python benchmarks/parallel_validation.py --n {args.n}"
    write_section(SECTION, command, body, page="parallel_validation", summary=key)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
