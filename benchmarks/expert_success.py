"""Scripted-expert success rate per task over 50 seeds, on both workspaces.

Usage: python benchmarks/expert_success.py [--seeds 50] [--env ID ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import demogen_gym  # noqa: E402,F401
from benchmarks._results import spread, write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.envs.tasks import TASKS  # noqa: E402
from demogen_gym.experts import make_expert  # noqa: E402


def success_rate(env_id: str, workspace: str, seeds: range) -> tuple[int, list[int], list[int]]:
    env = gym.make(env_id, workspace=workspace)
    limit = env.spec.max_episode_steps
    # Experts act on privileged state: skip rendering (the wrappers are not stepped).
    env.unwrapped.render_observations = False
    expert = make_expert(env)
    env = env.unwrapped
    wins, lengths, failed = 0, [], []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        expert.reset()
        terminated = False
        steps = 0
        while not terminated and steps < limit:
            obs, _, terminated, _, info = env.step(expert(obs))
            steps += 1
        if info[keys.IS_SUCCESS]:
            wins += 1
            lengths.append(steps)
        else:
            failed.append(seed)
    env.close()
    return wins, lengths, failed


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--env", nargs="*", default=sorted(TASKS))
    parser.add_argument("--section", default="Expert success", help="section of its page to (re)write")
    args = parser.parse_args()
    seeds = range(args.seeds)
    rows, wins = [], []
    for env_id in args.env:
        t0 = time.perf_counter()
        ev, ev_len, ev_fail = success_rate(env_id, "evaluation", seeds)
        ge, _, ge_fail = success_rate(env_id, "generation", seeds)
        n = len(seeds)
        wins.append((ev, ge))
        rows.append(
            f"| {env_id} | {ev}/{n} ({100 * ev / n:.0f} %) | {ge}/{n} ({100 * ge / n:.0f} %) | "
            f"{int(np.median(ev_len)) if ev_len else '-'} / {max(ev_len) if ev_len else '-'} | "
            f"{ev_fail or '-'} | {ge_fail or '-'} | {time.perf_counter() - t0:.0f} |"
        )
        print(rows[-1], flush=True)
    body = [
        f"Scripted experts in the standard Gym loop (`gym.make(ID, workspace=...)`), seeds 0–{args.seeds - 1}. "
        "Goal: ≥ 95 % on the evaluation range.",
        "",
        "| env | evaluation | generation | median / max steps (eval) | failed seeds (eval) | failed seeds (gen) | s |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]
    command = "python benchmarks/expert_success.py" + (
        "" if args.env == sorted(TASKS) else " --env " + " ".join(args.env)
    )
    summary = (
        f"evaluation range {spread(e for e, _ in wins)}/{len(seeds)} seeds per task, generation range "
        f"{spread(g for _, g in wins)}/{len(seeds)}, over {len(wins)} tasks (goal ≥ 95 % on the evaluation range)"
    )
    write_section(args.section, command, "\n".join(body), page="expert_success", summary=summary)


if __name__ == "__main__":
    main()
