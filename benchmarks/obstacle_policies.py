"""DP3 trained on obstacle-augmented vs plain DemoGen data, evaluated with the obstacle present and absent.

Takes the two datasets ``benchmarks/obstacles.py`` writes for a task (``obstacle.zarr``: motions
planned around the obstacle, its points fused into the clouds; ``plain.zarr``: the same targets,
plain DemoGen), trains DP3 on each and on both together (``mixed``: a policy that has seen the
scene with and without the obstacle) (``scripts/train.py``, preset ``cpu``, the same obs-action
pair budget and seed) and evaluates both policies on the same evaluation configurations
(``scripts/evaluate.py --episodes E --seed 0``) with the obstacle in the simulation
(``--obstacles``: success, and contacts of the robot or an object with it) and without it.
Writes ``benchmarks/results/obstacles/<task>_policies.json`` and a section of obstacles.py's page.

Usage: python benchmarks/obstacle_policies.py --data-dir /tmp/demogen_obstacles/PickCube [--pairs 30000]
    [--episodes 20] [--env DemoGen/PickCube-v0] [--arms obstacle plain mixed]

``--arms`` runs only those settings and keeps the other settings' figures already in the JSON;
``--report-only`` rewrites the section from the JSON. ``--phantom`` evaluates the trained
policies once more with the obstacle seen but not solid (its geoms rendered, their collisions
off): a policy that succeeds then and fails without the obstacle fails on what it sees, not on
what it meets.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import commit, write_section  # noqa: E402
from benchmarks.simtable.core import QUICK_SET  # noqa: E402  (the quick table's overrides of the cpu preset)
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import load_dataset  # noqa: E402
from demogen_gym.envs.obstacle_geoms import ContactCounter  # noqa: E402
from demogen_gym.learning.evaluation_protocols import ObstacleCourse  # noqa: E402

SECTION = "Obstacle augmentation: DP3 with and without the obstacle"
ARMS = ("obstacle", "plain", "mixed")
"""Training data per setting: the obstacle-augmented demos, the plain ones, both together."""
ARM_DATA = {"obstacle": ("obstacle",), "plain": ("plain",), "mixed": ("obstacle", "plain")}
ARM_LABELS = {
    "obstacle": "obstacle-augmented DemoGen",
    "plain": "plain DemoGen",
    "mixed": "both together",
}
ROOT = Path(__file__).resolve().parents[1]


def _run_all(cmds: list[list[str]]) -> None:
    """Run the commands side by side; raise if any fails."""
    for cmd in cmds:
        print("+", " ".join(cmd), flush=True)
    procs = [subprocess.Popen(cmd, cwd=ROOT) for cmd in cmds]
    codes = [p.wait() for p in procs]
    if any(codes):
        raise SystemExit(f"commands failed with exit codes {codes}")


class PhantomObstacles(ObstacleCourse):
    """The obstacles rendered in every cloud, but not solid: their geoms collide with nothing."""

    name = "phantom_obstacles"

    def on_reset(self, env: Any, episode: Any, obs: Any) -> None:
        """Turn the obstacle geoms' collisions off (the model is the env's: once per episode is cheap)."""
        super().on_reset(env, episode, obs)
        model = env.unwrapped.model
        ids = ContactCounter(model).geom_ids
        model.geom_contype[ids] = 0
        model.geom_conaffinity[ids] = 0


def phantom(data: Path, env_id: str, episodes: int, out: Path) -> None:
    """Evaluate every trained arm in ``data`` with the obstacle seen but not solid; add the figures to ``out``."""
    from demogen_gym.learning.evaluation import evaluate

    result = json.loads(out.read_text())
    for arm in ARMS:
        ckpt = data / f"dp3_{arm}" / "ckpt.pt"
        if not ckpt.exists():
            continue
        report = evaluate(
            env_id,
            str(ckpt),
            episodes=episodes,
            seed=0,
            protocols=[PhantomObstacles(str(data / "obstacles.json"))],
            report=data / f"dp3_{arm}" / "eval_phantom.json",
            progress=False,
        )
        result[f"{arm}_phantom"] = {"success_rate": report.success_rate}
        print(f"{arm}: obstacle seen, not solid: {100 * report.success_rate:.0f} %", flush=True)
    out.write_text(json.dumps(result, indent=2) + "\n")


def _obstacle_summary(report: dict[str, Any]) -> dict[str, Any] | None:
    """The obstacle protocol's summary of an evaluation report (mean contacts, avoided episodes), if any."""
    return report.get("protocols", {}).get("obstacles")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", required=True, help="folder with obstacle.zarr and plain.zarr")
    parser.add_argument("--env", default="DemoGen/PickCube-v0")
    parser.add_argument("--pairs", type=int, default=30_000, help="training budget (obs-action pairs)")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS), help="settings to (re)run")
    parser.add_argument("--report-only", action="store_true", help="rewrite the section from the JSON")
    parser.add_argument("--phantom", action="store_true", help="evaluate the trained arms with the obstacle not solid")
    a = parser.parse_args()
    name = a.env.split("/")[1].split("-")[0]
    out = ROOT / "benchmarks" / "results" / "obstacles" / f"{name}_policies.json"
    if a.phantom:
        phantom(Path(a.data_dir), a.env, a.episodes, out)
    if a.report_only or a.phantom:
        write_report(json.loads(out.read_text()))
        return
    data = Path(a.data_dir)
    py = sys.executable
    obstacles_file = data / "obstacles.json"
    obstacles_file.write_text(json.dumps(load_dataset(data / "obstacle.zarr").attrs[keys.ATTR_OBSTACLES]))
    result: dict[str, Any] = json.loads(out.read_text()) if out.exists() else {}
    if result and (result.get("env_id"), result.get("pairs"), result.get("episodes")) != (a.env, a.pairs, a.episodes):
        result = {}  # another protocol: the earlier settings' figures are not comparable
    if result and result.get("overrides") != list(QUICK_SET):
        result = {}  # trained with other settings: not comparable
    result.update({"env_id": a.env, "pairs": a.pairs, "episodes": a.episodes, "commit": commit()})
    result["overrides"] = list(QUICK_SET)
    result["obstacles"] = json.loads(obstacles_file.read_text())
    result["demos"] = {d: load_dataset(data / f"{d}.zarr").num_episodes for d in ("obstacle", "plain")}
    # The two trainings, then the four evaluations, run side by side (a training killed
    # part-way resumes from its last checkpoint when the script is run again).
    arms = tuple(a.arms)
    t0 = time.perf_counter()
    # A finished training is reused (train.py refuses to overwrite one without --overwrite).
    todo = [arm for arm in arms if not (data / f"dp3_{arm}" / "train_log.json").is_file()]
    _run_all(
        [[py, "scripts/train.py", *[x for d in ARM_DATA[arm] for x in ("--dataset", str(data / f"{d}.zarr"))],
          "--config", "cpu", *[x for o in QUICK_SET for x in ("--set", o)],
          "--obs-action-pairs", str(a.pairs), "--seed", "0", "--out", str(data / f"dp3_{arm}"), "--no-progress"]
         for arm in todo]
    )  # fmt: skip
    result[f"train_s_{'_'.join(arms)}"] = time.perf_counter() - t0
    conditions = (("with_obstacle", ["--obstacles", str(obstacles_file)]), ("without_obstacle", []))
    _run_all(
        [[py, "scripts/evaluate.py", "--env", a.env, "--policy", str(data / f"dp3_{arm}" / "ckpt.pt"), "--episodes",
          str(a.episodes), "--seed", "0", "--report", str(data / f"dp3_{arm}" / f"eval_{where}.json"),
          "--no-progress", "--overwrite", *extra]
         for arm in arms for where, extra in conditions]
    )  # fmt: skip
    for arm in arms:
        for where, _ in conditions:
            r = json.loads((data / f"dp3_{arm}" / f"eval_{where}.json").read_text())
            result[f"{arm}_{where}"] = {"success_rate": r["success_rate"], "obstacles": _obstacle_summary(r)}
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    write_report(result)


