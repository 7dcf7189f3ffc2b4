"""Orientation extension (#14.1): open-loop validity of yawed DemoGen demos, per task.

For each task: one expert source demo (seed 0, yaw 0), ``--n`` demos generated from it with
the config's ``object_yaw`` set to every turnable object's whole ``yaw_limit`` (so the
targets turn the objects as far as their scenes allow, and move them over the generation
x-y range), replayed open-loop in the simulator (``validate.py``). A task none of whose
objects can turn (BoxLid) has no row. PickCube gets a second row at +-45 degrees: its cube
repeats every 90 degrees, so that range holds every distinct cube, and it is the range the
DP3 comparison trains on.

Writes ``benchmarks/results/orientation/validity.json`` and the section of ``benchmarks/results/orientation.md``.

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
from _results import spread, write_section  # noqa: E402
from simtable.core import QUICK_SET  # noqa: E402  (the quick table's overrides of the cpu preset)

import demogen_gym  # noqa: E402,F401
from demogen_gym.cli.generate import GenerateArgs, run_generation  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.envs.registry import ENVS, ids_of_backend, resolve  # noqa: E402
from demogen_gym.experts.collect import collect  # noqa: E402
from demogen_gym.geometry.pose import quat_multiply, quat_to_yaw  # noqa: E402
from demogen_gym.learning.validation import validate_dataset  # noqa: E402

OUT = Path(__file__).parent / "results" / "orientation" / "validity.json"
GOAL = 0.95


def _task(env_id: str):
    """The task record of any registered sim id (MetaWorld or robosuite)."""
    return resolve(ENVS[env_id].task)()


def yaw_table(env_id: str, override: list[float] | None = None) -> dict[str, list[float]]:
    """``object_yaw`` (degrees) covering each turnable object's whole ``yaw_limit`` (or ``override``)."""
    ws = _task(env_id).generation
    return {
        o.name: list(override) if override else [round(float(np.degrees(lo)), 6), round(float(np.degrees(hi)), 6)]
        for o in ws.objects
        for lo, hi in [o.yaw_limit]
        if hi - lo > 1e-9
    }


def grasp_lag(env_id: str, generated: Path) -> dict[str, dict[str, float]]:
    """How far the arm's EE orientation is from the commanded one at the grasp, by target yaw.

    Each episode is replayed open-loop up to its first frame with the gripper below 0.6
    open; the angle between the action's and the reached EE orientation there is binned by
    the first turnable object's |target yaw| (degrees): ``{bin: {"mean": , "max": , "n": }}``.
    """
    import gymnasium as gym

    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.geometry.pose import quat_to_matrix

    ds = load_dataset(generated)
    targets = zarr.open(str(generated), mode="r")[keys.META_TARGET_OBJECT_POSES][:]
    ws = _task(env_id).generation
    k = next(i for i, o in enumerate(ws.objects) if o.yaw_limit[1] - o.yaw_limit[0] > 1e-9)
    env = gym.make(env_id, workspace="generation", terminate_on_success=False).unwrapped
    env.render_observations = False
    bins: dict[str, list[float]] = {"0-45": [], "45-130": [], "130-180": []}
    try:
        for i in range(ds.num_episodes):
            ep = ds.episode(i)
            closed = np.flatnonzero(ep.agent_pos[:, 7] < 0.6)
            if not len(closed):
                continue
            poses = dict(zip(ds.info.object_names, targets[i].tolist(), strict=True))
            env.reset(seed=i, options={keys.OPT_OBJECT_POSES: poses, keys.OPT_CHECK_RANGE: False})
            for t in range(int(closed[0])):
                env.step(ep.action[t])
            g = int(closed[0])
            R = quat_to_matrix(ep.action[g][3:7]).T @ quat_to_matrix(env.ee_pose()[3:])
            angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
            yaw = abs(float(np.degrees(ws.objects[k].yaw_of(targets[i, k, 3:]))))
            bins["0-45" if yaw <= 45 else "45-130" if yaw <= 130 else "130-180"].append(angle)
    finally:
        env.close()
    return {b: {"mean": float(np.mean(v)), "max": float(np.max(v)), "n": len(v)} for b, v in bins.items() if v}


