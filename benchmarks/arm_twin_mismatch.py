"""How good a model of the arm the simulated-arm synthesis needs: its EE error under a mismatched twin.

In simulation the simulated arm (:mod:`demogen_gym.robots.arm_simulation`) is the simulator's own
arm, an exact model. A real robot's twin is not: its damping, the stiffness of its
controller and its links' masses are known to some tolerance. Here the twin is the task
env's arm with one physical parameter scaled (the real arm is the unchanged env): per task,
one source (expert, seed 0), N random generation-range targets (seed 0), each generated demo
synthesised with the mismatched twin and executed open-loop in the real env with its objects;
the distance (mm) between the synthetic proprio's EE position and the measured one over every
frame, and the angle (deg) between the orientations. The default synthesis (the tracking
response fitted to the source) and the exact twin are the two ends.

Parameters (:data:`~demogen_gym.robots.arm_simulation.TWIN_PARAMETERS`; MetaWorld's Sawyer is driven
by a mocap weld): the weld's time constant (``eq_solref[0]``, how stiffly the hand follows its
target), the joints' damping, the bodies' masses. Each mismatched twin is also fitted to the
one source (:func:`~demogen_gym.robots.arm_simulation.fit_twin`: its weld time constant and damping,
from its own starting values) and measured again: what a real arm's twin set from its demo gives.

Usage: python benchmarks/arm_twin_mismatch.py [--env ID ...] [--n 10]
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
from benchmarks._results import spread, write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import load_dataset  # noqa: E402
from demogen_gym.experts.collect import collect  # noqa: E402
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset  # noqa: E402
from demogen_gym.generation.pipeline import GenerationConfig, generate_one, parse_source  # noqa: E402
from demogen_gym.generation.target_configurations import random_targets  # noqa: E402
from demogen_gym.geometry.pose import quat_angle  # noqa: E402
from demogen_gym.robots.arm_simulation import SimulatedArm, executed_poses, fit_twin  # noqa: E402

SECTION = "Simulated arm: a mismatched twin"
MISMATCHES: tuple[tuple[tuple[str, float], ...], ...] = (
    (("weld_time_constant", 0.5),),
    (("weld_time_constant", 2.0),),
    (("joint_damping", 0.5),),
    (("joint_damping", 2.0),),
    (("body_masses", 1.25),),
    (("weld_time_constant", 2.0), ("joint_damping", 0.5)),
)
"""The twins measured: each parameter of :data:`~demogen_gym.robots.arm_simulation.TWIN_PARAMETERS` off by a factor."""


def _name(scales: tuple[tuple[str, float], ...]) -> str:
    return ", ".join(f"{name.replace('_', ' ')} x{factor:.3g}" for name, factor in scales)


def measure(env_id: str, n: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Per model: its name, per-frame position errors (m) and orientation errors (rad)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "src.zarr"
        collect(env_id, 1, 0, src, progress=False)
        ds = load_dataset(src)
    source = sources_from_dataset(ds)[0]
    cfg = GenerationConfig(
        parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]),
        parse_metric=str(ds.attrs.get(keys.ATTR_PARSE_METRIC, "centre")),
    )
    arms: dict[str, SimulatedArm | None] = {"default synthesis (tracking response)": None}
    arms["exact twin"] = SimulatedArm(env_id)
    for scales in MISMATCHES:
        off = SimulatedArm(env_id, scales=scales)
        arms[f"twin: {_name(scales)}"] = off
        fitted, _ = fit_twin(off, source)
        arms[f"twin: {_name(scales)}; fitted to the source: {_name(fitted.scales)}"] = fitted
    models = {name: parse_source(source, dataclasses.replace(cfg, arm=arm)) for name, arm in arms.items()}
    lead = models["exact twin"].analysis.lag
    env = gym.make(env_id, workspace="generation", terminate_on_success=False).unwrapped
    env.render_observations = False
    errors: dict[str, list[np.ndarray]] = {name: [] for name in models}
    turns: dict[str, list[np.ndarray]] = {name: [] for name in models}
    try:
        for i, target in enumerate(random_targets(workspace_from_dataset(ds), n, seed=0)):
            demos = {
                name: generate_one(p, target, dataclasses.replace(cfg, skill_lead=lead)) for name, p in models.items()
            }
            actions = next(iter(demos.values())).actions
            assert all(np.array_equal(d.actions, actions) for d in demos.values())
            measured = executed_poses(env, actions, i, dict(zip(ds.info.object_names, target.tolist(), strict=True)))
            for name, d in demos.items():
                errors[name].append(np.linalg.norm(d.agent_pos[:, :3] - measured[:, :3], axis=1))
                turns[name].append(quat_angle(d.agent_pos[:, 3:7], measured[:, 3:7]))
    finally:
        env.close()
        for arm in arms.values():
            if arm is not None:
                arm.close()
    return [(name, np.concatenate(errors[name]), np.concatenate(turns[name])) for name in models]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="*", default=["DemoGen/PickCube-v0", "DemoGen/StackCube-v0"])
    parser.add_argument("--n", type=int, default=10, help="targets per task")
    args = parser.parse_args()
    if args.n <= 0:
        parser.error(f"--n must be positive, got {args.n}")
    rows, means = [], {}
    for env_id in args.env:
        for name, e, t in measure(env_id, args.n):
            means.setdefault(env_id, {})[name] = 1e3 * e.mean()
            rows.append(
                f"| {env_id} | {name} | {1e3 * e.mean():.1f} | {1e3 * np.median(e):.1f} | "
                f"{1e3 * np.percentile(e, 90):.1f} | {np.degrees(t.mean()):.2f} / "
                f"{np.degrees(np.percentile(t, 90)):.2f} |"
            )
            print(rows[-1], flush=True)
    body = "\n".join(
        [
            f"One source per task (expert, seed 0), {args.n} random generation-range targets (seed 0); each demo's "
            "synthetic EE against the real env's open-loop execution of it: position error (mm, every frame) and "
            "orientation error (deg, mean / p90). The twin is the env's arm with one parameter scaled "
            "and, on the next row, the same twin with its weld time constant and damping fitted to the one source "
            "(`fit_twin`, Nelder-Mead on the source's own EE; the factors it found are in the row's name); the "
            "source's residual is added back as in the exact twin.",
            "",
            "| env | arm model | mean | median | p90 | orientation (deg) |",
            "|---|---|---|---|---|---|",
            *rows,
        ]
    )
    command = "python benchmarks/arm_twin_mismatch.py --env " + " ".join(args.env) + f" --n {args.n}"
    parts = []
    for env_id, m in means.items():
        off = [v for k, v in m.items() if k.startswith("twin:") and "fitted" not in k]
        fitted = [v for k, v in m.items() if "fitted to the source" in k]
        parts.append(
            f"{env_id.split('/')[1].split('-')[0]}: mismatched twins {spread(off, '{:.1f}')} mm, fitted to the source "
            f"{spread(fitted, '{:.1f}')} mm (exact twin {m['exact twin']:.1f}, default synthesis "
            f"{m['default synthesis (tracking response)']:.1f})"
        )
    summary = "mean EE error of the synthesis: " + "; ".join(parts)
    write_section(SECTION, command, body, page="arm_twin_mismatch", summary=summary)


if __name__ == "__main__":
    main()
