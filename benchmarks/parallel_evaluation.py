"""Wall time of ``evaluate`` on 1 and 2 Ray workers (the same report, checked), with the machine's load.

The scripted expert on ``--episodes`` PickCube configurations (seed 0), once in-process
(``workers=1``) and once split over a local Ray of 2 workers (one env and expert each).
Two times per run: the whole call (Ray start, actor and env creation included) and the
episode loop (``EvalReport.seconds``; with Ray it includes the actors' own start-up, imports
and ``gym.make``, as Ray starts them asynchronously). The reports must be identical but for those
times. The 1-minute load average is read before and after each run: on a shared machine
it says how many cores the run really had.

Usage: python benchmarks/parallel_evaluation.py [--episodes 20] [--out benchmarks/results/parallel_evaluation]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import machine, write_section  # noqa: E402
from demogen_gym.learning.evaluation import evaluate  # noqa: E402

SECTION = "Parallel evaluation (Ray)"
ENV = "DemoGen/PickCube-v0"


def run(workers: int, episodes: int) -> tuple[dict, dict]:
    """One evaluation; its timing row and its report without the times."""
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    report = evaluate(ENV, "expert", episodes, seed=0, progress=False, workers=workers)
    wall = time.perf_counter() - t0
    row = {
        "workers": workers,
        "wall_s": round(wall, 2),
        "episode_loop_s": round(report.seconds, 2),
        "success_rate": report.success_rate,
        "load_1min_before": round(load_before, 2),
        "load_1min_after": round(os.getloadavg()[0], 2),
    }
    out = report.to_json()
    out.pop("seconds"), out.pop("workers")
    return row, out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default="benchmarks/results/parallel_evaluation")
    args = parser.parse_args()
    one, rep1 = run(1, args.episodes)
    two, rep2 = run(2, args.episodes)
    import ray

    ray.shutdown()
    if rep1 != rep2:
        raise SystemExit("the 2-worker report differs from the 1-worker one")
    result = {
        "env_id": ENV,
        "policy": "expert",
        "episodes": args.episodes,
        "cores": os.cpu_count(),
        "machine": machine(),
        "identical_reports": True,
        "runs": [one, two],
        "ratio_wall_2_over_1": round(two["wall_s"] / one["wall_s"], 3),
        "ratio_loop_2_over_1": round(two["episode_loop_s"] / one["episode_loop_s"], 3),
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "pick_cube_expert.json").write_text(json.dumps(result, indent=1) + "\n")
    rows = "\n".join(
        f"| {r['workers']} | {r['wall_s']:.1f} | {r['episode_loop_s']:.1f} | {r['success_rate']:.0%} | "
        f"{r['load_1min_before']:.1f} / {r['load_1min_after']:.1f} |"
        for r in result["runs"]
    )
    body = (
        f"`evaluate('{ENV}', 'expert', {args.episodes}, seed=0, workers=N)`; the two reports are identical "
        "but for their times (checked). Wall: the whole call (Ray start, actors, envs); loop: the episodes "
        "(with Ray also the actors' start-up, which overlaps the first episodes).\n\n"
        "| workers | wall (s) | loop (s) | success | load 1 min before / after |\n|---|---|---|---|---|\n"
        f"{rows}\n\n2 workers / 1: wall {result['ratio_wall_2_over_1']:.2f}x, loop "
        f"{result['ratio_loop_2_over_1']:.2f}x, on {result['cores']} cores shared with other jobs "
        f"(`{out / 'pick_cube_expert.json'}`)."
    )
    key = (
        f"2 workers / 1: wall {result['ratio_wall_2_over_1']:.2f}x, episode loop {result['ratio_loop_2_over_1']:.2f}x "
        f"({args.episodes} expert episodes, {result['cores']} cores; reports identical)"
    )
    command = f"python benchmarks/parallel_evaluation.py --episodes {args.episodes}"
    write_section(SECTION, command, body, page="parallel_evaluation", summary=key)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
