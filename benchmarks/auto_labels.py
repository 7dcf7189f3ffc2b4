"""Automatic first-frame labels from clicks on the objects, against the simulator's segmentation.

A real user has no simulator segmentation: the first frame of their source is labelled from
what they give. :func:`demogen_gym.envs.object_labels.labels_from_prompts` needs one point per
object, or per visible part of it (a click in the image, back-projected): it removes the table
plane, splits the rest into connected surfaces and gives each object the surfaces its points
land on. This measures
it on every task against the simulator's own per-pixel labels: per object, the IoU of the
predicted and the true pixels inside the task's crop, over ``--seeds`` reset configurations,
with a clean depth image and with the driver's sensor faults on (``--noisy``:
:class:`demogen_gym.envs.sim_driver.SensorFaults` at the level stated in the section). The
clicks stand for the user's (:func:`demogen_gym.envs.sim_driver.operator_clicks`): on each visible
part of the object, its true pixel nearest the part's centroid.

Writes ``benchmarks/results/auto_labels/<task>.json`` and the section "Automatic first-frame
labels" of its page ``benchmarks/results/auto_labels.md`` (goal: IoU >= 0.95 per object).

Usage: python benchmarks/auto_labels.py [--env PickCube ...] [--seeds 10] [--report-only]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from simtable.core import ALL_TASKS, resolve_task, short  # noqa: E402

from benchmarks._results import RESULTS, commit, write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.envs.object_labels import labels_from_prompts  # noqa: E402
from demogen_gym.envs.sim_driver import CLICK_PART, SensorFaults, noisy_depth, operator_clicks  # noqa: E402
from demogen_gym.geometry.camera import backproject  # noqa: E402

SECTION = "Automatic first-frame labels"
OUT = Path(__file__).resolve().parent / "results" / "auto_labels"
GOAL = 0.95
NOISY = SensorFaults(depth_noise=0.002, missing=0.02, flying=0.2, seed=0)
"""The sensor faults of the noisy column: 2 mm axial noise at 1 m, 2 % holes, a fifth of edge pixels flying."""


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def measure(task: str, seeds: int) -> dict[str, Any]:
    """Per object and seed, the IoU of the automatic labels (clean and noisy depth) against the simulator's."""
    from demogen_gym.envs.factory import make_task_env

    env = make_task_env(task, labels=True)
    rows = []
    try:
        names = tuple(env.object_names)
        for seed in range(seeds):
            obs, _ = env.reset(seed=seed)
            seg, depth = obs[keys.SEGMENTATION], obs[keys.DEPTH]
            points = backproject(depth, env.camera_intrinsics, env.camera_extrinsics).reshape(*seg.shape, 3)
            inside = env.task.crop.contains(points.reshape(-1, 3)).reshape(seg.shape)
            prompts = {n: operator_clicks(seg, points, inside, k) for k, n in enumerate(names, start=1)}
            clicks = {n: len(p) for n, p in prompts.items()}
            for kind, d in (("clean", depth), ("noisy", noisy_depth(depth, NOISY, np.random.default_rng(seed)))):
                row = {"seed": seed, "depth": kind, "clicks": clicks}
                try:
                    labels = labels_from_prompts(
                        d, env.camera_intrinsics, env.camera_extrinsics, prompts, names, env.task.crop
                    )
                except ValueError as err:  # a failure is a measurement: IoU 0 for every object, and why
                    row.update({n: 0.0 for n in names}, error=str(err))
                else:
                    row.update({n: iou((labels == k) & inside, (seg == k) & inside) for k, n in enumerate(names, 1)})
                rows.append(row)
    finally:
        env.close()
    return {"task": task, "objects": list(names), "seeds": seeds, "commit": commit(), "rows": rows}


