"""DemoGen/BimanualBasket-v0: scripted-expert success over seeded episodes, on both workspaces.

Writes ``benchmarks/results/bimanual/expert.json`` and the "Bimanual expert" section of
``benchmarks/RESULTS.md``; ``--picture`` draws one expert episode (camera images and the
labelled 512-point clouds the policy sees) for the README instead.

Usage: python benchmarks/bimanual.py [--seeds 50] [--workspace evaluation generation]
       python benchmarks/bimanual.py --picture docs/images/bimanual_basket.png
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import demogen_gym  # noqa: E402,F401
from benchmarks._results import machine, write_section  # noqa: E402
from demogen_gym import keys  # noqa: E402
from demogen_gym.policies import make_expert  # noqa: E402

ENV_ID = "DemoGen/BimanualBasket-v0"
OUT = Path(__file__).parent / "results" / "bimanual" / "expert.json"


def run(workspace: str, seeds: range) -> dict:
    """Expert episodes on ``workspace``: successes, lengths, failed seeds, seconds."""
    env = gym.make(ENV_ID, workspace=workspace)
    limit = env.spec.max_episode_steps
    # The expert acts on privileged state: rendering is skipped (the wrappers are not stepped);
    # the physics, IK and actions are those of the Gym loop.
    env.unwrapped.render_observations = False
    expert = make_expert(env)
    base = env.unwrapped
    lengths, failed = [], []
    t0 = time.perf_counter()
    for seed in seeds:
        obs, info = base.reset(seed=seed)
        expert.reset()
        steps, terminated = 0, False
        while not terminated and steps < limit:
            obs, _, terminated, _, info = base.step(expert(obs))
            steps += 1
        if info[keys.IS_SUCCESS]:
            lengths.append(steps)
        else:
            failed.append(seed)
        print(f"{workspace} seed {seed}: {'ok' if info[keys.IS_SUCCESS] else 'FAILED'} in {steps} steps", flush=True)
    env.close()
    return {
        "episodes": len(seeds),
        "successes": len(lengths),
        "success_rate": len(lengths) / len(seeds),
        "median_steps": float(np.median(lengths)) if lengths else None,
        "max_steps": max(lengths) if lengths else None,
        "failed_seeds": failed,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def picture(out: Path, seed: int = 0) -> None:
    """Camera image and point cloud at four moments of one expert episode (seed ``seed``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from demogen_gym.envs.bimanual_env import BimanualBasket

    # 256 px instead of the task's 128 for a readable image; the cloud is still FPS'd to 512.
    camera = BimanualBasket.camera
    spec = {"position": camera.position, "lookat": camera.lookat, "fovy": camera.fovy, "width": 256, "height": 256}
    env = gym.make(ENV_ID, point_labels=True, render_mode="rgb_array", camera=spec)
    expert = make_expert(env)
    obs, info = env.reset(seed=seed)
    expert.reset()
    frames = [(0, env.render(), obs)]
    right = expert._arms["right"]  # which phase the right arm is in, for the captions
    moments = {
        "right arm carries the basket, left lifts the item": lambda: right._index == 4,
        "basket released at the goal": lambda: right._index == 7,
        "item dropped into the basket": lambda: bool(info[keys.IS_SUCCESS]),
    }
    captions = ["start"]
    step, terminated = 0, False
    while not terminated and step < env.spec.max_episode_steps:
        obs, _, terminated, _, info = env.step(expert(obs))
        step += 1
        for caption, now in list(moments.items()):
            if now():
                frames.append((step, env.render(), obs))
                captions.append(caption)
                del moments[caption]
    env.close()
    colours = np.array([[0.55, 0.55, 0.55], [0.35, 0.2, 0.1], [0.95, 0.7, 0.0]])
    fig = plt.figure(figsize=(4 * len(frames), 7.6))
    for i, ((t, rgb, o), caption) in enumerate(zip(frames, captions, strict=True)):
        ax = fig.add_subplot(2, len(frames), i + 1)
        ax.imshow(rgb)
        ax.set_title(f"step {t}: {caption}", fontsize=9)
        ax.axis("off")
        ax = fig.add_subplot(2, len(frames), len(frames) + i + 1, projection="3d")
        pts, labels = o[keys.POINT_CLOUD], o[keys.POINT_LABELS]
        ax.scatter(*pts[:, :3].T, c=colours[labels], s=3)
        ax.view_init(elev=35, azim=20)
        ax.set_xlim(-0.4, 0.4), ax.set_ylim(-0.45, 0.45), ax.set_zlim(0.8, 1.15)
        ax.set_title("512-point cloud: robots grey, basket brown, item yellow", fontsize=8)
    fig.suptitle(f"{ENV_ID}, seed {seed}: 16-D absolute actions, one PoseIK per arm")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"picture -> {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--workspace", nargs="+", default=["evaluation", "generation"])
    parser.add_argument("--picture", type=Path, help="draw one expert episode to this PNG (no success run)")
    args = parser.parse_args()
    if args.picture is not None:
        picture(args.picture)
        return
    seeds = range(args.seeds)
    results = {w: run(w, seeds) for w in args.workspace}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"env_id": ENV_ID, "machine": machine(), "results": results}, indent=2) + "\n")
    write_expert_section(results, args.seeds)


def write_expert_section(results: dict, seeds: int) -> None:
    """The "Bimanual expert" section of RESULTS.md from the per-workspace results."""
    rows = [
        f"| {w} | {r['successes']}/{r['episodes']} ({100 * r['success_rate']:.0f} %) | "
        f"{r['median_steps']} / {r['max_steps']} | {r['failed_seeds'] or '-'} | {r['seconds']} |"
        for w, r in results.items()
    ]
    body = [
        f"`{ENV_ID}`'s scripted expert (`policies/bimanual_basket.py`), seeds 0–{seeds - 1}, "
        "episode limit 250; goal ≥ 95 %. Figures in `benchmarks/results/bimanual/expert.json`.",
        "",
        "| workspace | success | median / max steps | failed seeds | s |",
        "|---|---|---|---|---|",
        *rows,
    ]
    command = f"python benchmarks/bimanual.py --seeds {seeds} --workspace {' '.join(results)}"
    write_section("Bimanual expert", command, "\n".join(body))


if __name__ == "__main__":
    main()
