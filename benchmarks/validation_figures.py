"""Open-loop success and point-cloud fidelity of generated demos, for every task.

Per task: collect one source demo (expert, seed 0), generate 100 demos (one-object tasks)
or 200 (two-object tasks) at random targets over the generation range (seed 0) twice —
plain synthesis (the paper's segment-and-transform) and camera-aware synthesis
(``visibility="camera"``): same targets, same actions — replay them open-loop in the
simulator and compare both synthetic clouds with the same re-rendered ones, next to the
one-step floor (consecutive re-rendered frames) and the sampling floor (two FPS draws of
one render, where the crop holds more points than are sampled).

Each task's figures go to a small JSON file under ``benchmarks/results/validation/`` as
soon as it finishes, so a long run (the robosuite tasks take tens of minutes) survives
being stopped and the sections of its page are written from the files (``--report-only``).

Usage:
    python benchmarks/validation_figures.py [--env ID ...] [--chamfer-every 2] [--skip-done]
    python benchmarks/validation_figures.py --report-only
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import demogen_gym  # noqa: E402,F401
from benchmarks._results import commit, spread, write_section  # noqa: E402
from demogen_gym.cli.generate import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.data.safe_io import write_text_atomic  # noqa: E402
from demogen_gym.envs.robosuite_env import ROBOSUITE_TASKS  # noqa: E402
from demogen_gym.envs.tasks import TASKS, task_class  # noqa: E402
from demogen_gym.experts.collect import collect  # noqa: E402
from demogen_gym.learning.validation import validate_dataset  # noqa: E402

RESULTS_DIR = Path(__file__).parent / "results" / "validation"
SECTIONS = {"metaworld": "Generated-demo validation", "robosuite": "Generated-demo validation (robosuite)"}
GOAL_SUCCESS = 0.98
GOAL_REDUCTION = 0.25
GOAL_ONE_STEP = 1.5


def _backend(env_id: str) -> str:
    return "robosuite" if env_id in ROBOSUITE_TASKS else "metaworld"


def _num_demos(env_id: str, scale: float) -> int:
    k = len(task_class(env_id).objects) if env_id in TASKS else len(ROBOSUITE_TASKS[env_id].objects)
    return max(1, round((100 if k == 1 else 200) * scale))


def _result_path(env_id: str) -> Path:
    return RESULTS_DIR / (env_id.split("/")[-1] + ".json")


def measure(env_id: str, scale: float, chamfer_every: int) -> dict[str, Any]:
    """Collect, generate plain and camera-aware, validate once; the task's figures."""
    n = _num_demos(env_id, scale)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        src, plain, camera = Path(tmp) / "src.zarr", Path(tmp) / "plain.zarr", Path(tmp) / "camera.zarr"
        collect(env_id, 1, 0, src, overwrite=True, progress=False)
        seconds = {}
        for name, out, config in ((("plain", plain, None)), ("camera", camera, {"visibility": "camera"})):
            g0 = time.perf_counter()
            run_generation(GenerateArgs(str(src), n, "random", False, 0, config), out, overwrite=True, progress=False)
            seconds[name] = time.perf_counter() - g0
        report = validate_dataset(plain, chamfer_every=chamfer_every, progress=False, alternatives={"camera": camera})
    failed = [e["episode"] for e in report["per_episode"] if not e["success"]]
    return {
        "env_id": env_id,
        "demos": n,
        "successes": report["successes"],
        "success_rate": report["success_rate"],
        "failed_episodes": failed,
        "chamfer_every": chamfer_every,
        "chamfer_m": report["chamfer_m"],
        "generation_seconds": seconds,
        "seconds": time.perf_counter() - t0,
        "commit": commit(),
        "machine_cores": os.cpu_count(),
    }


def _mm(v: float | None) -> str:
    return "n/a" if v is None else f"{1e3 * v:.1f}"


