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
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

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
from demogen_gym.generation.pipeline import (  # noqa: E402
    generate,
    generate_batch,
    generate_one,
    parse_source,
    target_seed,
)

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


OFFICIAL_ENV = "DEMOGEN_OFFICIAL"
"""Names a checkout of the official DemoGen code (TEA-Lab/DemoGen); unset, it is not timed."""
OFFICIAL_PYTHON_ENV = "DEMOGEN_OFFICIAL_PYTHON"
"""The interpreter of the official code's own environment (zarr 2, hydra; default: this one)."""
OFFICIAL_TASKS = {"mug": (16, ("pink mug", "cup rack"), (0, 5, 39, 46))}
"""Release task: demos per source in the official run, mask names in object order, parsing frames."""

OFFICIAL_DRIVER = """
import json, os, sys, time
t0 = time.perf_counter()
checkout, task, n, data_root = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
sys.path[:0] = [os.path.join(checkout, "demo_generation"), os.path.join(checkout, "diffusion_policies")]
from omegaconf import OmegaConf
from demo_generation.demogen import DemoGen
t1 = time.perf_counter()
cfg = OmegaConf.load(os.path.join(checkout, "demo_generation", "demo_generation", "config", task + ".yaml"))
cfg.data_root = data_root
cfg.generation.render_video = False
cfg.generation.n_gen_per_source = n
OmegaConf.resolve(cfg)
saved = {}
save = DemoGen.save_episodes
def timed_save(self, episodes, save_dir):
    saved["pairs"] = int(sum(len(e["action"]) for e in episodes))
    saved["trajectories"] = len(episodes)
    a = time.perf_counter(); save(self, episodes, save_dir); saved["save"] = time.perf_counter() - a
DemoGen.save_episodes = timed_save
a = time.perf_counter(); generator = DemoGen(cfg); b = time.perf_counter()
generator.generate_demo(); c = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "load": b - a, "generate_and_save": c - b, **saved}))
"""
"""The official generator, timed in its own process: its ``generate_demo()`` with the save apart (zarr and hdf5, as
it ships), video rendering off, everything else as its task config says."""