def section(records: list[dict[str, Any]]) -> str:
    """The section body: per task and object, the minimum and mean IoU, clean and noisy."""
    lines = [
        "Per object, the IoU of the automatic first-frame labels (one click on each visible part of an object "
        "(`demogen_gym.envs.sim_driver.operator_clicks`: a connected part with at least "
        f"{CLICK_PART:.0%} of its pixels); table plane removed, connected surfaces, the surfaces under the clicks; "
        "`demogen_gym.envs.object_labels.labels_from_prompts`) "
        "against the simulator's per-pixel labels, inside the task's crop, over the reset seeds given; "
        f"min / mean over seeds. Noisy: the depth with `SensorFaults(depth_noise={NOISY.depth_noise}, "
        f"missing={NOISY.missing}, flying={NOISY.flying})`. Goal: IoU >= {GOAL} per object.",
        "",
        "| task | object | seeds | clicks | clean min / mean | noisy min / mean | goal (clean) |",
        "|---|---|---|---|---|---|---|",
    ]
    met = total = 0
    for r in records:
        for name in r["objects"]:
            cells = []
            for kind in ("clean", "noisy"):
                v = [row[name] for row in r["rows"] if row["depth"] == kind]
                cells.append(f"{min(v):.3f} / {np.mean(v):.3f}")
            worst = min(row[name] for row in r["rows"] if row["depth"] == "clean")
            met += worst >= GOAL
            total += 1
            clicks = sorted({row.get("clicks", {}).get(name, 1) for row in r["rows"]})
            span = f"{clicks[0]}" if len(clicks) == 1 else f"{clicks[0]}-{clicks[-1]}"
            lines.append(
                f"| {short(r['task'])} | {name} | {r['seeds']} | {span} | {cells[0]} | {cells[1]} | "
                f"{'met' if worst >= GOAL else '**missed**'} |"
            )
    errors = [(short(r["task"]), row) for r in records for row in r["rows"] if "error" in row]
    lines += ["", f"{met} of {total} objects meet the goal on every seed (clean depth)."]
    if errors:
        lines += ["", "Refused frames (counted as IoU 0):", ""]
        lines += [f"- {t} seed {row['seed']} ({row['depth']}): {row['error']}" for t, row in errors]
    return "\n".join(lines)


def summary(records: list[dict[str, Any]]) -> str:
    """The index entry's figures: the objects meeting the goal, the worst IoU with clean and noisy depth."""
    worst = {
        kind: [min(row[name] for row in r["rows"] if row["depth"] == kind) for r in records for name in r["objects"]]
        for kind in ("clean", "noisy")
    }
    met = sum(v >= GOAL for v in worst["clean"])
    return (
        f"{met} of {len(worst['clean'])} objects meet IoU ≥ {GOAL} on every seed (clean depth, worst "
        f"{min(worst['clean']):.3f}); with noisy depth the worst object's IoU is {min(worst['noisy']):.3f}"
    )


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", nargs="+", default=None, help="tasks (default: all 11)")
    parser.add_argument("--seeds", type=int, default=10, help="reset seeds 0..N-1 per task")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be positive, got {args.seeds}")
    try:
        tasks = [resolve_task(t) for t in args.env] if args.env else list(ALL_TASKS)
    except ValueError as err:
        parser.error(str(err))
    if not args.report_only:
        for task in tasks:
            record = measure(task, args.seeds)
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / f"{short(task)}.json").write_text(json.dumps(record, indent=1) + "\n")
            worst = min(row[n] for row in record["rows"] for n in record["objects"] if row["depth"] == "clean")
            print(f"{short(task)}: worst clean IoU {worst:.3f}", flush=True)
    records = [json.loads(p.read_text()) for p in sorted(args.out.glob("*.json"))]
    order = {t: i for i, t in enumerate(ALL_TASKS)}
    records.sort(key=lambda r: order.get(r["task"], len(order)))
    command = "python benchmarks/auto_labels.py --seeds 10"
    write_section(SECTION, command, section(records), args.results, page="auto_labels", summary=summary(records))
    print(f"{len(records)} tasks -> {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
