"""How a trained policy reacts to the gap between synthetic and real observations.

A policy trained on generated demos is deployed on real (here: simulated) observations.
This replays generated demos open-loop in the simulator, records what the env observes on
the way (re-rendered point clouds, measured proprio) and asks each checkpoint for its action
at every ``--every``-th frame from six inputs:

* ``synthetic``: the demo's own observations (what it was trained on);
* ``real cloud``: re-rendered cloud, synthetic proprio;
* ``real position``: synthetic cloud and proprio, but the measured EE position;
* ``real quaternion``: synthetic cloud and proprio, but the measured EE quaternion;
* ``real proprio``: synthetic cloud, measured proprio (position, quaternion, gripper);
* ``real``: re-rendered cloud and measured proprio (what the policy meets at evaluation).

It prints the error of the first executed action's position against the demo's action
(median and p90, mm), and the gap itself: measured minus synthetic EE position (mm) and
orientation (degrees). A policy whose error jumps between two columns while the gap is
small is reading that input too closely. The mean signed errors say whether an input shifts
the actions one way (a bias, which a closed loop accumulates). The section "Policy input gap:
<task>" of this study's README.md gets the tables.

Usage (the README's StackCube run: the quick table's StackCube DemoGen cell, seed 0, against the same
training with the quaternion min-max normalised):
    python scripts/train.py --dataset runs/sim_table/StackCube/data/generated_ok.zarr --config cpu \\
        --seed 0 --obs-action-pairs 30000 --set lr=0.001 --set lr_warmup_steps=50 \\
        --set agent_pos_quat_norm=range --out runs/obs_gap/range
    python studies/obs_gap/obs_gap.py --dataset runs/sim_table/StackCube/data/generated_ok.zarr \\
        --ckpt range=runs/obs_gap/range/ckpt.pt --ckpt unit=runs/sim_table/StackCube/demogen/seed0/ckpt.pt
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

README = Path(__file__).resolve().with_name("README.md")
if not __package__:  # run as a file (python studies/X/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(README.parents[2]))
import demogen_gym  # noqa: E402,F401  (registers the ids)
from benchmarks._results import write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import load_dataset  # noqa: E402
from demogen_gym.exceptions import DemoGenError  # noqa: E402
from demogen_gym.geometry.pose import POS, QUAT  # noqa: E402
from demogen_gym.learning.training import load_checkpoint  # noqa: E402

SECTION = "Policy input gap"


def section_name(env_id: str) -> str:
    """One README section per task: ``Policy input gap: PickCube``."""
    return f"{SECTION}: {env_id.split('/')[-1].split('-')[0]}"


INPUTS = ("synthetic", "real cloud", "real position", "real quaternion", "real proprio", "real")


def replay(env: gym.Env, episode, object_names, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Re-rendered clouds and measured proprio along the demo's actions (first ``frames`` frames)."""
    poses = {n: np.asarray(episode.initial_object_poses[k]) for k, n in enumerate(object_names)}
    obs, _ = env.reset(seed=0, options={keys.OPT_OBJECT_POSES: poses})
    clouds, proprio = [obs[keys.POINT_CLOUD]], [obs[keys.AGENT_POS]]
    for action in episode.action[: frames - 1]:
        obs, *_ = env.step(action)
        clouds.append(obs[keys.POINT_CLOUD])
        proprio.append(obs[keys.AGENT_POS])
    return np.asarray(clouds), np.asarray(proprio)


def inputs(episode, clouds: np.ndarray, proprio: np.ndarray, t: int, to: int) -> dict[str, tuple]:
    """The (cloud, proprio) histories of :data:`INPUTS` ending at frame ``t``."""
    rows = np.clip(np.arange(t - to + 1, t + 1), 0, None)  # padded with frame 0, as at reset
    syn_pc, syn_ap = episode.point_cloud[rows], episode.agent_pos[rows]
    real_pos, real_quat = syn_ap.copy(), syn_ap.copy()
    real_pos[:, POS] = proprio[rows][:, POS]
    real_quat[:, QUAT] = proprio[rows][:, QUAT]
    return {
        "synthetic": (syn_pc, syn_ap),
        "real cloud": (clouds[rows], syn_ap),
        "real position": (syn_pc, real_pos),
        "real quaternion": (syn_pc, real_quat),
        "real proprio": (syn_pc, proprio[rows]),
        "real": (clouds[rows], proprio[rows]),
    }


