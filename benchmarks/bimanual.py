"""DemoGen/BimanualBasket-v0: scripted-expert success over seeded episodes, on both workspaces.

Writes ``benchmarks/results/bimanual/expert.json`` and the "Bimanual expert" section of
``benchmarks/RESULTS.md``.

Usage: python benchmarks/bimanual.py [--seeds 50] [--workspace evaluation generation]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import demogen_gym  # noqa: E402,F401
from benchmarks._results import machine, write_section  # noqa: E402
from demogen_gym import keys  # noqa: E402
from demogen_gym.policies import make_expert  # noqa: E402

ENV_ID = "DemoGen/BimanualBasket-v0"
OUT = Path(__file__).parent / "results" / "bimanual" / "expert.json"


def run(workspace: str, seeds: range) -> dict:
    """Expert episodes on ``workspace``: successes, lengths, failed seeds, seconds."""
    env = gym.make(ENV_ID, workspace=workspace)
    limit = env.spec.max_episode_steps
    # The expert acts on privileged state: rendering is skipped (the wrappers are not stepped);
    # the physics, IK and actions are those of the Gym loop.
    env.unwrapped.render_observations = False
    expert = make_expert(env)
    base = env.unwrapped
    lengths, failed = [], []
    t0 = time.perf_counter()
    for seed in seeds:
        obs, info = base.reset(seed=seed)
        expert.reset()
        steps, terminated = 0, False
        while not terminated and steps < limit:
            obs, _, terminated, _, info = base.step(expert(obs))
            steps += 1
        if info[keys.IS_SUCCESS]:
            lengths.append(steps)
        else:
            failed.append(seed)
        print(f"{workspace} seed {seed}: {'ok' if info[keys.IS_SUCCESS] else 'FAILED'} in {steps} steps", flush=True)
    env.close()
    return {
        "episodes": len(seeds),
        "successes": len(lengths),
        "success_rate": len(lengths) / len(seeds),
        "median_steps": float(np.median(lengths)) if lengths else None,
        "max_steps": max(lengths) if lengths else None,
        "failed_seeds": failed,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--workspace", nargs="+", default=["evaluation", "generation"])
    args = parser.parse_args()
    seeds = range(args.seeds)
    results = {w: run(w, seeds) for w in args.workspace}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"env_id": ENV_ID, "machine": machine(), "results": results}, indent=2) + "\n")
    rows = [
        f"| {w} | {r['successes']}/{r['episodes']} ({100 * r['success_rate']:.0f} %) | "
        f"{r['median_steps']} / {r['max_steps']} | {r['failed_seeds'] or '-'} | {r['seconds']} |"
        for w, r in results.items()
    ]
    body = [
        f"`{ENV_ID}`'s scripted expert (`policies/bimanual_basket.py`), seeds 0–{args.seeds - 1}, "
        "episode limit 250; goal ≥ 95 %. Figures in `benchmarks/results/bimanual/expert.json`.",
        "",
        "| workspace | success | median / max steps | failed seeds | s |",
        "|---|---|---|---|---|",
        *rows,
    ]
    command = f"python benchmarks/bimanual.py --seeds {args.seeds} --workspace {' '.join(args.workspace)}"
    write_section("Bimanual expert", command, "\n".join(body))


if __name__ == "__main__":
    main()