def write_report(result: dict[str, Any]) -> None:
    """The section (on obstacles.py's page), from the JSON ``main`` writes."""
    episodes = result["episodes"]
    demos = result.get("demos", {"obstacle": 100, "plain": 100})  # before the key: the 100-demo run
    n_demos = {arm: sum(demos[d] for d in ARM_DATA[arm]) for arm in ARMS}
    rows, parts = [], []
    for arm in ARMS:
        if f"{arm}_with_obstacle" not in result:
            continue
        label = f"{ARM_LABELS[arm]} ({n_demos[arm]} demos)"
        w, wo = result[f"{arm}_with_obstacle"], result[f"{arm}_without_obstacle"]
        o = w["obstacles"] or {}
        ph = result.get(f"{arm}_phantom")
        parts.append(f"{ARM_LABELS[arm]} {100 * w['success_rate']:.0f} % / {100 * wo['success_rate']:.0f} %")
        rows.append(
            f"| {label} | {100 * w['success_rate']:.0f} % | {o.get('avoided')}/{episodes} | "
            f"{100 * (o.get('success_without_contact') or 0):.0f} % | {100 * wo['success_rate']:.0f} % | "
            + ("…" if ph is None else f"{100 * ph['success_rate']:.0f} %")
            + " |"
        )
    body = (
        f"{result['env_id']}, DP3 preset `cpu` (overrides {', '.join(result.get('overrides', [])) or 'none'}), "
        f"{result['pairs']} obs-action pairs, training seed 0, on the two "
        f"datasets of the section above ({demos['obstacle']} obstacle-augmented, {demos['plain']} plain demos, and "
        f"on both together); {episodes} evaluation episodes (configuration seed 0) per column. Avoided: episodes "
        "without any contact of the robot or an object with the obstacle (the paper: 22/25). Seen, not solid "
        "(`--phantom`): the obstacle rendered in the clouds, its collisions off. One training seed: a first "
        "reading, not a table.\n\n| training data | success, obstacle present | avoided | success without "
        "contact | success, obstacle absent | success, obstacle seen, not solid |\n|---|---|---|---|---|---|\n"
        + "\n".join(rows)
    )
    command = "python benchmarks/obstacle_policies.py --data-dir DIR"
    command += f" --env {result['env_id']} --pairs {result['pairs']}"
    key = "success with the obstacle present / absent: " + "; ".join(parts) + " (one seed)"
    write_section(SECTION, f"{command} --episodes {episodes}", body, page="obstacles", summary=key)


if __name__ == "__main__":
    main()