def run_row(
    env_id: str,
    object_yaw: dict[str, list[float]],
    n: int,
    work: Path,
    label: str,
    extra: dict | None = None,
    with_lag: bool = False,
) -> dict:
    """Collect (once), generate ``n`` yawed demos (``extra`` config keys too), validate them; the table's row."""
    name = env_id.split("/")[1].split("-")[0]
    src, gen = work / f"{name}_source.zarr", work / f"{name}_{label}.zarr"
    if not src.exists():
        collect(env_id, 1, 0, src, progress=False)
    t0 = time.perf_counter()
    config = {"object_yaw": object_yaw, **(extra or {})}
    run_generation(GenerateArgs(str(src), n, "random", seed=0, config=config), gen, progress=False)
    t1 = time.perf_counter()
    report = validate_dataset(gen, chamfer_every=10, progress=False)
    t2 = time.perf_counter()
    targets = zarr.open(str(gen), mode="r")[keys.META_TARGET_OBJECT_POSES][:]
    names = list(_task(env_id).object_names)
    ws = _task(env_id).generation
    yaws = {}
    for k, o in enumerate(ws.objects):
        if o.name in object_yaw:
            inv = np.asarray(o.nominal_quat) * np.array([1, -1, -1, -1])
            rel = np.degrees([quat_to_yaw(quat_multiply(q, inv)) for q in targets[:, k, 3:]])
            yaws[o.name] = [float(rel.min()), float(rel.max())]
    lag = grasp_lag(env_id, gen) if with_lag else None
    failed = [e["episode"] for e in report["per_episode"] if not e["success"]]
    chamfers = [e["chamfer_mean"] for e in report["per_episode"] if e["chamfer_mean"] is not None]
    return {
        "env_id": env_id,
        "label": label,
        "objects": names,
        "object_yaw_deg": object_yaw,
        "config": extra or {},
        "target_yaw_span_deg": yaws,
        "generated": n,
        "successes": report["successes"],
        "success_rate": report["success_rate"],
        "failed_episodes": failed,
        "chamfer_mean_mm": 1000 * float(np.mean(chamfers)) if chamfers else None,
        "grasp_orientation_lag_deg": lag,
        "generate_s": t1 - t0,
        "validate_s": t2 - t1,
    }


def picture(source: Path, generated: Path, out: Path, yaws_deg: tuple[float, ...] = (-40, -15, 15, 40)) -> None:
    """Top views of demos generated with yaw: the object at frame 0, then the grasp, synthetic and replayed.

    For each wanted yaw the episode whose (first) object's target yaw is nearest; the frame
    is the first whose gripper opening falls below 0.6 (the fingers on the object).
    """
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from demogen_gym.data.dataset import load_dataset

    ds = load_dataset(generated)
    targets = zarr.open(str(generated), mode="r")[keys.META_TARGET_OBJECT_POSES][:]
    names = ds.info.object_names
    env = gym.make(ds.info.env_id, workspace="generation", point_labels=True, terminate_on_success=False)
    fig, axes = plt.subplots(3, len(yaws_deg), figsize=(3.2 * len(yaws_deg), 9.6), squeeze=False)
    try:
        yaw_all = np.degrees(quat_to_yaw(targets[:, 0, 3:]))
        for col, want in enumerate(yaws_deg):
            i = int(np.argmin(np.abs(yaw_all - want)))
            ep = ds.episode(i)
            closed = np.flatnonzero(ep.agent_pos[:, 7] < 0.6)
            t = int(closed[0]) if len(closed) else ep.length // 2
            obs, _ = env.reset(
                seed=i,
                options={
                    keys.OPT_OBJECT_POSES: dict(zip(names, targets[i].tolist(), strict=True)),
                    keys.OPT_CHECK_RANGE: False,
                },
            )
            for step in range(t):
                obs, *_ = env.step(ep.action[step])
            centre = targets[i, 0, :2]
            panels = (
                # Frame 0: the turned object alone (the hand is still away); labels of the first frame.
                (ep.point_cloud[0], ep.first_frame_labels, "synthetic", 0, 0.05),
                (ep.point_cloud[t], None, "synthetic", t, 0.09),
                (obs[keys.POINT_CLOUD], obs.get(keys.POINT_LABELS), "simulator replay", t, 0.09),
            )
            for row, (cloud, labels, what, frame, half) in enumerate(panels):
                ax = axes[row, col]
                colours = np.where(np.asarray(labels) > 0, "tab:red", "tab:grey") if labels is not None else "k"
                ax.scatter(cloud[:, 0], cloud[:, 1], s=3, c=colours)
                ax.set_xlim(centre[0] - half, centre[0] + half)
                ax.set_ylim(centre[1] - half, centre[1] + half)
                ax.set_aspect("equal")
                ax.set_title(f"{what}, target yaw {yaw_all[i]:+.0f} deg, frame {frame}", fontsize=8)
        fig.suptitle(f"{ds.info.env_id}: demos generated from one yaw-0 source with object_yaw (top views)")
        fig.tight_layout()
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
    finally:
        env.close()
        plt.close(fig)


