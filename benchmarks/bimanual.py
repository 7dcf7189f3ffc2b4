"""DemoGen/BimanualBasket-v0: scripted-expert success over seeded episodes, on both workspaces.

Writes ``benchmarks/results/bimanual/expert.json`` and the "Bimanual expert" section of its
page ``benchmarks/results/bimanual.md``; ``--picture`` draws one expert episode (camera images and the
labelled 512-point clouds the policy sees) for the docs (``docs/extensions/bimanual.md``) instead.

``--generate N`` measures bimanual generation instead (:mod:`demogen_gym.generation.bimanual`):
one source collected with ``collect.py``'s library call, N demos generated for random targets
over the generation range, replayed open-loop by ``validate.py``'s library call; figures in
``benchmarks/results/bimanual/generation.json`` and the "Bimanual generation" section.

Usage: python benchmarks/bimanual.py [--seeds 50] [--workspace evaluation generation]
       python benchmarks/bimanual.py --picture docs/images/bimanual_basket.png
       python benchmarks/bimanual.py --generate 50 --workdir DIR [--draw-generated]
       python benchmarks/bimanual.py --policies --workdir DIR [--pairs 10000] [--episodes 10]

``--policies`` (after ``--generate``, same ``--workdir``) trains DP3 (cpu preset) for the same
budget on the one source and on the generated demos, and evaluates both on the evaluation
range ("Bimanual policies" section, ``results/bimanual/policies.json``).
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
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.experts import make_expert  # noqa: E402

ENV_ID = "DemoGen/BimanualBasket-v0"
OUT = Path(__file__).parent / "results" / "bimanual" / "expert.json"
GENERATED_PICTURE = Path(__file__).parents[1] / "docs" / "images" / "bimanual_generated.png"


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


def generation(n: int, workdir: Path, seed: int = 0) -> None:
    """Collect one source, generate ``n`` demos from it, validate them in the simulator."""
    from demogen_gym.data.dataset import DemoWriter, load_dataset
    from demogen_gym.experts.collect import collect
    from demogen_gym.generation.bimanual import generate_bimanual_one, parse_bimanual
    from demogen_gym.generation.dataset_io import episode_from_generated, source_from_dataset, workspace_from_dataset
    from demogen_gym.generation.parsing import describe_segments
    from demogen_gym.generation.target_configurations import random_targets
    from demogen_gym.learning.validation import summary, validate_dataset

    workdir.mkdir(parents=True, exist_ok=True)
    source_path, out = workdir / "source.zarr", workdir / "generated.zarr"
    collect(ENV_ID, 1, seed, source_path, overwrite=True, progress=False)
    ds = load_dataset(source_path)
    source = source_from_dataset(ds, 0)
    t0 = time.perf_counter()
    parsed = parse_bimanual(source, ds.episode(0).point_labels)
    parse_s = time.perf_counter() - t0
    parses = {a.arm: describe_segments(a.segments, a.view.object_names) for a in parsed.arms}
    for arm, text in parses.items():
        print(f"{arm} arm:\n{text}")
    targets = random_targets(workspace_from_dataset(ds, "generation"), n, seed=seed)
    attrs = {name: ds.attrs[name] for name in (keys.ATTR_WORKSPACES, keys.ATTR_PARSE_DISTANCE) if name in ds.attrs}
    t0 = time.perf_counter()
    demos = [generate_bimanual_one(parsed, t) for t in targets]
    gen_s = time.perf_counter() - t0
    with DemoWriter.create(out, ds.info, overwrite=True, attrs=attrs) as writer:
        for i, demo in enumerate(demos):
            writer.append(episode_from_generated(demo, source.first_frame_labels, seed=i))
    report = validate_dataset(out, progress=False)
    print(summary(report))
    result = {
        "env_id": ENV_ID,
        "machine": machine(),
        "source_seed": seed,
        "source_length": source.length,
        "parse": parses,
        "demos": n,
        "parse_seconds": round(parse_s, 3),
        "generation_seconds": round(gen_s, 2),
        "successes": report["successes"],
        "success_rate": report["success_rate"],
        "failed_episodes": [e["episode"] for e in report["per_episode"] if not e["success"]],
        "chamfer_m": report["chamfer_m"],
    }
    path = OUT.with_name("generation.json")
    path.write_text(json.dumps(result, indent=2, default=float) + "\n")
    body = [
        f"One `{ENV_ID}` source (expert, seed {seed}, {source.length} steps) → {n} demos for random "
        "targets over the generation range (basket and item 20 × 20 cm each) with "
        "`demogen_gym.generation.bimanual` (each arm parsed, adapted and synthesised against its own "
        "object), replayed open-loop in the simulator by `validate.py`'s `validate_dataset`.",
        "",
        "| demos | open-loop success | failed episodes | generation (s) |",
        "|---|---|---|---|",
        f"| {n} | {report['successes']}/{n} ({100 * report['success_rate']:.0f} %) | "
        f"{result['failed_episodes'] or '-'} | {gen_s:.1f} |",
        "",
        "```",
        summary(report),
        "```",
        "",
        "Parse per arm: " + "; ".join(f"{a}: {t.replace(chr(10), ', ')}" for a, t in parses.items()),
        "",
        "Figures in `benchmarks/results/bimanual/generation.json`.",
    ]
    chamfer = (report.get("chamfer_m") or {}).get("all") or {}
    key = f"{report['successes']}/{n} generated demos succeed open-loop" + (
        f"; Chamfer {1000 * chamfer['synthetic']:.1f} mm, {chamfer['synthetic_over_one_step']:.2f}x the one-step floor"
        if chamfer.get("synthetic") is not None and chamfer.get("synthetic_over_one_step") is not None
        else ""
    )
    command = f"python benchmarks/bimanual.py --generate {n} --workdir DIR"
    write_section("Bimanual generation", command, "\n".join(body), page="bimanual", summary=key)


def generated_picture(workdir: Path, out: Path, shown: int = 12) -> None:
    """Top view of both arms' EE paths (source and generated) and one generated demo's clouds.

    Reads what ``--generate`` left in ``workdir`` and its ``generation.json`` (which
    episodes failed).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.data.layout import BIMANUAL

    result = json.loads(OUT.with_name("generation.json").read_text())
    failed = set(result["failed_episodes"])
    src, gen = load_dataset(workdir / "source.zarr").episode(0), load_dataset(workdir / "generated.zarr")
    fig = plt.figure(figsize=(15, 5))
    ax = fig.add_subplot(1, 4, 1)
    for i in range(min(shown, gen.num_episodes)):
        ep = gen.episode(i)
        colour = "tab:red" if i in failed else "tab:green"
        for arm, style in (("left", "-"), ("right", "--")):
            xy = ep.action[:, BIMANUAL.pose_part(arm).position][:, :2]
            ax.plot(xy[:, 1], xy[:, 0], style, color=colour, lw=0.8, alpha=0.7)
        for k, marker in ((0, "s"), (1, "o")):
            ax.plot(ep.initial_object_poses[k, 1], ep.initial_object_poses[k, 0], marker, color=colour, ms=4)
    for arm, style in (("left", "-"), ("right", "--")):
        xy = src.action[:, BIMANUAL.pose_part(arm).position][:, :2]
        ax.plot(xy[:, 1], xy[:, 0], style, color="black", lw=1.8)
    ax.set_xlabel("y (m)"), ax.set_ylabel("x (m)"), ax.invert_xaxis(), ax.set_aspect("equal")
    ax.set_title(
        f"EE paths from above (left arm solid, right dashed)\nblack: source; green/red: generated ok/failed; "
        f"■ basket ● item ({min(shown, gen.num_episodes)} of {gen.num_episodes})",
        fontsize=8,
    )
    ep = gen.episode(0)
    colours = np.array([[0.55, 0.55, 0.55], [0.35, 0.2, 0.1], [0.95, 0.7, 0.0]])
    for j, t in enumerate((0, ep.length // 3, ep.length - 1)):
        a3 = fig.add_subplot(1, 4, j + 2, projection="3d")
        pts = ep.point_cloud[t]
        # A synthetic frame keeps its source frame's slots: that frame's labels colour it.
        a3.scatter(*pts[:, :3].T, c=colours[src.point_labels[t]], s=2)
        a3.view_init(elev=35, azim=20)
        a3.set_xlim(-0.4, 0.4), a3.set_ylim(-0.45, 0.45), a3.set_zlim(0.8, 1.15)
        a3.set_title(f"generated demo 0, synthetic cloud, frame {t}", fontsize=8)
    fig.suptitle(
        f"{ENV_ID}: {result['demos']} demos from one source, {result['successes']}/{result['demos']} succeed open-loop"
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    print(f"picture -> {out}")


def policies(workdir: Path, pairs: int, episodes: int, seed: int = 0, warmup: int | None = None) -> None:
    """DP3 from the one source vs from its generated demos, same budget, evaluated in the sim."""
    from demogen_gym.cli.train import main as train_main
    from demogen_gym.learning.evaluation import evaluate

    rows, results = [], {}
    for name, data in (("1 source", "source.zarr"), ("DemoGen (1 source -> generated)", "generated.zarr")):
        run = workdir / f"dp3_{data.split('.')[0]}"
        t0 = time.perf_counter()
        argv = ["--dataset", str(workdir / data), "--config", "cpu", "--obs-action-pairs", str(pairs)]
        if warmup is not None:  # a short budget would otherwise end inside the preset's 500-step warm-up
            argv += ["--set", f"lr_warmup_steps={warmup}"]
        if train_main([*argv, "--seed", str(seed), "--out", str(run), "--no-progress"]) != 0:
            raise SystemExit(f"training on {data} failed")
        train_s = time.perf_counter() - t0
        report = evaluate(ENV_ID, str(run / "ckpt.pt"), episodes, seed=seed, progress=False)
        results[name] = {
            "dataset": data,
            "success_rate": report.success_rate,
            "episodes": episodes,
            "train_seconds": round(train_s, 1),
            "eval_seconds": round(report.seconds, 1),
        }
        rows.append(
            f"| {name} | {100 * report.success_rate:.0f} % of {episodes} | {train_s:.0f} | {report.seconds:.0f} |"
        )
        print(rows[-1], flush=True)
    OUT.with_name("policies.json").write_text(
        json.dumps({"env_id": ENV_ID, "machine": machine(), "pairs": pairs, "results": results}, indent=2) + "\n"
    )
    body = [
        f"DP3 (cpu preset{'' if warmup is None else f', {warmup}-step warm-up'}, {pairs} obs-action pairs each, "
        f"seed {seed}) on the seed-0 source alone and on the "
        f"demos `--generate` made from it; evaluated on {episodes} configurations of the evaluation range. "
        "A quick CPU budget: a first comparison, not the paper's training.",
        "",
        "| training data | success | train (s) | eval (s) |",
        "|---|---|---|---|",
        *rows,
        "",
        "Figures in `benchmarks/results/bimanual/policies.json`.",
    ]
    command = f"python benchmarks/bimanual.py --policies --workdir DIR --pairs {pairs} --episodes {episodes}"
    command += "" if warmup is None else f" --warmup {warmup}"
    key = "; ".join(f"{name} {100 * r['success_rate']:.0f} % of {episodes}" for name, r in results.items())
    write_section("Bimanual policies", command, "\n".join(body), page="bimanual", summary=f"{key} (one seed)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--workspace", nargs="+", default=["evaluation", "generation"])
    parser.add_argument("--picture", type=Path, help="draw one expert episode to this PNG (no success run)")
    parser.add_argument("--generate", type=int, metavar="N", help="measure bimanual generation with N demos")
    parser.add_argument("--workdir", type=Path, default=Path("outputs/bimanual"), help="datasets of --generate")
    parser.add_argument(
        "--draw-generated", action="store_true", help="only redraw the generated-demos picture from --workdir"
    )
    parser.add_argument("--policies", action="store_true", help="DP3 from the source vs from the generated demos")
    parser.add_argument("--pairs", type=int, default=10000, help="--policies: training budget per policy")
    parser.add_argument("--episodes", type=int, default=10, help="--policies: evaluation episodes per policy")
    parser.add_argument("--warmup", type=int, help="--policies: DP3 lr warm-up steps (the preset's by default)")
    args = parser.parse_args()
    if args.policies:
        policies(args.workdir, args.pairs, args.episodes, warmup=args.warmup)
        return
    if args.draw_generated:
        generated_picture(args.workdir, GENERATED_PICTURE)
        return
    if args.picture is not None:
        picture(args.picture)
        return
    if args.generate is not None:
        generation(args.generate, args.workdir)
        generated_picture(args.workdir, GENERATED_PICTURE)
        return
    seeds = range(args.seeds)
    results = {w: run(w, seeds) for w in args.workspace}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"env_id": ENV_ID, "machine": machine(), "results": results}, indent=2) + "\n")
    write_expert_section(results, args.seeds)


def write_expert_section(results: dict, seeds: int) -> None:
    """The "Bimanual expert" section of its page from the per-workspace results."""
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
    key = ", ".join(f"{w} {r['successes']}/{r['episodes']}" for w, r in results.items())
    write_section("Bimanual expert", command, "\n".join(body), page="bimanual", summary=f"{key} (goal ≥ 95 %)")


if __name__ == "__main__":
    main()
