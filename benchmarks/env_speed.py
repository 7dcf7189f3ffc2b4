"""Env steps per second with the 512-point observation, and the cost of each stage.

Usage: python benchmarks/env_speed.py [--steps 300] [--repeats 1] [--env DemoGen/PickCube-v0 ...]
[--section NAME]

The MetaWorld ids are the default; the robosuite ids go to their own section
(``--section "Env speed (robosuite)"``), which also times robosuite's own ``step`` (the
control loop the env used before issue #13) in the same run.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import demogen_gym  # noqa: E402,F401
from benchmarks._results import write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.envs.tasks import TASKS  # noqa: E402
from demogen_gym.geometry.camera import backproject  # noqa: E402
from demogen_gym.geometry.pointcloud import crop_mask, dbscan_inlier_mask, farthest_point_sample  # noqa: E402


def steps_per_second(env_id: str, steps: int, robosuite_step: bool = False, **kwargs) -> float:
    env = gym.make(env_id, **kwargs)
    if robosuite_step:
        env.unwrapped._control_loop = None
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


def median_rate(env_id: str, steps: int, repeats: int, **kwargs) -> float:
    return float(np.median([steps_per_second(env_id, steps, **kwargs) for _ in range(repeats)]))


def physics_stages(base: gym.Env) -> dict[str, Callable[[], object]]:
    """The simulation step of the backend (for robosuite: the env's loop, robosuite's own, the IK)."""
    if hasattr(base, "_mw"):
        return {"physics step (5 substeps)": lambda: base._mw.do_simulation([-1, 1], 5)}
    arm = base._rs.robots[0].part_controllers[base._rs.robots[0].arms[0]]
    action = np.r_[base.data.qpos[arm.qpos_index], -1.0]
    site = base.ik.frame_pose(base.data) + np.r_[0.0, 0.0, 0.01, np.zeros(4)]  # an expert's step away
    substeps = int(base._rs.control_timestep / base._rs.model_timestep)
    return {
        f"physics step ({substeps} substeps, the env's control loop)": lambda: base._control_loop.step(action),
        f"physics step ({substeps} substeps, robosuite's step)": lambda: base._rs.step(action),
        "IK solve (target 1 cm away)": lambda: base.ik.solve(base.data, site, initial=action[:-1]),
    }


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
        **{name: median_ms(fn, repeats) for name, fn in physics_stages(base).items()},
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
    parser.add_argument("--repeats", type=int, default=1, help="runs per figure; the median is reported")
    parser.add_argument("--env", nargs="*", default=sorted(TASKS))
    parser.add_argument("--section", default="Env speed", help="section of its page to (re)write")
    args = parser.parse_args()
    robosuite = any(env_id not in TASKS for env_id in args.env)
    rows = []
    for env_id in args.env:
        plain = median_rate(env_id, args.steps, args.repeats)
        labelled = median_rate(env_id, args.steps, args.repeats, point_labels=True)
        rgb = median_rate(env_id, max(args.steps // 3, 30), args.repeats, rgb=True)
        row = f"| {env_id} | {plain:.0f} | {labelled:.0f} | {rgb:.0f} |"
        if robosuite:
            old = median_rate(env_id, args.steps, args.repeats, robosuite_step=env_id not in TASKS)
            row += f" {old:.0f} | {plain / old:.2f}x |"
        rows.append(row)
        print(rows[-1], flush=True)
    rates = [float(r.split("|")[2]) for r in rows]
    stages = stage_costs(args.env[0], 50)
    header = "| env | steps/s (xyz) | steps/s (+ point_labels) | steps/s (+ rgb) |"
    if robosuite:
        header += " steps/s (xyz, robosuite's step) | speed-up |"
    runs = f"median of {args.repeats} runs" if args.repeats > 1 else "one run"
    body = [
        "Steps per second of `gym.make(ID)` (128x128 depth camera → crop → FPS to 512 points), "
        f"{runs} of {args.steps} steps per env and column, holding the EE still. Goal: ≥ 100 steps/s; "
        f"min/median over tasks {min(rates):.0f}/{np.median(rates):.0f} steps/s (xyz).",
        *(
            [
                "",
                "The robosuite envs step the simulation with their own control loop (robosuite's first "
                "substep, then the joint-position torques only: the same physics bit for bit, "
                "`tests/test_speed_paths.py`); the robosuite's-step column runs the loop they used before, "
                "in the same run.",
            ]
            if robosuite
            else []
        ),
        "",
        header,
        "|---" * header.count(" |") + "|",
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
    command += "" if args.steps == 300 else f" --steps {args.steps}"
    command += "" if args.repeats == 1 else f" --repeats {args.repeats}"
    command += "" if args.section == "Env speed" else f" --section '{args.section}'"
    summary = (
        f"min / median {min(rates):.0f} / {np.median(rates):.0f} steps/s (xyz) over {len(rates)} tasks (goal ≥ 100)"
    )
    write_section(args.section, command, "\n".join(body), page="env_speed", summary=summary)
    print("\n".join(body))


if __name__ == "__main__":
    main()