POLICY_OUT = Path(__file__).parent / "results" / "orientation" / "dp3_yaw_offsets.json"


def _policy_out(env_id: str) -> Path:
    """The JSON of the DP3 stage on one task (PickCube keeps its first file name)."""
    name = env_id.split("/")[1].split("-")[0]
    return POLICY_OUT if name == "PickCube" else POLICY_OUT.with_name(f"{POLICY_OUT.stem}_{name}.json")


def policy_stage(
    work: Path,
    n: int,
    pairs: int,
    episodes: int,
    offsets: list[float],
    env_id: str = "DemoGen/PickCube-v0",
    yaw: tuple[float, float] = (-45.0, 45.0),
) -> dict:
    """DP3 (cpu preset, the quick table's settings) on DemoGen data without vs with yaw.

    On PickCube with +-45 degrees (every distinct cube) by default; ``env_id`` and ``yaw`` pick
    another task and range (HandlePress: its toaster's +-30, where an unrotated press misses;
    see :func:`unrotated_replay`).

    Each step is skipped when its output exists (a rerun resumes): the source (seed 0),
    ``n`` generated demos per set (random targets, seed 0), their open-loop successes
    (``validate.py --keep-successful``), ``train.py`` (``pairs`` obs-action pairs, seed 0,
    lr 1e-3 and 50 warm-up steps) and ``evaluate.py --yaw-offsets`` over ``episodes``
    evaluation configurations (seed 0) per offset (``eval_<name>.json``: the CLI's report is
    the same, ``evaluate.py --env DemoGen/PickCube-v0 --policy RUN/ckpt.pt --episodes E
    --seed 0 --yaw-offsets 0 45 90 135 --report ...``).
    """
    from demogen_gym.cli.train import main as train_main
    from demogen_gym.learning.evaluation import EvalReport, evaluate
    from demogen_gym.learning.evaluation_protocols import YawOffsets

    if env_id != "DemoGen/PickCube-v0":  # PickCube's files stay where its first run left them
        work = work / env_id.split("/")[1].split("-")[0]
        work.mkdir(parents=True, exist_ok=True)
    src = work / "src_pick.zarr"
    if not src.exists():
        collect(env_id, 1, 0, src, progress=False)
    out: dict = {"env_id": env_id, "n": n, "pairs": pairs, "episodes": episodes, "offsets": offsets, "runs": {}}
    datasets = {"noyaw": None, f"yaw{yaw[1]:g}": {"object_yaw": [float(yaw[0]), float(yaw[1])]}}
    for name, config in datasets.items():
        gen, ok, run = work / f"gen_{name}.zarr", work / f"ok_{name}.zarr", work / "runs" / name
        if not gen.exists():
            run_generation(GenerateArgs(str(src), n, "random", seed=0, config=config), gen, progress=False)
        if not ok.exists():
            validate_dataset(gen, chamfer_every=0, keep_successful=ok, progress=False)
        if not (run / "train_log.json").exists():
            train_main(
                [
                    *("--dataset", str(ok), "--config", "cpu", "--obs-action-pairs", str(pairs), "--seed", "0"),
                    *[x for o in QUICK_SET for x in ("--set", o)],
                    *("--out", str(run), "--no-progress"),
                ]
            )
        report_path = work / f"eval_{name}.json"  # what evaluate.py --report writes, reread on a rerun
        if report_path.exists():
            report = EvalReport.from_json(json.loads(report_path.read_text()))
        else:
            report = evaluate(
                env_id,
                str(run / "ckpt.pt"),
                episodes=episodes,
                seed=0,
                protocols=[YawOffsets(offsets)],
                report=report_path,
                progress=False,
            )
        kept = zarr.open(str(ok), mode="r")[keys.META_EPISODE_ENDS].shape[0]
        out["runs"][name] = {
            "object_yaw_deg": (config or {}).get("object_yaw"),
            "kept_demos": int(kept),
            "success_by_yaw_offset": report.success_by_tag.get("yaw_offset", {}),
            "success_rate": report.success_rate,
            "eval_seconds": report.seconds,
        }
        print(f"{name}: {out['runs'][name]}", flush=True)
    return out


