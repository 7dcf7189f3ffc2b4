"""Orientation extension (#14.1): open-loop validity of yawed DemoGen demos, per task.

For each task: one expert source demo (seed 0, yaw 0), ``--n`` demos generated from it with
the config's ``object_yaw`` set to every turnable object's whole ``yaw_limit`` (so the
targets turn the objects as far as their scenes allow, and move them over the generation
x-y range), replayed open-loop in the simulator (``validate.py``). A task none of whose
objects can turn (BoxLid) has no row. PickCube gets a second row at +-45 degrees: its cube
repeats every 90 degrees, so that range holds every distinct cube, and it is the range the
DP3 comparison trains on.

Writes ``benchmarks/results/orientation/validity.json`` and the RESULTS.md section.

Usage: python benchmarks/orientation.py [--n 50] [--env ID ...] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import zarr

sys.path.insert(0, str(Path(__file__).parent))
from _results import write_section  # noqa: E402

import demogen_gym  # noqa: E402,F401
from demogen_gym import keys  # noqa: E402
from demogen_gym.collect import collect  # noqa: E402
from demogen_gym.envs.registry import ids_of_backend  # noqa: E402
from demogen_gym.envs.tasks import task_class  # noqa: E402
from demogen_gym.generation.cli import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.pose import quat_multiply, quat_to_yaw  # noqa: E402
from demogen_gym.validation import validate_dataset  # noqa: E402

OUT = Path(__file__).parent / "results" / "orientation" / "validity.json"
GOAL = 0.95


def yaw_table(env_id: str) -> dict[str, list[float]]:
    """``object_yaw`` (degrees) covering each turnable object's whole ``yaw_limit``."""
    ws = task_class(env_id)().generation
    return {
        o.name: [round(float(np.degrees(lo)), 6), round(float(np.degrees(hi)), 6)]
        for o in ws.objects
        for lo, hi in [o.yaw_limit]
        if hi - lo > 1e-9
    }


def run_row(env_id: str, object_yaw: dict[str, list[float]], n: int, work: Path, label: str) -> dict:
    """Collect (once), generate ``n`` yawed demos, validate them; the row of the table."""
    name = env_id.split("/")[1].split("-")[0]
    src, gen = work / f"{name}_source.zarr", work / f"{name}_{label}.zarr"
    if not src.exists():
        collect(env_id, 1, 0, src, progress=False)
    t0 = time.perf_counter()
    run_generation(GenerateArgs(str(src), n, "random", seed=0, config={"object_yaw": object_yaw}), gen, progress=False)
    t1 = time.perf_counter()
    report = validate_dataset(gen, chamfer_every=10, progress=False)
    t2 = time.perf_counter()
    targets = zarr.open(str(gen), mode="r")[keys.META_TARGET_OBJECT_POSES][:]
    names = list(task_class(env_id)().object_names)
    ws = task_class(env_id)().generation
    yaws = {}
    for k, o in enumerate(ws.objects):
        if o.name in object_yaw:
            inv = np.asarray(o.nominal_quat) * np.array([1, -1, -1, -1])
            rel = np.degrees([quat_to_yaw(quat_multiply(q, inv)) for q in targets[:, k, 3:]])
            yaws[o.name] = [float(rel.min()), float(rel.max())]
    failed = [e["episode"] for e in report["per_episode"] if not e["success"]]
    chamfers = [e["chamfer_mean"] for e in report["per_episode"] if e["chamfer_mean"] is not None]
    return {
        "env_id": env_id,
        "label": label,
        "objects": names,
        "object_yaw_deg": object_yaw,
        "target_yaw_span_deg": yaws,
        "generated": n,
        "successes": report["successes"],
        "success_rate": report["success_rate"],
        "failed_episodes": failed,
        "chamfer_mean_mm": 1000 * float(np.mean(chamfers)) if chamfers else None,
        "generate_s": t1 - t0,
        "validate_s": t2 - t1,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=50, help="generated demos per task")
    parser.add_argument("--env", nargs="+", default=None, help="task ids (default: every MetaWorld task)")
    parser.add_argument("--work", default="outputs/orientation", help="folder for the source and generated zarrs")
    parser.add_argument("--no-write", action="store_true", help="print only (no JSON, no RESULTS.md)")
    a = parser.parse_args(argv)
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    rows, fixed = [], []
    for env_id in a.env or ids_of_backend("metaworld"):
        table = yaw_table(env_id)
        if not table:
            fixed.append(env_id)
            print(f"{env_id}: no object can turn, no row")
            continue
        plans = [("limit", table)]
        if env_id == "DemoGen/PickCube-v0":
            plans.append(("pm45", {"cube": [-45.0, 45.0]}))
        for label, object_yaw in plans:
            row = run_row(env_id, object_yaw, a.n, work, label)
            rows.append(row)
            print(
                f"{env_id} object_yaw={object_yaw}: {row['successes']}/{row['generated']} succeed "
                f"({100 * row['success_rate']:.1f} %), Chamfer {row['chamfer_mean_mm']:.1f} mm, "
                f"failed {row['failed_episodes']}",
                flush=True,
            )
    if a.no_write:
        return 0
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"n": a.n, "goal": GOAL, "rows": rows, "no_turnable_object": fixed}, indent=1))
    lines = [
        "| task | object_yaw (deg) | open-loop success | Chamfer (mm, every 10th frame) |",
        "|---|---|---|---|",
    ]
    for r in rows:
        yaw = ", ".join(f"{k} {v[0]:g}..{v[1]:g}" for k, v in r["object_yaw_deg"].items())
        ok = "" if r["success_rate"] >= GOAL else " (below the 95 % goal)"
        lines.append(
            f"| {r['env_id'].split('/')[1]} | {yaw} | {r['successes']}/{r['generated']} "
            f"({100 * r['success_rate']:.1f} %){ok} | {r['chamfer_mean_mm']:.1f} |"
        )
    body = (
        f"One seed-0 source per task (yaw 0), {a.n} random targets over the generation x-y range with "
        "`object_yaw` = every turnable object's whole `yaw_limit`, replayed open-loop (`validate.py`). "
        f"No row (no object can turn): {', '.join(e.split('/')[1] for e in fixed) or 'none'}.\n\n" + "\n".join(lines)
    )
    write_section("Orientation: validity of yawed demos", "python benchmarks/orientation.py --n " + str(a.n), body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
