"""How far the synthetic EE is from the real one, for each arm model of observation synthesis.

Per task: collect one source demo (expert, seed 0), adapt it to N random generation-range
targets (seed 0), replay each plan open-loop in the simulator and compare the synthetic
proprio's EE position with the measured one at every frame, for three models of the arm:
the paper's formula (an arm exactly at its targets, ``tracking_lag=0``), the constant lag
(a pure delay of the fitted response's mean delay) and the fitted tracking response (the
default); and the EE orientation against the measured one for the source's replayed
orientation (every model above) and the response orientation (``ee_orientation="response"``);
and the identified arm (:mod:`demogen_gym.generation.arm_identification`), fitted to 10
calibration executions at configurations of another seed, for both; and the simulated arm
(:mod:`demogen_gym.robots.arm_simulation`: the env's own arm executing the targets without the scene,
the source's residual added back).
Only the proprio differs between the models; actions and replays are shared.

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
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import load_dataset  # noqa: E402
from demogen_gym.experts.collect import collect  # noqa: E402
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset  # noqa: E402
from demogen_gym.generation.observation_synthesis import SourceAnalysis, lagged_targets  # noqa: E402
from demogen_gym.generation.pipeline import GenerationConfig, generate_one, parse_source  # noqa: E402
from demogen_gym.generation.source import SourceDemo  # noqa: E402
from demogen_gym.generation.target_configurations import random_targets  # noqa: E402
from demogen_gym.geometry.pose import quat_angle  # noqa: E402
from demogen_gym.robots.arm_calibration import calibrate_arm  # noqa: E402
from demogen_gym.robots.arm_simulation import SimulatedArm, executed_poses  # noqa: E402

SECTION = "Synthetic EE against the real one"


CALIBRATION_RUNS = 10
"""Open-loop executions the identified arm is fitted on (configurations of its own seed)."""
IDENTIFIED = f"identified arm ({CALIBRATION_RUNS} calibration runs)"
SIMULATED = "simulated arm (the env's arm without the scene)"
ORACLE_TAPS = 20
"""Targets of the oracle's linear model (the response's delay and poles fit well within)."""


def _lagged(targets: np.ndarray, taps: int = ORACLE_TAPS) -> np.ndarray:
    """``(T, 3 * taps + 1)``: the last ``taps`` targets (held at the first) and a constant."""
    return np.concatenate([*lagged_targets(targets, taps), np.ones((len(targets), 1))], axis=1)


def oracle_errors(targets: list[np.ndarray], real: list[np.ndarray]) -> np.ndarray:
    """Per-frame errors of the linear oracle, two-fold over the replays (see the module docstring)."""
    halves = [range(0, len(targets) // 2), range(len(targets) // 2, len(targets))]
    errors = []
    for fit, test in (halves, halves[::-1]):
        X = np.concatenate([_lagged(targets[i]) for i in fit])
        Y = np.concatenate([real[i] for i in fit])
        W = np.linalg.lstsq(X, Y, rcond=None)[0]
        errors += [np.linalg.norm(_lagged(targets[i]) @ W - real[i], axis=1) for i in test]
    return np.concatenate(errors)


def source_residual(source: SourceDemo, analysis: SourceAnalysis) -> float:
    """Mean distance (m) of the source's observed EE from the model's response, mean offset removed."""
    residual = source.agent_pos[:, :3] - analysis.source_response
    return float(np.linalg.norm(residual - residual.mean(axis=0), axis=1).mean())


def measure(env_id: str, n: int) -> tuple[dict[str, np.ndarray], dict[str, float], dict[str, np.ndarray]]:
    """Per-frame position errors (m) and orientation errors (rad) of each model, and their source residuals."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "src.zarr"
        collect(env_id, 1, 0, src, progress=False)
        ds = load_dataset(src)
        # Its own calibration configurations (seed CALIBRATION_SEED), none of the targets measured below.
        arm = calibrate_arm(src, CALIBRATION_RUNS)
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
        "tracking response, response orientation": parse_source(
            source, dataclasses.replace(cfg, ee_orientation="response")
        ),
        IDENTIFIED: parse_source(source, dataclasses.replace(cfg, arm=arm)),
        SIMULATED: parse_source(source, dataclasses.replace(cfg, arm=SimulatedArm(env_id, dict(ds.info.env_kwargs)))),
    }
    env = gym.make(env_id, workspace="generation", terminate_on_success=False).unwrapped
    errors: dict[str, list[np.ndarray]] = {name: [] for name in models}
    turns: dict[str, list[np.ndarray]] = {name: [] for name in models}
    targets, reals = [], []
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
            measured = executed_poses(env, actions, i, dict(zip(ds.info.object_names, target.tolist(), strict=True)))
            real, real_quat = measured[:, :3], measured[:, 3:7]
            targets.append(np.asarray(actions[:, :3], float))
            reals.append(real)
            for name, d in demos.items():
                errors[name].append(np.linalg.norm(d.agent_pos[:, :3] - real, axis=1))
                turns[name].append(quat_angle(d.agent_pos[:, 3:7], real_quat))
    finally:
        env.close()
    result = {name: np.concatenate(e) for name, e in errors.items()}
    fits = {name: source_residual(source, p.analysis) for name, p in models.items()}
    # The identified arm's own prediction of the source (no mean offset to remove: it has its constant).
    a = np.asarray(source.actions, float)
    predicted, _ = arm.predict(a[:, :3], a[:, 3:7], (a[:, 7] > 0).astype(float))
    fits[IDENTIFIED] = float(np.linalg.norm(source.agent_pos[:, :3] - predicted, axis=1).mean())
    simulated = models[SIMULATED].analysis.arm
    predicted, _ = simulated.predict(a[:, :3], a[:, 3:7], (a[:, 7] > 0).astype(float))
    fits[SIMULATED] = float(np.linalg.norm(source.agent_pos[:, :3] - predicted, axis=1).mean())
    simulated.close()
    if n >= 2:
        result[f"oracle: linear in {ORACLE_TAPS} targets, fitted on replays"] = oracle_errors(targets, reals)
    return result, fits, {name: np.concatenate(t) for name, t in turns.items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", nargs="*", default=["DemoGen/PickCube-v0", "DemoGen/StackCube-v0"])
    parser.add_argument("--n", type=int, default=10, help="targets per task")
    args = parser.parse_args()
    if args.n <= 0:
        parser.error(f"--n must be positive, got {args.n}")
    rows, means = [], {}
    for env_id in args.env:
        errors, fits, turns = measure(env_id, args.n)
        means[env_id] = {name: 1e3 * e.mean() for name, e in errors.items()}
        for name, e in errors.items():
            fit = f"{1e3 * fits[name]:.1f}" if name in fits else "—"
            turn = (
                f"{np.degrees(turns[name].mean()):.2f} / {np.degrees(np.percentile(turns[name], 90)):.2f}"
                if name in turns
                else "—"
            )
            rows.append(
                f"| {env_id} | {name} | {1e3 * e.mean():.1f} | {1e3 * np.median(e):.1f} | "
                f"{1e3 * np.percentile(e, 90):.1f} | {turn} | {fit} |"
            )
            print(rows[-1], flush=True)
    body = "\n".join(
        [
            f"One source per task (expert, seed 0), {args.n} random generation-range targets (seed 0), each plan "
            "replayed open-loop; distance (mm) between the synthetic proprio's EE position and the measured one "
            "over every frame, for the three arm models of observation synthesis (same actions, one replay), and "
            "the angle (deg, mean / p90) between the synthetic EE orientation and the measured one: the source's "
            "orientation turned by the change (the first three rows, the paper's) or the response orientation "
            "(`ee_orientation=\"response\"`: the targets' orientation with the source's mean offset); the "
            f"identified-arm row: both from the arm model fitted to {CALIBRATION_RUNS} open-loop calibration "
            "executions of the source at configurations of another seed (`scripts/identify_arm.py`); the "
            "simulated-arm row: both from the env's own arm executing the targets with the objects out of "
            "contact, the source's residual added back (`arm_simulation = true`). "
            "Source residual (mm): the model's response to the source's own targets against the source's "
            "observed EE, mean offset removed (the identified and simulated arms: their prediction of the source, "
            "before the residual is added back). The oracle "
            "row: each EE coordinate least-squares linear in the "
            f"last {ORACLE_TAPS} targets (all three coordinates), fitted on half of these replays and measured "
            "on the other half, both ways round (the script's docstring).",
            "",
            "| env | arm model | mean | median | p90 | orientation (deg) | source residual |",
            "|---|---|---|---|---|---|---|",
            *rows,
        ]
    )
    command = "python benchmarks/tracking_models.py --env " + " ".join(args.env) + f" --n {args.n}"
    summary = "mean synthetic-EE error, the paper's lag 0 / the tracking response (default) / the simulated arm: " + (
        "; ".join(
            f"{env_id.split('/')[1].split('-')[0]} {m['paper (lag 0)']:.1f} / {m['tracking response']:.1f} / "
            f"{m[SIMULATED]:.1f} mm"
            for env_id, m in means.items()
        )
    )
    write_section(SECTION, command, body, page="tracking_models", summary=summary)


if __name__ == "__main__":
    main()