def write_policy_section(out: dict | None, command: str) -> None:
    """The JSON of :func:`policy_stage` (``out``; None: none new) and the section of its page from every task's."""
    if out is not None:
        path = _policy_out(out["env_id"])
        path.parent.mkdir(parents=True, exist_ok=True)
        out["command"] = command
        path.write_text(json.dumps(out, indent=1))
    parts, entries = [], []
    for path in sorted(POLICY_OUT.parent.glob(f"{POLICY_OUT.stem}*.json")):
        r_out = json.loads(path.read_text())
        offs = [str(float(o)) for o in r_out["offsets"]]
        lines = [f"**{r_out['env_id']}** (`{r_out.get('command', command)}`)", ""]
        lines.append("| training data | kept demos | " + " | ".join(f"yaw {float(o):+g} deg" for o in offs) + " |")
        lines.append("|---|---|" + "---|" * len(offs))
        for r in r_out["runs"].values():
            label = "DemoGen, no yaw" if r["object_yaw_deg"] is None else f"DemoGen, object_yaw {r['object_yaw_deg']}"
            rates = [r["success_by_yaw_offset"].get(o) for o in offs]
            cells = " | ".join("n/a" if v is None else f"{100 * v:.0f} %" for v in rates)
            lines.append(f"| {label} | {r['kept_demos']} | {cells} |")
            done = [100 * v for v in rates if v is not None]
            if done:
                task = r_out["env_id"].split("/")[1].split("-")[0]
                entries.append(f"{task} {label.removeprefix('DemoGen, ')} {spread(done)} %")
        parts.append(
            "\n".join(lines) + f"\n\n{r_out['n']} generated demos per set, {r_out['pairs']} obs-action pairs, "
            f"{r_out['episodes']} evaluation configurations per offset."
        )
    body = (
        "One seed-0 source per task (yaw 0), DemoGen demos generated from it without and with `object_yaw` "
        "(the open-loop successes kept), DP3 `cpu` preset with the quick table's overrides (lr 1e-3, 50 warm-up "
        "steps), seed 0; `evaluate.py --yaw-offsets`: each object turned by the offset from its planned yaw "
        "(PickCube's cube repeats every 90 degrees: +90 looks like 0, +135 like +45).\n\n" + "\n\n".join(parts)
    )
    write_section(
        "Orientation: DP3 with and without yaw augmentation",
        "python benchmarks/orientation.py --policy [--policy-env ID --policy-yaw LO HI] (each task: its command below)",
        body,
        page="orientation",
        summary="success over the evaluated yaw offsets: " + "; ".join(entries) + " (one seed)",
    )


