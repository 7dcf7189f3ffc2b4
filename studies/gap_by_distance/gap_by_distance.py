"""Synthetic-observation gap against how far a generated demo's target lies from its source.

DemoGen's observations are the source's, transformed; the farther a target lies from the
source's configuration, the more the arm's real motion can differ from the source-fitted
tracking response and the more the camera sees the scene from another angle. This replays
generated demos open-loop in the simulator (the same reset as ``validate.py``) and, at every
``--every``-th frame, compares the synthetic observation with the one the simulator gives:
EE position (mm) and orientation (degrees) of ``agent_pos``, and the point clouds' Chamfer
distance (mm). Demos are binned by the x-y distance of their first object's target from the
source's; the table gives median and p90 per bin, and, with ``--eval-report``, the success of a
policy's evaluation episodes in the same bins (episodes binned by their object's distance).

Usage:
    python studies/gap_by_distance/gap_by_distance.py --dataset GENERATED.zarr --source SOURCE.zarr \\
        [--per-bin 12] [--bins 0 0.1 0.2 0.35] [--eval-report CELL.json ...]

Writes ``studies/gap_by_distance/results/<task>.json`` and the section of this study's README.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

HERE = Path(__file__).resolve().parent
if not __package__:  # run as a file (python studies/X/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(HERE.parents[1]))
from benchmarks._results import commit, write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import load_dataset  # noqa: E402

SECTION = "Synthetic-observation gap against distance from the source"
OUT = HERE / "results"
README = HERE / "README.md"


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return 0.5 * (float(cKDTree(b).query(a)[0].mean()) + float(cKDTree(a).query(b)[0].mean()))


# The real cloud's parts, by the simulator's labels and the distance from the real EE: the hand
# (robot points within HAND_RADIUS of the EE), the arm (robot points beyond it: links the
# synthesis moves rigidly with the EE although the real arm bends), and the objects.
PARTS = ("hand", "arm", "objects")
HAND_RADIUS = 0.10


def _parts(obs: dict[str, Any], synthetic: np.ndarray, out: dict[str, list[float]]) -> float:
    """Append each real part's mean distance to the nearest synthetic point (mm) to ``out``; the arm's share."""
    real, labels = obs[keys.POINT_CLOUD][:, :3], np.asarray(obs[keys.POINT_LABELS])
    d = cKDTree(synthetic).query(real)[0]
    near = np.linalg.norm(real - obs[keys.AGENT_POS][:3], axis=1) <= HAND_RADIUS
    masks = {"hand": (labels == 0) & near, "arm": (labels == 0) & ~near, "objects": labels > 0}
    for name, mask in masks.items():
        if mask.any():
            out[name].append(1000 * float(d[mask].mean()))
    return float(masks["arm"].mean())


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p90": None}
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}


def measure(dataset: Path, source: Path, bins: list[float], per_bin: int, every: int) -> dict[str, Any]:
    """Replay up to ``per_bin`` demos per distance bin; the gap figures per bin."""
    import gymnasium as gym

    import demogen_gym  # noqa: F401  (registers the ids)

    ds = load_dataset(dataset)
    src = load_dataset(source)
    target_key = keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]
    origin = np.asarray(src.meta[keys.META_INITIAL_OBJECT_POSES], float)[0, 0, :2]
    targets = np.stack([np.asarray(ds.episode(i).extras[target_key], float) for i in range(ds.num_episodes)])
    dist = np.linalg.norm(targets[:, 0, :2] - origin, axis=1)
    env_id = str(ds.attrs[keys.ATTR_ENV_ID])
    env = gym.make(env_id, workspace="generation", terminate_on_success=False, point_labels=True)
    names = env.unwrapped.object_names
    rows = []
    try:
        for lo, hi in zip(bins, bins[1:], strict=False):
            chosen = np.flatnonzero((dist >= lo) & (dist < hi))[:per_bin]
            pos, rot, cham = [], [], []
            parts: dict[str, list[float]] = {k: [] for k in PARTS}
            arm_share = []
            for i in chosen:
                ep = ds.episode(int(i))
                poses = {n: targets[i, k].tolist() for k, n in enumerate(names)}
                obs, _ = env.reset(seed=int(i), options={keys.OPT_OBJECT_POSES: poses, keys.OPT_CHECK_RANGE: False})
                for t, action in enumerate(ep.action):
                    if t % every == 0:
                        real, synth = obs[keys.AGENT_POS], ep.agent_pos[t]
                        pos.append(1000 * float(np.linalg.norm(real[:3] - synth[:3])))
                        dot = min(1.0, abs(float(np.dot(real[3:7], synth[3:7]))))
                        rot.append(float(np.degrees(2 * np.arccos(dot))))
                        cham.append(1000 * _chamfer(obs[keys.POINT_CLOUD][:, :3], ep.point_cloud[t][:, :3]))
                        share = _parts(obs, ep.point_cloud[t][:, :3], parts)
                        arm_share.append(share)
                    obs = env.step(action)[0]
            rows.append(
                {
                    "bin_m": [lo, hi],
                    "demos_in_bin": int(((dist >= lo) & (dist < hi)).sum()),
                    "replayed": len(chosen),
                    "ee_position_mm": _stats(pos),
                    "ee_orientation_deg": _stats(rot),
                    "chamfer_mm": _stats(cham),
                    "real_to_synthetic_mm": {k: _stats(v) for k, v in parts.items()},
                    "arm_share": float(np.mean(arm_share)) if arm_share else None,
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    return {
        "env_id": env_id,
        "dataset": str(dataset),
        "demos": ds.num_episodes,
        "source_xy": origin.tolist(),
        "rows": rows,
    }


def eval_by_bin(result: dict[str, Any], reports: list[Path], bins: list[float]) -> dict[str, list[list[int]]]:
    """Successes / episodes per distance bin of each evaluation (a sim_table cell file or an evaluate.py report)."""
    import gymnasium as gym

    import demogen_gym  # noqa: F401
    from demogen_gym.learning.evaluation import evaluation_configurations

    env = gym.make(result["env_id"], workspace="evaluation")
    name = env.unwrapped.object_names[0]
    out = {}
    for path in reports:
        r = json.loads(path.read_text())
        flags = r["eval"]["per_episode"] if "eval" in r else [int(e["success"]) for e in r["results"]]
        cfgs = evaluation_configurations(env, len(flags), 0)
        d = np.array([np.linalg.norm(np.asarray(c[name])[:2] - result["source_xy"]) for c in cfgs])
        f = np.asarray(flags)
        out[path.stem if "eval" not in r else f"{path.parent.name}/{path.stem}"] = [
            [int(f[(d >= lo) & (d < hi)].sum()), int(((d >= lo) & (d < hi)).sum())]
            for lo, hi in zip(bins, bins[1:], strict=False)
        ]
    env.close()
    return out


def _block(result: dict[str, Any]) -> list[str]:
    """One task's tables."""
    head = (
        "| distance from the source (cm) | demos (replayed) | EE position (mm) | EE orientation (deg) | Chamfer (mm) |"
        " real hand -> synthetic (mm) | real arm -> synthetic (mm) | real objects -> synthetic (mm) | arm share |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        lo, hi = (100 * v for v in r["bin_m"])

        def fmt(s: dict[str, float | None]) -> str:
            return "…" if s["median"] is None else f"{s['median']:.1f} / {s['p90']:.1f}"

        parts = r.get("real_to_synthetic_mm", {})
        share = r.get("arm_share")
        lines.append(
            f"| {lo:.0f}-{hi:.0f} | {r['demos_in_bin']} ({r['replayed']}) | {fmt(r['ee_position_mm'])} | "
            f"{fmt(r['ee_orientation_deg'])} | {fmt(r['chamfer_mm'])} | "
            + " | ".join(fmt(parts.get(k, {"median": None})) for k in PARTS)
            + f" | {'…' if share is None else f'{100 * share:.0f} %'} |"
        )
    evals = result.get("eval_by_bin", {})
    if evals:
        lines += [
            "",
            "| policy evaluation (successes / episodes per bin) | "
            + " | ".join(f"{100 * r['bin_m'][0]:.0f}-{100 * r['bin_m'][1]:.0f} cm" for r in result["rows"])
            + " |",
        ]
        lines.append("|---|" + "---|" * len(result["rows"]))
        for name, cells in evals.items():
            lines.append(f"| {name} | " + " | ".join(f"{s}/{n}" for s, n in cells) + " |")
    tag = f" ({result['tag']})" if result.get("tag") else ""
    title = (
        f"{result['env_id']}{tag}: generated demos of `{Path(result['dataset']).name}` ({result['demos']} demos), "
        f"commit {result.get('commit', '?')}."
    )
    return [title, "", *lines]


def _results() -> list[dict[str, Any]]:
    """Every task's result file."""
    return [json.loads(p.read_text()) for p in sorted(OUT.glob("*.json"))]


def write_report(results: list[dict[str, Any]], command: str) -> None:
    """The section from every task's result file."""
    body = (
        "Per task: generated demos replayed open-loop, the synthetic observation against the simulator's every 5th "
        "frame, binned by the x-y distance of the target from the source's (first) object (median / p90; the demos "
        "column: in the bin (replayed)). The three part columns split the real cloud by the "
        "simulator's labels and the distance from the real EE (hand: robot points within "
        f"{100 * HAND_RADIUS:.0f} cm of it; arm: robot points beyond, the links that the synthesis moves rigidly with "
        "the EE; objects) and give each part's mean distance to the nearest synthetic point; arm share: the fraction "
        "of the real cloud's points on the arm. The policy rows: a table cell's evaluation episodes, binned by their "
        "object's distance the same way."
    )
    blocks = ["\n".join(_block(r)) for r in sorted(results, key=lambda r: (r["env_id"], r.get("tag", "")))]
    write_section(SECTION, command, "\n\n".join([body, *blocks]), README)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, help="generated dataset (.zarr)")
    parser.add_argument("--source", type=Path, help="its source dataset (.zarr)")
    parser.add_argument("--bins", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.35], help="bin edges (m)")
    parser.add_argument("--per-bin", type=int, default=12, help="demos replayed per bin at most")
    parser.add_argument("--every", type=int, default=5, help="compare every k-th frame")
    parser.add_argument("--eval-report", type=Path, nargs="*", default=[], help="evaluations to bin the same way")
    parser.add_argument("--report-only", action="store_true", help="write the section from the result files")
    parser.add_argument(
        "--tag", default="", help="a name for a variant's data (its own result file, beside the task's plain one)"
    )
    a = parser.parse_args()
    command = "python studies/gap_by_distance/gap_by_distance.py --dataset DATA --source SOURCE --per-bin N"
    command += f" --bins {' '.join(f'{b:g}' for b in a.bins)} --eval-report CELLS"
    if a.report_only:
        write_report(_results(), command)
        return
    if a.dataset is None or a.source is None:
        parser.error("give --dataset and --source (or --report-only)")
    # Checked before the replays, which take minutes: a mistyped cell must not cost them.
    for path in (a.dataset, a.source, *a.eval_report):
        if not path.exists():
            parser.error(f"{path}: no such file or dataset")
    result = measure(a.dataset, a.source, a.bins, a.per_bin, a.every)
    result["commit"] = commit()
    if a.eval_report:
        result["eval_by_bin"] = eval_by_bin(result, a.eval_report, a.bins)
    OUT.mkdir(parents=True, exist_ok=True)
    name = result["env_id"].split("/")[1].split("-")[0]
    if a.tag:
        result["tag"] = a.tag
        name = f"{name}-{a.tag}"
    (OUT / f"{name}.json").write_text(json.dumps(result, indent=1) + "\n")
    write_report(_results(), command)


if __name__ == "__main__":
    main()
