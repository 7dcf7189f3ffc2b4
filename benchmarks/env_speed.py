"""Env steps per second with the 512-point observation, and the cost of each stage.

Usage: python benchmarks/env_speed.py [--steps 300] [--env DemoGen/PickCube-v0 ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

import demogen_gym  # noqa: E402,F401
from demogen_gym import keys  # noqa: E402
from demogen_gym.camera import backproject  # noqa: E402
from demogen_gym.envs.tasks import TASKS  # noqa: E402
from demogen_gym.pointcloud import crop_mask, dbscan_inlier_mask, farthest_point_sample  # noqa: E402


def steps_per_second(env_id: str, steps: int, **kwargs) -> float:
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=0)
    hold = np.r_[obs[keys.AGENT_POS][:7], -1.0].astype(np.float32)
    env.step(hold)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(hold)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def stage_costs(env_id: str, repeats: int) -> dict[str, float]:
    env = gym.make(env_id, point_labels=True)
    env.reset(seed=0)
    base = env.unwrapped
    renderer, data = base._renderer, base.data
    depth = renderer.depth(data)
    K, T = base.camera_intrinsics, base.camera_extrinsics
    pts = backproject(depth, K, T)
    mask = crop_mask(pts, base.task.crop) & (depth.reshape(-1) < 3)
    valid = pts[mask]
    out = {
        "physics step (5 substeps)": median_ms(lambda: base._mw.do_simulation([-1, 1], 5), repeats),
        "depth render": median_ms(lambda: renderer.depth(data), repeats),
        "segmentation render": median_ms(lambda: renderer.labels(data), repeats),
        "rgb render": median_ms(lambda: renderer.rgb(data), repeats),
        "back-projection": median_ms(lambda: backproject(depth, K, T), repeats),
        "crop": median_ms(lambda: crop_mask(pts, base.task.crop), repeats),
        f"DBSCAN ({len(valid)} pts, 5 mm voxels)": median_ms(
            lambda: dbscan_inlier_mask(valid, 0.03, 6, 0.005), repeats
        ),
        f"FPS {len(valid)} -> 512": median_ms(lambda: farthest_point_sample(valid, 512), repeats),
    }
    env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--env", nargs="*", default=sorted(TASKS))
    parser.add_argument("--section", default="Env speed", help="RESULTS.md section to (re)write")
    args = parser.parse_args()
    rows = []
    for env_id in args.env:
        plain = steps_per_second(env_id, args.steps)
        labelled = steps_per_second(env_id, args.steps, point_labels=True)
        rgb = steps_per_second(env_id, max(args.steps // 3, 30), rgb=True)
        rows.append(f"| {env_id} | {plain:.0f} | {labelled:.0f} | {rgb:.0f} |")
        print(rows[-1], flush=True)
    rates = [float(r.split("|")[2]) for r in rows]
    # The stage breakdown reads MetaWorld internals; other backends report steps/s only.
    stages = stage_costs(args.env[0], 50) if args.env[0] in TASKS else {}
    body = [
        "Steps per second of `gym.make(ID)` (128x128 depth camera → crop → FPS to 512 points), "
        f"median over each env of {args.steps} steps. Goal: ≥ 100 steps/s; "
        f"min/median over tasks {min(rates):.0f}/{np.median(rates):.0f} steps/s.",
        "",
        "| env | steps/s (xyz) | steps/s (+ point_labels) | steps/s (+ rgb) |",
        "|---|---|---|---|",
        *rows,
        "",
        *(
            [f"Cost per stage on {args.env[0]} (median of 50, ms):", "", "| stage | ms |", "|---|---|"]
            + [f"| {k} | {v:.2f} |" for k, v in stages.items()]
            if stages
            else []
        ),
    ]
    command = "python benchmarks/env_speed.py" + ("" if args.env == sorted(TASKS) else " --env " + " ".join(args.env))
    write_section(args.section, command, "\n".join(body))
    print("\n".join(body))


if __name__ == "__main__":
    main()