REPLAY_OUT = Path(__file__).parent / "results" / "orientation" / "unrotated_replay.json"


def unrotated_replay(env_id: str, n: int, offsets: list[float], work: Path) -> dict:
    """Does the task need a turned skill? Unrotated DemoGen demos replayed with the object turned.

    ``n`` plain DemoGen demos (no ``object_yaw``) from one seed-0 source, each replayed open-loop
    with its first object turned about z by each offset (``check_range=False``: beyond the
    evaluation range's yaw). Where they still succeed, the task does not need the skill turned
    with the object, and yaw augmentation can only add variety the policy must fit.
    """
    import gymnasium as gym

    from demogen_gym.data.dataset import load_dataset

    name = env_id.split("/")[1].split("-")[0]
    folder = work / "unrotated" / name
    folder.mkdir(parents=True, exist_ok=True)
    src, gen = folder / "src.zarr", folder / f"gen_{n}.zarr"
    if not src.exists():
        collect(env_id, 1, 0, src, progress=False)
    if not gen.exists():
        run_generation(GenerateArgs(str(src), n, "random", seed=0), gen, progress=False)
    ds = load_dataset(gen)
    env = gym.make(env_id, workspace="generation", terminate_on_success=False).unwrapped
    env.render_observations = False
    obj = env.object_names[0]
    lo, hi = env.workspace.range_of(obj).yaw_limit
    wins: dict[str, int] = {}
    try:
        for deg in offsets:
            if not lo - 1e-9 <= np.radians(deg) <= hi + 1e-9:
                print(f"{env_id}: {deg:+g} deg is beyond {obj}'s yaw_limit, skipped", flush=True)
                continue
            half = np.radians(deg) / 2
            turn = np.array([np.cos(half), 0.0, 0.0, np.sin(half)])
            won = 0
            for i in range(ds.num_episodes):
                ep = ds.episode(i)
                target = np.array(ep.extras[keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]], float)
                poses = {nm: target[k].tolist() for k, nm in enumerate(env.object_names)}
                poses[obj] = [*target[0, :3], *quat_multiply(turn, target[0, 3:])]
                env.reset(seed=i, options={keys.OPT_OBJECT_POSES: poses, keys.OPT_CHECK_RANGE: False})
                won += any(env.step(a)[4][keys.IS_SUCCESS] for a in ep.action)
            wins[f"{deg:g}"] = int(won)
            print(f"{env_id} {obj} turned {deg:+g} deg: {won}/{ds.num_episodes} unrotated demos succeed", flush=True)
    finally:
        env.close()
    return {"env_id": env_id, "object": obj, "demos": ds.num_episodes, "successes_by_offset": wins}