def _x(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def _change(plain: float | None, camera: float | None) -> str:
    if plain is None or camera is None or plain == 0:
        return "n/a"
    return f"{100 * (camera - plain) / plain:+.2f} %"


def goals(results: list[dict[str, Any]]) -> tuple[float, int, int]:
    """Camera-aware's mean Chamfer change, and the tasks meeting the success and the one-step-floor goals."""
    plain = [r["chamfer_m"]["all"]["synthetic"] for r in results]
    camera = [r["chamfer_m"]["all"]["camera"] for r in results]
    mean_change = sum((c - p) / p for p, c in zip(plain, camera, strict=True)) / max(len(results), 1)
    met_success = sum(r["success_rate"] >= GOAL_SUCCESS for r in results)
    met_floor = sum((r["chamfer_m"]["all"]["camera_over_one_step"] or 99) <= GOAL_ONE_STEP for r in results)
    return mean_change, met_success, met_floor


def summary(results: list[dict[str, Any]]) -> str:
    """The index entry's figures: success, Chamfer against the one-step floor, camera-aware's change."""
    mean_change, met_success, met_floor = goals(results)
    a = [r["chamfer_m"]["all"] for r in results]
    n = len(results)
    return (
        f"open-loop success {spread((100 * r['success_rate'] for r in results), '{:.1f}')} % over {n} tasks "
        f"(goal ≥ {100 * GOAL_SUCCESS:.0f} %: met on {met_success}/{n}); Chamfer plain "
        f"{spread((1e3 * x['synthetic'] for x in a), '{:.1f}')} mm, "
        f"{spread((x['synthetic_over_one_step'] for x in a), '{:.2f}')}x the one-step floor (camera-aware ≤ "
        f"{GOAL_ONE_STEP}x: met on {met_floor}/{n}); camera-aware {100 * mean_change:+.1f} % Chamfer on average "
        f"(goal ≤ -{100 * GOAL_REDUCTION:.0f} %)"
    )


def table(results: list[dict[str, Any]]) -> str:
    """The section body from the task files."""
    rows, stage_rows = [], []
    for r in results:
        a = r["chamfer_m"]["all"]
        larger = max(a["one_step_floor"] or 0.0, a["sampling_floor"] or 0.0)
        rows.append(
            f"| {r['env_id']} | {r['demos']} | {r['successes']}/{r['demos']} ({100 * r['success_rate']:.1f} %) | "
            f"{_mm(a['synthetic'])} | {_mm(a['camera'])} ({_change(a['synthetic'], a['camera'])}) | "
            f"{_mm(a['one_step_floor'])} | {_x(a['synthetic_over_one_step'])} | {_x(a['camera_over_one_step'])} | "
            f"{_mm(a['sampling_floor'])} ({a['sampling_floor_frames']}/{a['frames']}) | "
            f"{_x(a['synthetic'] / larger if larger else None)} | "
            f"{r['generation_seconds']['plain']:.0f} / {r['generation_seconds']['camera']:.0f} | {r['seconds']:.0f} |"
        )
        for stage, v in r["chamfer_m"].items():
            if stage == "all":
                continue
            stage_rows.append(
                f"| {r['env_id'].split('/')[-1]} | {stage} | {v['frames']} | {_mm(v['synthetic'])} | "
                f"{_mm(v['camera'])} | {_mm(v['one_step_floor'])} | {_x(v['synthetic_over_one_step'])} | "
                f"{_mm(v['sampling_floor'])} |"
            )
    mean_change, met_success, met_floor = goals(results)
    every = results[0]["chamfer_every"] if results else "?"
    return "\n".join(
        [
            "One source demo per task (expert, seed 0); demos generated at random targets over the generation "
            "range (seed 0), once with plain synthesis (the paper's segment-and-transform) and once camera-aware "
            '(`visibility="camera"`, same targets and actions); replayed open-loop in MuJoCo. Chamfer (mm) between '
            f"each synthetic cloud and the re-rendered one every {every} frames. Floors: **one-step** = Chamfer "
            "between the re-rendered clouds of consecutive frames of the same replay (how much the scene changes in "
            "one control step); **sampling** = two FPS draws of one render, only on frames whose crop holds more "
            "points than are sampled (frames where it is available / compared), n/a otherwise. Where the crop "
            "holds more points than are sampled, FPS of a moved scene picks other points than FPS of the real one, "
            "so the synthetic error cannot fall below the sampling floor; the column 'plain / larger floor' "
            "divides by the larger of the two floors. "
            f"Goals: open-loop success ≥ {100 * GOAL_SUCCESS:.0f} % (met on {met_success}/{len(results)} tasks); "
            f"camera-aware ≥ {100 * GOAL_REDUCTION:.0f} % lower Chamfer on average "
            f"(measured: {100 * mean_change:+.1f} %) "
            f"and ≤ {GOAL_ONE_STEP}x the one-step floor (met on {met_floor}/{len(results)} tasks).",
            "",
            "| env | demos | open-loop success | Chamfer plain | camera-aware (change) | one-step floor "
            "| plain / one-step | camera / one-step | sampling floor (frames) | plain / larger floor "
            "| generation s plain / camera | s |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            "By stage (mm):",
            "",
            "| task | stage | frames | plain | camera-aware | one-step floor | plain / one-step | sampling floor |",
            "|---|---|---|---|---|---|---|---|",
            *stage_rows,
        ]
    )


def report(env_ids: list[str]) -> None:
    """(Re)write the sections of its page (and their index entries) from the task files."""
    for backend, section in SECTIONS.items():
        ids = [e for e in env_ids if _backend(e) == backend and _result_path(e).exists()]
        if not ids:
            continue
        results = [json.loads(_result_path(e).read_text()) for e in ids]
        command = "python benchmarks/validation_figures.py --env " + " ".join(ids)
        write_section(section, command, table(results), page="validation_figures", summary=summary(results))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", nargs="*", default=sorted(TASKS) + sorted(ROBOSUITE_TASKS))
    parser.add_argument("--chamfer-every", type=int, default=2)
    parser.add_argument("--scale", type=float, default=1.0, help="fraction of the 100/200 demos (for quick runs)")
    parser.add_argument("--skip-done", action="store_true", help="keep tasks whose result file exists")
    parser.add_argument("--report-only", action="store_true", help="only rewrite the page from the result files")
    args = parser.parse_args()
    if args.scale <= 0 or args.chamfer_every < 0:
        parser.error("--scale must be positive and --chamfer-every non-negative")
    unknown = [e for e in args.env if e not in TASKS and e not in ROBOSUITE_TASKS]
    if unknown:
        parser.error(f"unknown env ids {unknown}")
    if not args.report_only:
        for env_id in args.env:
            if args.skip_done and _result_path(env_id).exists():
                continue
            result = measure(env_id, args.scale, args.chamfer_every)
            if args.scale == 1.0:  # only full runs are kept as the task's figures
                write_text_atomic(_result_path(env_id), json.dumps(result, indent=1))
            a = result["chamfer_m"]["all"]
            print(
                f"{env_id}: {result['successes']}/{result['demos']} open-loop; Chamfer plain {_mm(a['synthetic'])} "
                f"camera {_mm(a['camera'])} one-step {_mm(a['one_step_floor'])} mm; {result['seconds']:.0f} s",
                flush=True,
            )
    report(sorted(TASKS) + sorted(ROBOSUITE_TASKS))


if __name__ == "__main__":
    main()
