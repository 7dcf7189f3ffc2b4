"""Cost of synthesising generated demos, against executing the same plans in the simulator.

For 512 and 1024 points: a PickCube source demo is collected, then N targets are generated
(a) in memory, (b) including the zarr write, and (c) MimicGen-style: the same adapted
actions are executed in MuJoCo with rendering to obtain the observations. All three in one
run, medians over repeats. Paper: 0.15 ms per obs-action pair, 10 ms per trajectory.

Usage: python benchmarks/synthesis_speed.py [--n 200] [--rollouts 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

import demogen_gym  # noqa: E402,F401
from demogen_gym import keys  # noqa: E402
from demogen_gym.collect import collect  # noqa: E402
from demogen_gym.dataset import DatasetInfo, DemoWriter, load_dataset  # noqa: E402
from demogen_gym.generation import GenerationConfig, random_targets  # noqa: E402
from demogen_gym.generation.dataset_io import episode_from_generated, sources_from_dataset, workspace_from_dataset  # noqa: E402
from demogen_gym.generation.pipeline import generate_one, parse_source  # noqa: E402

ENV_ID = "DemoGen/PickCube-v0"
BATCH = 50


def measure(num_points: int, n: int, rollouts: int, repeats: int, tmp: Path) -> dict[str, float]:
    src_path = tmp / f"src_{num_points}.zarr"
    collect(ENV_ID, 1, 0, src_path, env_kwargs={"num_points": num_points}, overwrite=True, progress=False)
    ds = load_dataset(src_path)
    source = sources_from_dataset(ds)[0]
    cfg = GenerationConfig(parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]))
    parsed = parse_source(source, cfg)
    targets = random_targets(workspace_from_dataset(ds), n, seed=0)

    mem = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        demos = [generate_one(parsed, t, cfg) for t in targets]
        mem.append(time.perf_counter() - t0)
    pairs = sum(d.length for d in demos)

    disk, disk1 = [], []
    for r in range(repeats):
        info = DatasetInfo(**{**ds.info.__dict__})
        t0 = time.perf_counter()
        writer = DemoWriter.create(tmp / f"gen_{num_points}_{r}.zarr", info, overwrite=True)
        batch = []
        for t in targets:  # as scripts/generate.py --commit-every BATCH
            batch.append(episode_from_generated(generate_one(parsed, t, cfg), source.first_frame_labels))
            if len(batch) == BATCH:
                writer.append_many(batch)
                batch = []
        writer.append_many(batch)
        disk.append(time.perf_counter() - t0)
        writer1 = DemoWriter.create(tmp / f"gen1_{num_points}_{r}.zarr", info, overwrite=True)
        t0 = time.perf_counter()
        for t in targets[:20]:  # one commit per episode (the default)
            writer1.append(episode_from_generated(generate_one(parsed, t, cfg), source.first_frame_labels))
        disk1.append((time.perf_counter() - t0) / 20)

    env = gym.make(ENV_ID, workspace="generation", num_points=num_points, terminate_on_success=False)
    sim_pairs, t0 = 0, time.perf_counter()
    for demo in demos[:rollouts]:
        poses = dict(zip(ds.info.object_names, demo.target_poses.tolist(), strict=True))
        env.reset(seed=0, options={keys.OPT_OBJECT_POSES: poses})
        for a in demo.actions:
            env.step(a)
        sim_pairs += demo.length
    sim = (time.perf_counter() - t0) / sim_pairs
    env.close()
    m, d = float(np.median(mem)) / pairs, float(np.median(disk)) / pairs
    d1 = float(np.median(disk1)) / (pairs / n)
    return {"pairs": pairs, "T": pairs / n, "mem": m, "disk": d, "disk1": d1, "sim": sim}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--rollouts", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for points in (512, 1024):
            r = measure(points, args.n, args.rollouts, args.repeats, Path(tmp))
            rows.append(
                f"| {points} | {1e6 * r['mem']:.1f} | {1e3 * r['mem'] * r['T']:.2f} | {1e6 * r['disk']:.1f} | "
                f"{1e3 * r['disk'] * r['T']:.2f} | {1e6 * r['disk1']:.0f} | {1e3 * r['sim']:.2f} | "
                f"{r['sim'] / r['mem']:.0f}x | {r['sim'] / r['disk']:.0f}x |"
            )
            print(rows[-1], flush=True)
    body = [
        f"{ENV_ID}, one source demo, {args.n} random targets over the generation range, median of {args.repeats} runs; "
        f"the simulator column executes {args.rollouts} of the same plans in MuJoCo with rendering "
        "(the MimicGen-style alternative). Paper: 0.15 ms per pair, 10 ms per trajectory. "
        "Goals: ≤ 15 µs per pair in memory, ≥ 1000x cheaper than the rollout.",
        "",
        "| points | µs/pair (memory) | ms/trajectory (memory) | µs/pair (+ zarr, 50 per commit) "
        "| ms/trajectory (+ zarr) | µs/pair (+ zarr, 1 per commit) | ms/pair (simulator) | sim / memory | sim / zarr |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    write_section("Synthesis speed", "python benchmarks/synthesis_speed.py", "\n".join(body))


if __name__ == "__main__":
    main()
