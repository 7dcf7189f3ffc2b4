"""How far the synthetic EE is from the real one, for each arm model of observation synthesis.

Per task: collect one source demo (expert, seed 0), adapt it to N random generation-range
targets (seed 0), replay each plan open-loop in the simulator and compare the synthetic
proprio's EE position with the measured one at every frame, for three models of the arm:
the paper's formula (an arm exactly at its targets, ``tracking_lag=0``), the constant lag
(a pure delay of the fitted response's mean delay) and the fitted tracking response (the
default). Only the proprio differs between the three; actions and replays are shared.

Usage: python benchmarks/tracking_models.py [--env ID ...] [--n 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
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
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset  # noqa: E402
from demogen_gym.generation.pipeline import GenerationConfig, generate_one, parse_source  # noqa: E402
from demogen_gym.generation.target_configurations import random_targets  # noqa: E402

SECTION = "Synthetic EE against the real one"


def measure(env_id: str, n: int) -> dict[str, np.ndarray]:
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "src.zarr"
        collect(env_id, 1, 0, src, progress=False)
        ds = load_dataset(src)
    source = sources_from_dataset(ds)[0]
    cfg = GenerationConfig(
        parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]),
        parse_metric=str(ds.attrs.get(keys.ATTR_PARSE_METRIC, "centre")),
    )
    response = parse_source(source, cfg)
    models = {
        "paper (lag 0)": parse_source(source, dataclasses.replace(cfg, tracking_lag=0)),
        f"constant lag ({response.analysis.lag})": parse_source(
            source, dataclasses.replace(cfg, tracking_lag=response.analysis.lag)
        ),
        "tracking response": response,
    }
    env = gym.make(env_id, workspace="generation", terminate_on_success=False).unwrapped
    errors: dict[str, list[np.ndarray]] = {name: [] for name in models}
    try:
        for i, target in enumerate(random_targets(workspace_from_dataset(ds), n, seed=0)):
            # The timing config is the same for all three (lead-in = the response's delay), so
            # their actions are identical and one replay serves them all.
            demos = {
                name: generate_one(p, target, dataclasses.replace(cfg, skill_lead=response.analysis.lag))
                for name, p in models.items()
            }
            actions = next(iter(demos.values())).actions
            assert all(np.array_equal(d.actions, actions) for d in demos.values())
            poses = dict(zip(ds.info.object_names, target.tolist(), strict=True))
            env.reset(seed=i, options={keys.OPT_OBJECT_POSES: poses})
            real = []
            for a in actions:
                real.append(env.ee_pose()[:3])
                env.step(a)
            real = np.asarray(real)
            for name, d in demos.items():
                errors[name].append(np.linalg.norm(d.agent_pos[:, :3] - real, axis=1))
    finally:
        env.close()
    return {name: np.concatenate(e) for name, e in errors.items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", nargs="*", default=["DemoGen/PickCube-v0", "DemoGen/StackCube-v0"])
    parser.add_argument("--n", type=int, default=10, help="targets per task")
    args = parser.parse_args()
    if args.n <= 0:
        parser.error(f"--n must be positive, got {args.n}")
    rows = []
    for env_id in args.env:
        for name, e in measure(env_id, args.n).items():
            rows.append(
                f"| {env_id} | {name} | {1e3 * e.mean():.1f} | {1e3 * np.median(e):.1f} | "
                f"{1e3 * np.percentile(e, 90):.1f} |"
            )
            print(rows[-1], flush=True)
    body = "\n".join(
        [
            f"One source per task (expert, seed 0), {args.n} random generation-range targets (seed 0), each plan "
            "replayed open-loop; distance (mm) between the synthetic proprio's EE position and the measured one "
            "over every frame, for the three arm models of observation synthesis (same actions, one replay).",
            "",
            "| env | arm model | mean | median | p90 |",
            "|---|---|---|---|---|",
            *rows,
        ]
    )
    command = "python benchmarks/tracking_models.py --env " + " ".join(args.env) + f" --n {args.n}"
    write_section(SECTION, command, body)


if __name__ == "__main__":
    main()