def measure(ckpts: dict[str, str], dataset: str, demos: int, every: int, frames: int) -> dict:
    ds = load_dataset(dataset)
    policies = {name: load_checkpoint(path, device="cpu", env_id=ds.info.env_id) for name, path in ckpts.items()}
    # Replay every frame: a demo that succeeds early must not end the episode under it.
    env = gym.make(ds.info.env_id, **{**ds.info.env_kwargs, "workspace": "generation", "terminate_on_success": False})
    errors = {name: {k: [] for k in INPUTS} for name in ckpts}
    signed = {name: {k: [] for k in INPUTS} for name in ckpts}  # executed minus demo action position (mm, xyz)
    gap_mm, gap_deg, gap_xyz = [], [], []
    try:
        for i in np.linspace(0, ds.num_episodes - 1, demos).round().astype(int):
            episode = ds.episode(int(i))
            n = min(frames, len(episode.action))
            clouds, proprio = replay(env, episode, ds.info.object_names, n)
            gap_mm.extend(np.linalg.norm(proprio[:, POS] - episode.agent_pos[:n, POS], axis=1) * 1000)
            gap_xyz.extend((proprio[:, POS] - episode.agent_pos[:n, POS]) * 1000)
            dots = np.abs(np.sum(proprio[:, QUAT] * episode.agent_pos[:n, QUAT], axis=1))
            gap_deg.extend(np.degrees(2 * np.arccos(np.clip(dots, 0.0, 1.0))))
            for name, ckpt in policies.items():
                cfg = ckpt.config
                for t in range(1, n, every):
                    for key, (pc, ap) in inputs(episode, clouds, proprio, t, cfg.n_obs_steps).items():
                        obs = {
                            keys.POINT_CLOUD: torch.from_numpy(np.asarray(pc, np.float32))[None],
                            keys.AGENT_POS: torch.from_numpy(np.asarray(ap, np.float32))[None],
                        }
                        g = torch.Generator().manual_seed(0)  # the same noise for every input
                        chunk = ckpt.policy.predict_action(obs, generator=g)["action_pred"][0].numpy()
                        executed = chunk[cfg.n_obs_steps - 1]
                        delta = (executed[POS] - episode.action[t, POS]) * 1000
                        errors[name][key].append(float(np.linalg.norm(delta)))
                        signed[name][key].append(delta)
    finally:
        env.close()
    return {
        "errors": errors,
        "signed": signed,
        "gap_mm": np.asarray(gap_mm),
        "gap_deg": np.asarray(gap_deg),
        "gap_xyz": np.asarray(gap_xyz).reshape(-1, 3),
        "env_id": ds.info.env_id,
    }


def _input_table(rows: dict[str, dict[str, list]], cell: Callable[[list], str]) -> list[str]:
    """A table of one row per checkpoint (its label) and one column per input of :data:`INPUTS`."""
    return [
        "| checkpoint | " + " | ".join(INPUTS) + " |",
        "|---|" + "---|" * len(INPUTS),
        *(f"| {label} | " + " | ".join(cell(values[k]) for k in INPUTS) + " |" for label, values in rows.items()),
    ]


def report(result: dict, ckpts: dict[str, str], dataset: str, demos: int, every: int, frames: int) -> str:
    pct = lambda x: f"{np.median(x):.1f} / {np.percentile(x, 90):.1f}"  # noqa: E731
    lines = [
        f"Task `{result['env_id']}`, generated dataset `{dataset}`: {demos} demos replayed open-loop, queried every "
        f"{every} frames over the first {frames}. Error of the policy's first executed action position against "
        "the demo's action, **median / p90 in mm**, for each input (see the script's docstring):",
        "",
        *_input_table({f"{name} (`{ckpts[name]}`)": errs for name, errs in result["errors"].items()}, pct),
    ]
    if result.get("signed"):
        # The mean of the signed errors: an input that shifts every action the same way biases the policy.
        vec = lambda v: " / ".join(f"{x:+.1f}" for x in np.mean(np.reshape(v, (-1, 3)), axis=0))  # noqa: E731
        lines += [
            "",
            "Mean signed error of the same actions, x / y / z (mm): a bias, where the errors point one way.",
            "",
            *_input_table(result["signed"], vec),
        ]
    lines += [
        "",
        "Each checkpoint: `python scripts/train.py` as in this script's docstring (the `unit` one is the "
        "quick table's cell).",
        "",
        f"The gap itself, measured minus synthetic over the same frames: EE position {pct(result['gap_mm'])} mm, "
        f"EE orientation {pct(result['gap_deg'])} degrees (median / p90)"
        + (
            f"; its mean, x / y / z: {' / '.join(f'{x:+.1f}' for x in result['gap_xyz'].mean(axis=0))} mm."
            if len(result.get("gap_xyz", ()))
            else "."
        ),
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", required=True, help="a generated dataset (zarr) the checkpoints were trained on")
    parser.add_argument("--ckpt", action="append", required=True, metavar="NAME=PATH", help="checkpoint(s) to compare")
    parser.add_argument("--demos", type=int, default=5, help="demos replayed, spread over the dataset")
    parser.add_argument("--every", type=int, default=3, help="query the policies every this many frames")
    parser.add_argument("--frames", type=int, default=60, help="frames per demo")
    parser.add_argument("--no-write", action="store_true", help="print only; leave README.md alone")
    args = parser.parse_args(argv)
    ckpts = {}
    for spec in args.ckpt:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            parser.error(f"--ckpt expects NAME=PATH, got {spec!r}")
        ckpts[name] = path
    t0 = time.perf_counter()
    try:
        result = measure(ckpts, args.dataset, args.demos, args.every, args.frames)
    except DemoGenError as err:  # an unreadable dataset or checkpoint, or one of another task
        parser.exit(2, f"obs_gap.py: error: {err}\n")
    body = report(result, ckpts, args.dataset, args.demos, args.every, args.frames)
    body += f"\n\nRun time {time.perf_counter() - t0:.0f} s."
    print(body)
    if not args.no_write:
        command = "python studies/obs_gap/obs_gap.py " + " ".join(
            [f"--dataset {args.dataset}"]
            + [f"--ckpt {k}={v}" for k, v in ckpts.items()]
            + [f"--demos {args.demos} --every {args.every} --frames {args.frames}"]
        )
        write_section(section_name(result["env_id"]), command, body, README)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
