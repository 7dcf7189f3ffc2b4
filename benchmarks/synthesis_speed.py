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
import inspect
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
from benchmarks._results import spread, write_section  # noqa: E402
from demogen_gym.cli.generate import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import load_dataset  # noqa: E402
from demogen_gym.experts.collect import collect  # noqa: E402
from demogen_gym.generation import GenerationConfig, random_targets  # noqa: E402
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset  # noqa: E402
from demogen_gym.generation.pipeline import generate_batch, generate_one, parse_source, target_seed  # noqa: E402

ENV_ID = "DemoGen/PickCube-v0"
ROOT = Path(__file__).resolve().parents[1]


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


FRESH = """
import json, sys, time
t0 = time.perf_counter()
from demogen_gym.data.dataset import load_dataset
from demogen_gym.generation import config_for_dataset, generate, random_targets, workspace_from_dataset
t1 = time.perf_counter()
ds = load_dataset(sys.argv[1])
targets = random_targets(workspace_from_dataset(ds, "generation"), int(sys.argv[2]), seed=0)
config = config_for_dataset(ds, **json.loads(sys.argv[3]))
a = time.perf_counter(); first = generate(ds, targets, config); b = time.perf_counter()
generate(ds, targets, config); c = time.perf_counter()
from demogen_gym.generation.segment_transform import kernel_backend
print(json.dumps({"imports": t1 - t0, "first": b - a, "warm": c - b, "pairs": sum(d.length for d in first),
                  "kernel": kernel_backend()}))
"""
"""A fresh process: its imports, its first ``generate()`` (the kernel's load, the response kernels) and a warm one."""

CLI_COMMIT_SECONDS = inspect.signature(run_generation).parameters["commit_seconds"].default
"""generate.py's commit interval (its writer also commits at 64 MB pending, BufferedCommits' default)."""

TIMINGS = {"default": {}, "paper": {"settle_steps": 0, "skill_lead": 0, "tracking_lag": 0}}
"""The generation's timing: this project's defaults (settle frames, skill lead, the fitted lag) and the paper's."""


