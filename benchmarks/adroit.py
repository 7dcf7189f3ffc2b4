"""DemoGen/AdroitRelocate-v0: the scripted expert's success rate over seeded episodes, both ranges.

Each episode runs the expert in the Gym loop of the unwrapped env (no rendering: the expert
reads privileged state) for the id's whole step limit, not stopping at the first success, so
that the ball's final distance to the goal says where the expert leaves it. Reported per
range: successes (success at any step), median / max steps to the first success, the failed
seeds, the episodes where an action was clipped (a target outside the base's joint ranges),
and the final ball-goal distance.

Usage: python benchmarks/adroit.py [--seeds 50]

Writes ``benchmarks/results/adroit/expert.json`` and the "Adroit relocate expert" section of
``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

from demogen_gym import keys  # noqa: E402
from demogen_gym.envs.adroit_env import AdroitRelocate, AdroitRelocateEnv  # noqa: E402
from demogen_gym.envs.registry import ENVS  # noqa: E402
from demogen_gym.policies import make_expert  # noqa: E402

OUT = Path(__file__).parent / "results" / "adroit" / "expert.json"


def run_range(workspace: str, seeds: range) -> dict:
    """Expert rollouts on one object range; returns the per-range figures."""
    env_id = AdroitRelocate.env_id
    env = AdroitRelocateEnv(workspace=workspace, terminate_on_success=False)
    env.render_observations = False
    expert = make_expert(env, env_id)
    limit = ENVS[env_id].max_episode_steps
    lengths, failed, clipped, distances = [], [], [], []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        expert.reset()
        any_clip, first_success = False, None
        for step in range(1, limit + 1):
            obs, _, _, _, info = env.step(expert(obs))
            any_clip |= bool(info[keys.ACTION_CLIPPED])
            if info[keys.IS_SUCCESS] and first_success is None:
                first_success = step
        poses = info[keys.OBJECT_POSES]
        distances.append(float(np.linalg.norm(poses["ball"][:3] - poses["goal"][:3])))
        if first_success is not None:
            lengths.append(first_success)
        else:
            failed.append(seed)
        if any_clip:
            clipped.append(seed)
    env.close()
    n = len(seeds)
    return {
        "workspace": workspace,
        "episodes": n,
        "successes": n - len(failed),
        "success_rate": (n - len(failed)) / n,
        "median_steps": float(np.median(lengths)) if lengths else None,
        "max_steps": max(lengths) if lengths else None,
        "failed_seeds": failed,
        "clipped_seeds": clipped,
        "final_distance_median_m": float(np.median(distances)),
        "final_distance_max_m": float(np.max(distances)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    args = parser.parse_args()
    seeds = range(args.seeds)
    t0 = time.perf_counter()
    results = [run_range(w, seeds) for w in ("evaluation", "generation")]
    seconds = time.perf_counter() - t0
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"env_id": AdroitRelocate.env_id, "seconds": seconds, "ranges": results}, indent=2))
    rows = [
        f"| {r['workspace']} | {r['successes']}/{r['episodes']} ({100 * r['success_rate']:.0f} %) | "
        f"{r['median_steps']} / {r['max_steps']} | {r['failed_seeds'] or '-'} | {r['clipped_seeds'] or '-'} | "
        f"{1000 * r['final_distance_median_m']:.1f} / {1000 * r['final_distance_max_m']:.1f} |"
        for r in results
    ]
    for row in rows:
        print(row)
    env_id, figures = AdroitRelocate.env_id, OUT.relative_to(Path(__file__).parent.parent)
    body = "\n".join(
        [
            f"`AdroitRelocateExpert` on `{env_id}` (unwrapped env, no rendering), seeds 0–{args.seeds - 1}, "
            f"all {ENVS[env_id].max_episode_steps} steps run; success = ball centre within 5 cm of the "
            f"goal's. Goal: ≥ 90 % on the evaluation range. Figures in `{figures}` ({seconds:.0f} s).",
            "",
            "| range | success | median / max steps to success | failed seeds | seeds with a clipped action | "
            "final ball-goal distance, median / max (mm) |",
            "|---|---|---|---|---|---|",
            *rows,
        ]
    )
    write_section("Adroit relocate expert", f"python benchmarks/adroit.py --seeds {args.seeds}", body)


if __name__ == "__main__":
    main()