def _official_commit(checkout: str) -> str:
    import subprocess

    done = subprocess.run(["git", "-C", checkout, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or "unknown"


def official_comparison(repeats: int, tmp: Path) -> list[dict[str, Any]]:
    """The official generator and this one on the same release source, at the same trajectory count, in one run.

    Ours: the release's source imported (:func:`~demogen_gym.interop.demogen_import.import_demogen`, its parsing
    frames as manual segments), the paper's timing; warm ``generate()`` with its parse, ``save_demos`` of what
    ``generate()`` returns, and the whole ``scripts/generate.py`` process, against the official ``generate_demo()``
    without / with its save and its whole process.
    """
    import json
    import subprocess

    from demogen_gym.generation import config_for_dataset, save_demos
    from demogen_gym.interop.demogen_import import import_demogen

    checkout = Path(os.environ[OFFICIAL_ENV]).resolve()
    python = os.environ.get(OFFICIAL_PYTHON_ENV, sys.executable)
    data_root = tmp / "official_data"
    (data_root / "datasets").mkdir(parents=True, exist_ok=True)
    for link, target in (
        (data_root / "datasets" / "source", checkout / "data" / "datasets" / "source"),
        (data_root / "sam_mask", checkout / "data" / "sam_mask"),
    ):
        if not link.exists():
            link.symlink_to(target)
    rows = []
    for task, (per_source, objects, frames) in OFFICIAL_TASKS.items():
        official, walls = [], []
        for _ in range(repeats):
            shutil.rmtree(data_root / "datasets" / "generated", ignore_errors=True)  # it refuses to write over its own
            t0 = time.perf_counter()
            proc = subprocess.run(
                [python, "-c", OFFICIAL_DRIVER, str(checkout), task, str(per_source), str(data_root)],
                capture_output=True,
                text=True,
                check=True,
                cwd=tmp,
            )
            walls.append(time.perf_counter() - t0)
            official.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        off = {k: float(np.median([o[k] for o in official])) for k in ("generate_and_save", "save", "imports")}
        off["process"] = float(np.median(walls))
        off["generate"] = off["generate_and_save"] - off["save"]
        trajectories, off_pairs = official[0]["trajectories"], official[0]["pairs"]
        src = tmp / f"release_{task}.zarr"
        imported = import_demogen(
            checkout / "data" / "datasets" / "source" / f"{task}.zarr",
            checkout / "data" / "sam_mask" / task,
            objects,
            frames,
            src,
            overwrite=True,
        )
        fields = {**TIMINGS["paper"], "manual_segments": [list(s) for s in imported.manual_segments]}
        ds = load_dataset(src)
        targets = random_targets(workspace_from_dataset(ds, "generation"), trajectories, seed=0)
        cfg = config_for_dataset(ds, **fields)
        fresh = []
        for _ in range(repeats):
            proc = subprocess.run(
                [sys.executable, "-c", FRESH, str(src), str(trajectories), json.dumps(fields)],
                capture_output=True,
                text=True,
                check=True,
            )
            fresh.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        pairs = fresh[0]["pairs"]
        outs = iter(tmp / f"release_{task}_{i}.zarr" for i in range(repeats + 1))
        t_write = _median_time(
            lambda ds=ds, targets=targets, cfg=cfg, outs=outs: save_demos(
                generate(ds, targets, cfg), next(outs), like=ds
            ),
            repeats,
        )
        config_file = tmp / f"release_{task}.json"
        config_file.write_text(json.dumps(fields))
        cli = []
        for r in range(repeats):
            out = tmp / f"release_cli_{task}_{r}.zarr"
            cmd = [sys.executable, "scripts/generate.py", "--source", str(src), "--n", str(trajectories)]
            t0 = time.perf_counter()
            subprocess.run(
                [*cmd, "--out", str(out), "--config", str(config_file)], capture_output=True, check=True, cwd=ROOT
            )
            cli.append(time.perf_counter() - t0)
        ours = {
            "warm": float(np.median([f["warm"] for f in fresh])),
            "write": t_write,
            "process": float(np.median(cli)),
        }
        rows.append(
            {
                "task": task,
                "trajectories": trajectories,
                "official_pairs": off_pairs,
                "pairs": pairs,
                "official": off,
                "ours": ours,
                "points": tuple(ds.data[keys.DATA_POINT_CLOUD].shape[1:]),
            }
        )
    return rows


def official_lines(rows: list[dict[str, Any]]) -> tuple[list[str], str]:
    """The comparison's table (official / ours, > 1: this project faster) and its summary against issue 34's goals."""
    lines = [
        "",
        "Against the official generator (same run; official / ours, so > 1 means this project is faster; per pair / "
        "per trajectory): warm `generate()` with its parse against the official `generate_demo()` without its save; "
        "synthesis + write: `save_demos(generate(...))` against `generate_demo()` with its save (zarr and hdf5, as it "
        "ships); the whole process at the same trajectory count. Goals (issue 34): >= 20x / >= 10x, >= 10x per pair, "
        ">= 5x.",
        "",
        "| release task | trajectories | pairs official / ours | cloud | generate | synthesis + write | whole process "
        "| official generate / save / process (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    verdicts = []
    for r in rows:
        o, u = r["official"], r["ours"]

        def ratio(off: float, ours: float, r: dict[str, Any] = r) -> str:
            return f"{(off / r['official_pairs']) / (ours / r['pairs']):.1f}x / {off / ours:.1f}x"

        lines.append(
            f"| {r['task']} | {r['trajectories']} | {r['official_pairs']} / {r['pairs']} | {r['points'][0]} x "
            f"{r['points'][1]} | {ratio(o['generate'], u['warm'])} | {ratio(o['generate_and_save'], u['write'])} "
            f"| {o['process'] / u['process']:.1f}x | {o['generate']:.2f} / {o['save']:.2f} / {o['process']:.2f} |"
        )
        per_pair = (o["generate"] / r["official_pairs"]) / (u["warm"] / r["pairs"])
        verdicts.append(
            f"{r['task']}: warm generate() {per_pair:.1f}x per pair, {o['generate'] / u['warm']:.1f}x per trajectory, "
            f"synthesis + write {(o['generate_and_save'] / r['official_pairs']) / (u['write'] / r['pairs']):.1f}x, "
            f"process {o['process'] / u['process']:.1f}x the official"
        )
    return lines, "; ".join(verdicts)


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
    official = os.environ.get(OFFICIAL_ENV)
    official_rows = official_comparison(repeats, tmp) if official else []
    load_after = os.getloadavg()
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
            f"The official generator: the checkout {official} (git {_official_commit(official)}), in its own "
            "environment, below."
            if official
            else f"The official DemoGen generator was not timed ({OFFICIAL_ENV} names no checkout here)."
        ),
        "",
        "| points | timing | T | parse (ms/source) | first generate() | warm generate() | first / warm "
        "| cold cache / warm | synthesis | synthesis + write | write / synthesis | CLI writer / one commit "
        "| CLI process | imports (s) | copy floor | warm / floor |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    official_summary = ""
    if official_rows:
        more, official_summary = official_lines(official_rows)
        body.extend(more)
    # Against issue 34's goals: parse <= 20 ms, first generate() <= 1.5x a warm one, the write <= 3x the synthesis.
    summary = (
        f"parse {spread((1e3 * r['parse'] for r in runs), '{:.1f}')} ms per source, first / warm generate() "
        f"{spread((r['first'] / r['warm'] for r in runs), '{:.2f}')}x (goal ≤ 1.5), synthesis + write "
        f"{spread((r['write'] / r['synth'] for r in runs), '{:.1f}')}x the synthesis (goal ≤ 3), the CLI's writer "
        f"{spread((r['cli_writer'] / r['write'] for r in runs), '{:.2f}')}x one commit (goal ≤ 1), imports "
        f"{spread((r['imports'] for r in runs), '{:.1f}')} s ({n} targets, 512 and 1024 points)"
        + (f"; against the official generator: {official_summary}" if official_summary else "")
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