def end_to_end(num_points: int, n: int, repeats: int, tmp: Path, timing: str) -> dict[str, float]:
    """Per source, per pair and per trajectory, in one run: parse, first and warm ``generate()``, synthesis alone and
    with the write (:func:`~demogen_gym.generation.save_demos`), the whole ``scripts/generate.py`` process and its
    imports, and the copy floor."""
    import json
    import subprocess

    from demogen_gym.data.dataset import BufferedCommits, DemoWriter
    from demogen_gym.generation import config_for_dataset, save_demos
    from demogen_gym.generation.dataset_io import episode_from_generated, generated_attrs, generated_info

    src_path = tmp / f"e2e_src_{num_points}.zarr"
    if not src_path.exists():
        collect(ENV_ID, 1, 0, src_path, env_kwargs={"num_points": num_points}, overwrite=True, progress=False)
    ds = load_dataset(src_path)
    source = sources_from_dataset(ds)[0]
    cfg = config_for_dataset(ds, **TIMINGS[timing])
    workspace = workspace_from_dataset(ds, "generation")
    targets = random_targets(workspace_from_dataset(ds), n, seed=0)
    parse_source(source, cfg)  # the response kernels are built once per process: the first parse pays for them
    t_parse = _median_time(lambda: parse_source(source, cfg), max(repeats, 5))
    parsed = parse_source(source, cfg)
    demos = [d.owned() for d in generate_batch([parsed], targets, cfg)]
    pairs = sum(d.length for d in demos)
    t_synth = _median_time(lambda: list(generate_batch([parsed], targets, cfg)), repeats)
    k = iter(range(1000))

    def synth_and_write() -> None:
        out = tmp / f"e2e_{num_points}_{timing}_{next(k)}.zarr"
        save_demos(generate_batch([parsed], targets, cfg), out, like=ds)

    t_write = _median_time(synth_and_write, repeats)

    def synth_and_cli_writer() -> None:  # generate.py's writer: commits by time and size from a thread
        out = tmp / f"e2e_{num_points}_{timing}_{next(k)}.zarr"
        labels = {i: ds.episode(i).first_frame_labels for i in range(ds.num_episodes)}
        with DemoWriter.create(out, generated_info(ds), attrs=generated_attrs(ds, workspace, ())) as writer:
            with BufferedCommits(writer, seconds=CLI_COMMIT_SECONDS) as commits:
                for i, demo in enumerate(generate_batch([parsed], targets, cfg)):
                    commits.add(episode_from_generated(demo, labels[demo.source_index], seed=i))

    t_cli_writer = _median_time(synth_and_cli_writer, repeats)
    outputs = [np.concatenate([d.point_clouds.reshape(d.length, -1), d.agent_pos, d.actions], 1) for d in demos]
    t_copy = _median_time(lambda: [o.copy() for o in outputs], repeats)
    fresh, cold = [], []
    for r in range(repeats + 1):  # the first in a cache folder of its own: the C kernel is compiled there
        env = {**os.environ, "XDG_CACHE_HOME": str(tmp / f"cold_cache_{num_points}_{timing}")} if r == 0 else None
        proc = subprocess.run(
            [sys.executable, "-c", FRESH, str(src_path), str(n), json.dumps(TIMINGS[timing])],
            capture_output=True,
            text=True,
            check=True,
            env=env,
        )
        (cold if r == 0 else fresh).append(json.loads(proc.stdout.strip().splitlines()[-1]))
    config_file = tmp / f"e2e_{timing}.json"
    config_file.write_text(json.dumps(TIMINGS[timing]))
    cli = []
    for r in range(repeats):
        out = tmp / f"e2e_cli_{num_points}_{timing}_{r}.zarr"
        cmd = [sys.executable, "scripts/generate.py", "--source", str(src_path), "--n", str(n), "--out", str(out)]
        t0 = time.perf_counter()
        subprocess.run([*cmd, "--config", str(config_file)], capture_output=True, check=True, cwd=ROOT)
        cli.append(time.perf_counter() - t0)
    return {
        "T": pairs / n,
        "pairs": pairs,
        "parse": t_parse,
        "first": float(np.median([f["first"] for f in fresh])),
        "first_cold": cold[0]["first"],
        "kernel": fresh[0]["kernel"],
        "cli_writer": t_cli_writer,
        "warm": float(np.median([f["warm"] for f in fresh])),
        "imports": float(np.median([f["imports"] for f in fresh])),
        "synth": t_synth,
        "write": t_write,
        "cli": float(np.median(cli)),
        "copy": t_copy,
    }


