"""The scripted experts under the out-of-distribution evaluation protocols: a baseline for DP3's figures.

Per task, the scripted expert (it plans its waypoints from the simulator's state at reset, so
it adapts to any initial pose, yawed included, but not to an object moved mid-episode) on
``--episodes`` evaluation configurations (seed 0): as planned, with every object turned by
each yaw offset (``YawOffsets``, offsets the task's objects can physically take), and with
the object moved twice per episode to a neighbouring spot (``Disturbances(2)``, 5 spots,
5 cm). What it says: whether a protocol's scenes are solvable from their start (yaw), and
how a policy that does not look again fares under disturbance — the floor a closed-loop
policy trained with ADR should beat.

Usage: python benchmarks/ood_protocols.py [--episodes 20]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import machine, spread, write_section  # noqa: E402
from demogen_gym.learning.evaluation import evaluate  # noqa: E402
from demogen_gym.learning.evaluation_protocols import Disturbances, YawOffsets  # noqa: E402

SECTION = "Experts under the out-of-distribution protocols"
# Offsets each task's objects can take (their yaw_limit): the cube any, the toaster ±30 degrees.
TASKS = {"DemoGen/PickCube-v0": (45.0, 90.0, 135.0), "DemoGen/HandlePress-v0": (-30.0, 30.0)}


def measure(env_id: str, offsets: tuple[float, ...], episodes: int) -> dict:
    """Success as planned, per yaw offset and under 2 disturbances."""
    plain = evaluate(env_id, "expert", episodes, seed=0, progress=False)
    yaw = evaluate(env_id, "expert", episodes, seed=0, progress=False, protocols=[YawOffsets(offsets)])
    disturbed = evaluate(env_id, "expert", episodes, seed=0, progress=False, protocols=[Disturbances(2)])
    return {
        "env_id": env_id,
        "episodes": episodes,
        "plain": plain.success_rate,
        "yaw_offsets": yaw.success_by_tag["yaw_offset"],
        "disturbed": disturbed.success_rate,
        "disturbances": disturbed.protocols["disturbances"],
        "seconds": round(plain.seconds + yaw.seconds + disturbed.seconds, 1),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", default="benchmarks/results/ood_protocols")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    rows = [measure(env_id, offsets, args.episodes) for env_id, offsets in TASKS.items()]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = {"machine": machine(), "load_1min_start": round(load, 1), "tasks": rows}
    (out / "experts.json").write_text(json.dumps(result, indent=1) + "\n")
    lines = [
        "| env | as planned | per yaw offset | 2 disturbances (5 cm) | disturbances applied / episode |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        yaw = ", ".join(f"{float(k):+g}°: {v:.0%}" for k, v in r["yaw_offsets"].items())
        lines.append(
            f"| {r['env_id']} | {r['plain']:.0%} | {yaw} | {r['disturbed']:.0%} | "
            f"{r['disturbances']['mean_applied']:.2f} |"
        )
    body = (
        "The scripted expert (waypoints planned from the simulator's state at reset: it adapts to any start "
        f"pose but is blind to a displacement mid-episode) on {args.episodes} evaluation configurations "
        "(seed 0) per column: as planned; every object turned by each offset about world z "
        "(`--yaw-offsets`, offsets within the objects' yaw_limit); the object moved twice per episode by 5 cm "
        "to one of 5 spots at seeded moments in 10-60 % of the episode (`--disturb 2`; an episode that "
        "succeeds before a planned moment is not disturbed then). The open-loop floor a policy under a protocol "
        f"is read against. Load (1 min) {load:.1f} at the start.\n\n"
        + "\n".join(lines)
        + f"\n\n(`{out / 'experts.json'}`)"
    )
    key = "; ".join(
        f"{r['env_id'].split('/')[1].split('-')[0]} {100 * r['plain']:.0f} % as planned, "
        f"{spread(100 * v for v in r['yaw_offsets'].values())} % per yaw offset, "
        f"{100 * r['disturbed']:.0f} % with 2 disturbances"
        for r in rows
    )
    command = f"python benchmarks/ood_protocols.py --episodes {args.episodes}"
    write_section(SECTION, command, body, page="ood_protocols", summary=f"the scripted expert: {key}")
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
