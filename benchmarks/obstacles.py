"""Obstacle augmentation end to end: validity and obstacle contacts of generated demos in the sim.

Per task: collect one source demo (expert, seed 0), generate N demos (random generation-range
targets, seed 0) with an obstacle config — the obstacle between the robot's start and the
objects, ``insert_points = true`` — and, for the same targets, plain DemoGen demos (no
obstacle in the config: straight motions). Both are replayed open-loop in the simulator
with the obstacle present (``validate.py``, which reads the shapes stored with the dataset):
success rate, obstacle contacts (robot or object touching the obstacle, summed step
contacts and episodes with any) and the Chamfer distance of the synthetic clouds to the
re-rendered ones (the fused obstacle points against the rendered obstacle). Writes
``benchmarks/results/obstacles/<task>.json``, the section of its page (``results/obstacles.md``) and the README
picture (``docs/images/obstacles_<task>.png``: a synthetic cloud with the fused obstacle,
the re-planned EE path and the plain one).

Usage: python benchmarks/obstacles.py [--env DemoGen/PickCube-v0 ...] [--n 100] [--out-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import demogen_gym  # noqa: E402,F401
from benchmarks._results import commit, write_section  # noqa: E402
from demogen_gym.cli.generate import GenerateArgs, _generation_config, run_generation  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import DemoWriter, load_dataset  # noqa: E402
from demogen_gym.experts.collect import collect  # noqa: E402
from demogen_gym.generation.dataset_io import episode_from_generated, sources_from_dataset  # noqa: E402
from demogen_gym.generation.obstacles import load_obstacles  # noqa: E402
from demogen_gym.generation.pipeline import generate  # noqa: E402
from demogen_gym.learning.validation import validate_dataset  # noqa: E402

SECTION = "Obstacle augmentation: validity and contacts"
ROOT = Path(__file__).resolve().parents[1]
# Per task: the [obstacles] table. PickCube: a 14 cm column between the start pose
# (0, 0.6, 0.15) and the near half of the cube's range — taller than the source's approach
# (z 0.12-0.15), so straight approaches to the cubes behind it pass through it.
OBSTACLES: dict[str, dict[str, Any]] = {
    "DemoGen/PickCube-v0": {
        "insert_points": True,
        "clearance": 0.02,
        "cylinders": [{"centre": [0.0, 0.49, 0.07], "radius": 0.025, "height": 0.14}],
    },
    # StackCube: a wall 12 cm high between the near halves of the two cubes' ranges, which the
    # carried red cube must pass over (it ends 3 cm short of the hand's start pose).
    "DemoGen/StackCube-v0": {
        "insert_points": True,
        "clearance": 0.02,
        "boxes": [{"low": [-0.01, 0.40, 0.0], "high": [0.01, 0.52, 0.12]}],
    },
}


def _summary(report: dict[str, Any]) -> dict[str, Any]:
    return {
        "episodes": report["episodes"],
        "success_rate": report["success_rate"],
        "obstacle_contacts": report["obstacle_contacts"],
        "episodes_with_obstacle_contacts": report["episodes_with_obstacle_contacts"],
        "chamfer_mm": 1000 * report["chamfer_m"]["all"]["synthetic"],
        "one_step_floor_mm": 1000 * report["chamfer_m"]["all"]["one_step_floor"],
    }


def measure(env_id: str, n: int, work: Path) -> dict[str, Any]:
    """Generate, write and validate both arms of one task; the figures."""
    work.mkdir(parents=True, exist_ok=True)
    src = work / "source.zarr"
    if not src.exists():
        collect(env_id, 1, 0, src, progress=False)
    table = OBSTACLES[env_id]
    shapes = load_obstacles(table)
    t0 = time.perf_counter()
    with_obstacle = work / "obstacle.zarr"
    args = GenerateArgs(str(src), n, "random", False, 0, {"obstacles": table})
    run_generation(args, with_obstacle, overwrite=True, progress=False)
    gen_s = time.perf_counter() - t0
    ds = load_dataset(with_obstacle)
    target_key = keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]
    targets = np.stack([ds.episode(i).extras[target_key] for i in range(ds.num_episodes)])
    # Plain DemoGen for the same targets (the ones the obstacle run kept), as generate.py
    # would make them without the [obstacles] table; stored with the shapes for the replay.
    source_ds = load_dataset(src)
    cfg = _generation_config(
        {}, float(source_ds.attrs[keys.ATTR_PARSE_DISTANCE]), 0, str(source_ds.attrs.get(keys.ATTR_PARSE_METRIC))
    )
    sources = sources_from_dataset(source_ds)
    plain_demos = generate(sources, targets, cfg)
    plain = work / "plain.zarr"
    attrs = {keys.ATTR_WORKSPACES: ds.attrs[keys.ATTR_WORKSPACES], keys.ATTR_OBSTACLES: ds.attrs[keys.ATTR_OBSTACLES]}
    with DemoWriter.create(plain, ds.info, overwrite=True, attrs=attrs) as writer:
        labels = sources[0].first_frame_labels
        writer.append_many([episode_from_generated(d, labels, seed=i) for i, d in enumerate(plain_demos)])
    replanned = [
        i for i, d in enumerate(plain_demos) if not np.array_equal(d.actions, ds.episode(i).action.astype(np.float32))
    ]
    reports = {
        name: validate_dataset(path, progress=False) for name, path in (("obstacle", with_obstacle), ("plain", plain))
    }
    _picture(env_id, ds, plain_demos, shapes, replanned)
    obstacle_points = [
        float(np.mean(np.min([s.distance(ds.episode(i).point_cloud[0]) for s in shapes], axis=0) < 0.003))
        for i in range(ds.num_episodes)
    ]
    return {
        "env_id": env_id,
        "n": n,
        "commit": commit(),
        "obstacles": [s.to_dict() for s in shapes],
        "clearance": table["clearance"],
        "generation_seconds": gen_s,
        "replanned_demos": len(replanned),
        "obstacle_point_fraction_first_frame": float(np.mean(obstacle_points)),
        "obstacle_augmented": _summary(reports["obstacle"]),
        "plain_demogen": _summary(reports["plain"]),
    }


def _picture(env_id: str, ds: Any, plain_demos: list[Any], shapes: Any, replanned: list[int]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    i = replanned[0] if replanned else 0
    ep = ds.episode(i)
    cloud = ep.point_cloud[0]
    on = np.min([s.distance(cloud) for s in shapes], axis=0) < 0.003
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(*cloud[~on, :3].T, s=3, c="0.55", label="synthetic cloud (frame 0)")
    ax.scatter(*cloud[on, :3].T, s=5, c="tab:blue", label="fused obstacle points")
    ax.plot(*ep.action[:, :3].T, c="tab:green", lw=2, label="planned EE path (clearance kept)")
    ax.plot(*plain_demos[i].actions[:, :3].T, c="tab:red", ls="--", lw=1.5, label="plain DemoGen path")
    ax.view_init(elev=25, azim=-60)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{env_id}: generated demo {i} around the obstacle")
    out = ROOT / "docs" / "images" / f"obstacles_{env_id.split('/')[1].split('-')[0].lower()}.png"
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="+", default=["DemoGen/PickCube-v0"], choices=sorted(OBSTACLES))
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--out-dir", default="/tmp/demogen_obstacles", help="working datasets")
    parser.add_argument("--report-only", action="store_true", help="rewrite the section from the result files")
    a = parser.parse_args()
    results_dir = ROOT / "benchmarks" / "results" / "obstacles"
    results_dir.mkdir(parents=True, exist_ok=True)
    for env_id in [] if a.report_only else a.env:
        name = env_id.split("/")[1].split("-")[0]
        result = measure(env_id, a.n, Path(a.out_dir) / name)
        (results_dir / f"{name}.json").write_text(json.dumps(result, indent=2) + "\n")
        print(json.dumps(result, indent=2))
    write_report(results_dir)


def write_report(results_dir: Path) -> None:
    """The section, from every task's result file."""
    rows, commands, parts = [], [], []
    # The per-task files only: <Task>.json, not <Task>_policies.json.
    for path in sorted(p for p in results_dir.glob("*.json") if "_" not in p.stem):
        r = json.loads(path.read_text())
        commands.append(f"python benchmarks/obstacles.py --env {r['env_id']} --n {r['n']}")
        o, p = r["obstacle_augmented"], r["plain_demogen"]
        parts.append(
            f"{r['env_id'].split('/')[1].split('-')[0]}: obstacle-augmented {100 * o['success_rate']:.1f} % open-loop, "
            f"{o['obstacle_contacts']} contacts; plain DemoGen {100 * p['success_rate']:.1f} %, "
            f"{p['obstacle_contacts']} contacts"
        )
        for arm, label in (("obstacle_augmented", "obstacle-augmented"), ("plain_demogen", "plain DemoGen")):
            s = r[arm]
            rows.append(
                f"| {r['env_id']} | {label} | {s['episodes']} | {100 * s['success_rate']:.1f} % | "
                f"{s['obstacle_contacts']} | {s['episodes_with_obstacle_contacts']} | {s['chamfer_mm']:.1f} | "
                f"{r['replanned_demos']} |"
            )
    body = (
        "Generated demos replayed open-loop with the obstacle in the simulator (`validate.py` reads the "
        "shapes stored with the dataset). Obstacle-augmented: motions planned around the obstacle (hand and "
        "held object kept `clearance` away), its visible points fused into the clouds; plain DemoGen: the same "
        "targets without the `[obstacles]` table. Contacts: step contacts of the robot or an object with the "
        "obstacle, summed. Chamfer: synthetic clouds against the re-rendered ones (mean). Obstacles and "
        "per-task figures in `benchmarks/results/obstacles/`.\n\n"
        "| task | data | demos | open-loop success | contacts | episodes with contacts | Chamfer (mm) | "
        "re-planned demos |\n|---|---|---|---|---|---|---|---|\n" + "\n".join(rows)
    )
    write_section(SECTION, "; ".join(commands), body, page="obstacles", summary="; ".join(parts))


if __name__ == "__main__":
    main()