def end_to_end_section(n: int, repeats: int, tmp: Path) -> None:
    """The section "Generation end to end" (issue 34) of its page."""
    load = os.getloadavg()
    rows, runs = [], []
    for points in (512, 1024):
        for timing in TIMINGS:
            r = end_to_end(points, n, repeats, tmp, timing)
            runs.append(r)
            per = lambda t, r=r: f"{1e6 * t / r['pairs']:.1f} / {1e3 * t / n:.2f}"  # noqa: E731
            rows.append(
                f"| {points} | {timing} | {r['T']:.0f} | {1e3 * r['parse']:.1f} | {per(r['first'])} | {per(r['warm'])} "
                f"| {r['first'] / r['warm']:.2f}x | {r['first_cold'] / r['warm']:.1f}x | {per(r['synth'])} "
                f"| {per(r['write'])} | {r['write'] / r['synth']:.2f}x | {r['cli_writer'] / r['write']:.2f}x "
                f"| {per(r['cli'])} | {r['imports']:.2f} | {per(r['copy'])} | {r['warm'] / r['copy']:.0f}x |"
            )
            print(rows[-1], flush=True)
    load_after = os.getloadavg()
    official = os.environ.get("DEMOGEN_OFFICIAL")
    body = [
        f"{ENV_ID}, one source demo, {n} random targets, medians of {repeats} runs in one run of this script; each "
        "figure is µs per obs-action pair / ms per trajectory (T: frames per generated demo; the default timing adds "
        "settle frames before each skill). Parse: `parse_source` warm (the candidate responses are built once per "
        "process). First / warm: the first and the second `generate()` of a fresh process (the kernel's load and the "
        f"response kernels in the first; imports not counted, shown apart; kernel build: {runs[0]['kernel']}); cold "
        "cache: the same in a process with an empty cache folder (the C kernel is compiled there, once per machine). "
        "Synthesis: `generate_batch` in memory; + write: the same through `save_demos` (zarr, staged commits, "
        "checksums: one commit); CLI writer: the same through generate.py's writer (`BufferedCommits`: commits by "
        "time and size from a thread), as a ratio to one commit. CLI: the whole "
        "`scripts/generate.py` process, start-up included. Floor: one copy of the output arrays. "
        f"Load average (1 min) {load[0]:.1f} at the start, {load_after[0]:.1f} at the end: compare within a row. "
        + (
            f"The official generator at {official} was not timed (not wired in this run)."
            if official
            else "The official DemoGen generator was not timed (DEMOGEN_OFFICIAL names no checkout here)."
        ),
        "",
        "| points | timing | T | parse (ms/source) | first generate() | warm generate() | first / warm "
        "| cold cache / warm | synthesis | synthesis + write | write / synthesis | CLI writer / one commit "
        "| CLI process | imports (s) | copy floor | warm / floor |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    # Against issue 34's goals: parse <= 20 ms, first generate() <= 1.5x a warm one, the write <= 3x the synthesis.
    summary = (
        f"parse {spread((1e3 * r['parse'] for r in runs), '{:.1f}')} ms per source, first / warm generate() "
        f"{spread((r['first'] / r['warm'] for r in runs), '{:.2f}')}x (goal ≤ 1.5), synthesis + write "
        f"{spread((r['write'] / r['synth'] for r in runs), '{:.1f}')}x the synthesis (goal ≤ 3), the CLI's writer "
        f"{spread((r['cli_writer'] / r['write'] for r in runs), '{:.2f}')}x one commit (goal ≤ 1), imports "
        f"{spread((r['imports'] for r in runs), '{:.1f}')} s ({n} targets, 512 and 1024 points)"
    )
    write_section(
        "Generation end to end",
        "python benchmarks/synthesis_speed.py --end-to-end",
        "\n".join(body),
        page="synthesis_speed",
        summary=summary,
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--rollouts", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--end-to-end", action="store_true", help="only the section 'Generation end to end' (issue 34), N=--n"
    )
    args = parser.parse_args()
    if args.end_to_end:
        with tempfile.TemporaryDirectory() as tmp:
            end_to_end_section(args.n, args.repeats, Path(tmp))
        return
    load = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for points in (512, 1024):
            r = measure(points, args.n, args.rollouts, args.repeats, Path(tmp))
            last = r  # the summary's figures are those at 1024 points, where issue #13's goals are set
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
    summary = (
        f"1024 points: {1e6 * last['batch']:.1f} µs per pair batched (goal ≤ 5), {last['batch'] / last['copy']:.1f}x "
        f"the copy floor (goal ≤ 3x), the rollout {last['sim'] / last['batch']:.0f}x dearer (goal ≥ 1000x); CLI "
        f"marginal {1e6 * last['cli']:.1f} µs per pair (goal ≤ 25)"
    )
    write_section(
        "Synthesis speed",
        "python benchmarks/synthesis_speed.py",
        "\n".join(body),
        page="synthesis_speed",
        summary=summary,
    )


if __name__ == "__main__":
    main()