def write_replay_section(rows: list[dict], command: str) -> None:
    """The JSON (rows of other tasks kept) and the section of its page of :func:`unrotated_replay`."""
    old = json.loads(REPLAY_OUT.read_text()) if REPLAY_OUT.exists() else {"rows": []}
    new = {r["env_id"] for r in rows}
    rows = [r for r in old["rows"] if r["env_id"] not in new] + rows
    REPLAY_OUT.parent.mkdir(parents=True, exist_ok=True)
    REPLAY_OUT.write_text(json.dumps({"rows": rows, "command": command}, indent=1))
    lines = ["| task | object | offsets (deg): unrotated demos that succeed |", "|---|---|---|"]
    for r in rows:
        cells = ", ".join(f"{float(k):+g}: {v}/{r['demos']}" for k, v in r["successes_by_offset"].items())
        lines.append(f"| {r['env_id']} | {r['object']} | {cells} |")
    body = (
        "Plain DemoGen demos (no `object_yaw`: the skill keeps the source's orientation) replayed open-loop with "
        "the object turned about z by each offset. Where they succeed, the task does not need its skill turned "
        "with the object (PickCube: the open fingers close on a turned cube and square it), so yaw augmentation "
        "cannot add a skill the policy lacks; where they fail (HandlePress beyond +-15 deg: the handle leaves the "
        "unturned press), it can.\n\n" + "\n".join(lines)
    )
    key = "; ".join(
        f"{r['env_id'].split('/')[1].split('-')[0]} "
        + ", ".join(f"{float(k):+g}: {v}" for k, v in r["successes_by_offset"].items())
        + f" of {r['demos']}"
        for r in rows
    )
    key = f"unrotated demos that succeed with the object turned by each offset (deg): {key}"
    write_section("Orientation: does the task need a turned skill", command, body, page="orientation", summary=key)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", type=int, default=50, help="generated demos per task")
    parser.add_argument("--env", nargs="+", default=None, help="task ids (default: every MetaWorld task)")
    parser.add_argument("--work", default="outputs/orientation", help="folder for the source and generated zarrs")
    parser.add_argument("--no-write", action="store_true", help="print only (no JSON, no page)")
    parser.add_argument(
        "--object-yaw",
        nargs=2,
        type=float,
        default=None,
        metavar=("LO", "HI"),
        help="degrees for every turnable object instead of its whole yaw_limit (rows are added to the JSON)",
    )
    parser.add_argument(
        "--grasp-lag",
        action="store_true",
        help="also replay each demo to its grasp and record the EE orientation error there, by target yaw",
    )
    parser.add_argument(
        "--settle-steps",
        type=int,
        default=None,
        help="the generation config's settle_steps (default: the library's): time for the arm to finish a large turn",
    )
    parser.add_argument(
        "--picture",
        nargs=3,
        metavar=("SOURCE", "GENERATED", "PNG"),
        default=None,
        help="only draw the grasp of yawed demos of GENERATED (synthetic vs replay) to PNG",
    )
    parser.add_argument(
        "--policy",
        action="store_true",
        help="run the DP3 stage (PickCube, with vs without yaw; resumes from the outputs in --work) instead",
    )
    parser.add_argument("--pairs", type=int, default=30_000, help="DP3 training budget (obs-action pairs)")
    parser.add_argument("--episodes", type=int, default=20, help="evaluation configurations per yaw offset")
    parser.add_argument("--offsets", type=float, nargs="+", default=[0.0, 45.0, 90.0, 135.0])
    parser.add_argument("--policy-env", default="DemoGen/PickCube-v0", help="the DP3 stage's task")
    parser.add_argument(
        "--policy-yaw", nargs=2, type=float, default=[-45.0, 45.0], metavar=("LO", "HI"), help="its object_yaw"
    )
    parser.add_argument(
        "--unrotated-replay",
        action="store_true",
        help="replay unrotated demos with the object turned by each --offsets, per --env (instead)",
    )
    a = parser.parse_args(argv)
    if a.unrotated_replay:
        rows = [unrotated_replay(e, a.n, a.offsets, Path(a.work)) for e in a.env or ["DemoGen/PickCube-v0"]]
        if not a.no_write:
            write_replay_section(rows, "python benchmarks/orientation.py " + " ".join(argv or sys.argv[1:]))
        return 0
    if a.policy:
        out = policy_stage(Path(a.work), a.n, a.pairs, a.episodes, a.offsets, a.policy_env, tuple(a.policy_yaw))
        if not a.no_write:
            command = (
                f"python benchmarks/orientation.py --policy --policy-env {a.policy_env} --policy-yaw "
                f"{' '.join(f'{y:g}' for y in a.policy_yaw)} --n {a.n} --pairs {a.pairs} --episodes {a.episodes} "
                f"--offsets {' '.join(f'{o:g}' for o in a.offsets)}"
            )
            write_policy_section(out, command)
        return 0
    if a.picture:
        picture(Path(a.picture[0]), Path(a.picture[1]), Path(a.picture[2]))
        return 0
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    rows, fixed = [], []
    for env_id in a.env or ids_of_backend("metaworld"):
        table = yaw_table(env_id, a.object_yaw)
        if not table:
            fixed.append(env_id)
            print(f"{env_id}: no object can turn, no row")
            continue
        extra = {} if a.settle_steps is None else {"settle_steps": a.settle_steps}
        label = "limit" if a.object_yaw is None else f"{a.object_yaw[0]:g}_{a.object_yaw[1]:g}"
        plans = [(label + ("" if a.settle_steps is None else f"_settle{a.settle_steps}"), table)]
        if env_id == "DemoGen/PickCube-v0" and a.object_yaw is None and a.settle_steps is None:
            plans.append(("pm45", {"cube": [-45.0, 45.0]}))
        for label, object_yaw in plans:
            row = run_row(env_id, object_yaw, a.n, work, label, extra, a.grasp_lag)
            row["command"] = "python benchmarks/orientation.py " + " ".join(argv if argv is not None else sys.argv[1:])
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
    # Rows of other tasks or ranges already measured are kept (one JSON for every run).
    old = json.loads(OUT.read_text()) if OUT.exists() else {"rows": [], "no_turnable_object": []}

    def key(r: dict) -> tuple[str, str]:
        return r["env_id"], json.dumps([r["object_yaw_deg"], r.get("config", {})], sort_keys=True)

    new_keys = {key(r) for r in rows}
    kept = [r for r in old["rows"] if key(r) not in new_keys]
    rows = kept + rows
    fixed = sorted(set(old.get("no_turnable_object", [])) | set(fixed))
    OUT.write_text(json.dumps({"n": a.n, "goal": GOAL, "rows": rows, "no_turnable_object": fixed}, indent=1))
    lines = [
        "| task | object_yaw (deg) | other config | open-loop success | Chamfer (mm, every 10th frame) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        yaw = ", ".join(f"{k} {v[0]:g}..{v[1]:g}" for k, v in r["object_yaw_deg"].items())
        ok = "" if r["success_rate"] >= GOAL else " (below the 95 % goal)"
        other = ", ".join(f"{k} = {v}" for k, v in r.get("config", {}).items())
        lines.append(
            f"| {r['env_id'].split('/')[1]} | {yaw} | {other} "
            f"| {r['successes']}/{r['generated']} "
            f"({100 * r['success_rate']:.1f} %){ok} | {r['chamfer_mean_mm']:.1f} |"
        )
    body = (
        f"One seed-0 source per task (yaw 0), {a.n} random targets over the generation x-y range with "
        "`object_yaw` = every turnable object's whole `yaw_limit` (or the range in the row), replayed open-loop "
        "(`validate.py`); each row's command is in the JSON. "
        f"No row (no object can turn): {', '.join(e.split('/')[1] for e in fixed) or 'none'}.\n\n" + "\n".join(lines)
    )
    command = "python benchmarks/orientation.py --n 50 [--env ID ...] [--object-yaw LO HI] [--settle-steps K]"
    below = [r for r in rows if r["success_rate"] < GOAL]
    key = f"{len(rows) - len(below)} of {len(rows)} task / yaw-range rows succeed open-loop ≥ {100 * GOAL:.0f} %" + (
        "; below: "
        + ", ".join(
            f"{r['env_id'].split('/')[1].split('-')[0]} "
            + "/".join(f"{v[0]:g}..{v[1]:g}" for v in r["object_yaw_deg"].values())
            + "".join(f" {k} = {v}" for k, v in r.get("config", {}).items())
            + f" {100 * r['success_rate']:.0f} %"
            for r in below
        )
        if below
        else ""
    )
    write_section("Orientation: validity of yawed demos", command, body, page="orientation", summary=key)
    return 0


if __name__ == "__main__":
    sys.exit(main())
