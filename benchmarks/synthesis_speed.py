"""Cost of synthesising generated demos: per demo, batched, through the CLI, against the copy floor and the rollout.

For 512 and 1024 points a PickCube source demo is collected, then N random targets are
generated, all in one run, medians over repeats:

* **per demo**: ``generate_one`` target by target (the path of earlier releases);
* **batched**: ``generate_batch`` (the targets of one source adapted and synthesised
  together; the same arrays bit for bit);
* **copy floor**: one copy of the output arrays (clouds, proprio, actions) — what any
  synthesis must at least write;
* **CLI marginal**: ``scripts/generate.py``'s ``run_generation`` with its default flags (batched
  synthesis, commits by time from a writer thread, zarr with blosc), as the difference
  between a run of N and of N/4 targets over their difference in pairs — the fixed costs
  (loading and parsing the source, creating the output) cancel;
* **simulator**: the same adapted actions executed in MuJoCo with rendering (MimicGen-style).

Paper: 0.15 ms per obs-action pair, 10 ms per trajectory.

Usage: python benchmarks/synthesis_speed.py [--n 200] [--rollouts 10] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import demogen_gym  # noqa: E402,F401
from benchmarks._results import write_section  # noqa: E402
from demogen_gym import keys  # noqa: E402
from demogen_gym.collect import collect  # noqa: E402
from demogen_gym.dataset import load_dataset  # noqa: E402
from demogen_gym.generation import GenerationConfig, random_targets  # noqa: E402
from demogen_gym.generation.cli import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset  # noqa: E402
from demogen_gym.generation.pipeline import generate_batch, generate_one, parse_source, target_seed  # noqa: E402

ENV_ID = "DemoGen/PickCube-v0"


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure(num_points: int, n: int, rollouts: int, repeats: int, tmp: Path) -> dict[str, float]:
    src_path = tmp / f"src_{num_points}.zarr"
    collect(ENV_ID, 1, 0, src_path, env_kwargs={"num_points": num_points}, overwrite=True, progress=False)
    ds = load_dataset(src_path)
    source = sources_from_dataset(ds)[0]
    cfg = GenerationConfig(parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]))
    parsed = parse_source(source, cfg)
    targets = random_targets(workspace_from_dataset(ds), n, seed=0)

    def per_demo():
        return [
            generate_one(parsed, t, GenerationConfig(**{**cfg.__dict__, "seed": target_seed(0, i)}))
            for i, t in enumerate(targets)
        ]

    demos = per_demo()
    pairs = sum(d.length for d in demos)
    t_one = _median_time(per_demo, repeats)
    t_batch = _median_time(lambda: list(generate_batch([parsed], targets, cfg)), repeats)
    outputs = [np.concatenate([d.point_clouds.reshape(d.length, -1), d.agent_pos, d.actions], 1) for d in demos]
    t_copy = _median_time(lambda: [o.copy() for o in outputs], repeats)

    def cli_run(m: int, r: int) -> float:
        args = GenerateArgs(str(src_path), m, seed=0, config=None)
        t0 = time.perf_counter()
        run_generation(args, tmp / f"cli_{num_points}_{m}_{r}.zarr", overwrite=True, progress=False)
        return time.perf_counter() - t0

    small = max(1, n // 4)
    cli_full, cli_small = [], []
    for r in range(repeats):
        cli_full.append(cli_run(n, r))
        cli_small.append(cli_run(small, r))
    small_pairs = load_dataset(tmp / f"cli_{num_points}_{small}_0.zarr").num_steps
    full_pairs = load_dataset(tmp / f"cli_{num_points}_{n}_0.zarr").num_steps
    cli_marginal = (float(np.median(cli_full)) - float(np.median(cli_small))) / (full_pairs - small_pairs)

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
    return {
        "T": pairs / n,
        "one": t_one / pairs,
        "batch": t_batch / pairs,
        "copy": t_copy / pairs,
        "cli": cli_marginal,
        "sim": sim,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--rollouts", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    load = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for points in (512, 1024):
            r = measure(points, args.n, args.rollouts, args.repeats, Path(tmp))
            rows.append(
                f"| {points} | {1e6 * r['one']:.1f} | {1e6 * r['batch']:.1f} | {r['one'] / r['batch']:.1f}x | "
                f"{1e3 * r['batch'] * r['T']:.2f} | {1e6 * r['copy']:.2f} | {r['batch'] / r['copy']:.1f}x | "
                f"{1e6 * r['cli']:.1f} | {1e3 * r['sim']:.2f} | {r['sim'] / r['batch']:.0f}x | "
                f"{r['sim'] / r['cli']:.0f}x |"
            )
            print(rows[-1], flush=True)
    load_after = os.getloadavg()
    body = [
        f"{ENV_ID}, one source demo, {args.n} random targets over the generation range, median of {args.repeats} runs "
        f"in one process; the simulator column executes {args.rollouts} of the same plans in MuJoCo with rendering "
        "(the MimicGen-style alternative). Per demo: `generate_one` per target; batched: `generate_batch` (the same "
        "arrays, bit for bit); copy floor: one copy of the output arrays; CLI marginal: `run_generation` with "
        f"default flags (zarr write included), N vs N/4 targets. Load average (1 min) {load[0]:.1f} at the start, "
        f"{load_after[0]:.1f} at the end: the machine is shared, so compare columns of one row, not runs. "
        "Paper: 0.15 ms per pair, 10 ms per trajectory. Goals (issue #13): ≤ 5 µs per pair in memory at 1024 "
        "points, within 3x of the copy floor, ≥ 1000x cheaper than the rollout; CLI ≤ 25 µs per pair.",
        "",
        "| points | µs/pair per demo | µs/pair batched | speed-up | ms/trajectory batched | µs/pair copy floor "
        "| batched / floor | µs/pair CLI marginal (+ zarr) | ms/pair simulator | sim / batched | sim / CLI |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    write_section("Synthesis speed", "python benchmarks/synthesis_speed.py", "\n".join(body))


if __name__ == "__main__":
    main()
