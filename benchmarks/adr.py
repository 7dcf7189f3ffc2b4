r"""Disturbance resistance (ADR) figures: validity of disturbed demos, and DP3 under disturbance.

Two stages, each running the project's own commands (collect, generate, validate, train,
evaluate) in a work folder and writing a small JSON under ``benchmarks/results/adr/`` and a
section of its page ``benchmarks/results/adr.md`` (and its entry in ``benchmarks/RESULTS.md``):

* ``validity``: per task, one source demo (expert, reset seed 0), ``--n`` ADR demos from it
  (the ``[adr]`` table below), replayed open-loop in the sim with every stored disturbance
  re-created by ``move_object`` (``validate.py``): the share that succeeds;
* ``policy``: on one task, plain DemoGen and DemoGen + ADR data from the same source (same
  targets; ADR disturbed up to the grasp, and ADR disturbed on through the skill, the cube
  also taken out of the gripper: ``span = "skill"``), each validated and only successes kept,
  DP3 trained on each (the ``cpu`` preset of the quick table, the same budget of obs-action
  pairs), evaluated with ``evaluate.py --disturb 2`` (the paper's protocol) and without
  disturbance. A finished training (``train_log.json`` beside its checkpoint) is reused;
  the evaluations always run again, so every setting's figures come from one evaluation code.

Example:
    python benchmarks/adr.py validity --tasks PickCube ButtonSmall --n 100
    python benchmarks/adr.py policy --task PickCube --n 300 --budget 30000 --episodes 20
    python benchmarks/adr.py picture   # docs/images/adr_pick_cube.png
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from _results import write_section  # noqa: E402
from simtable.core import QUICK_SET  # noqa: E402  (the quick table's overrides of the cpu preset)

RESULTS_DIR = ROOT / "benchmarks" / "results" / "adr"
TASKS = {
    "PickCube": "DemoGen/PickCube-v0",
    "ButtonSmall": "DemoGen/ButtonSmall-v0",
    "HandlePress": "DemoGen/HandlePress-v0",
}
ADR = {"disturbances": 2, "radius": 0.05, "window": [0.05, 1.0], "hold_steps": 3}
"""The ``[adr]`` table of the validity figures and the ``adr`` setting: two displacements of 2.5-5 cm
per demo, anywhere from the approach's start up to the grasp, each followed by a 3-step hold."""
ADR_TABLES = {"adr": ADR, "adr_skill": {**ADR, "span": "skill"}}
"""The ``[adr]`` table of each ADR setting of the policy stage; ``adr_skill`` disturbs on through
the first skill (the cube also taken out of the closed gripper, then grasped again)."""
SETTINGS = ("demogen", "adr", "adr_skill")
LABELS = {
    "demogen": "DemoGen",
    "adr": "DemoGen + ADR (up to the grasp)",
    "adr_skill": "DemoGen + ADR (through the skill)",
}


def _run(args: list[str], log: Path) -> None:
    """Run a project command (``scripts/<name>.py ...``), its output to ``log``; fail loudly."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with log.open("a") as out:
        out.write(f"$ {' '.join(args)}\n")
        out.flush()
        done = subprocess.run([sys.executable, *args], cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env)
    if done.returncode:
        raise SystemExit(f"{args[0]} failed (exit {done.returncode}); see {log}")


def _source(task: str, work: Path, log: Path) -> Path:
    path = work / f"{task}_source.zarr"
    if not path.exists():
        _run(["scripts/collect.py", "--env", TASKS[task], "--episodes", "1", "--seed", "0", "--out", str(path)], log)
    return path


def _generate(source: Path, out: Path, n: int, adr: bool | dict[str, Any], log: Path) -> Path:
    """``n`` demos at the seed-0 random targets; ADR ones (``ADR``, or the table given) when ``adr``.

    The targets are the same either way.
    """
    args = ["scripts/generate.py", "--source", str(source), "--n", str(n), "--seed", "0", "--out", str(out)]
    if adr:
        config = out.with_suffix(".json")
        config.write_text(json.dumps({"adr": ADR if adr is True else adr}))
        args += ["--config", str(config)]
    _run([*args, "--commit-seconds", "5"], log)
    return out


def _validate(dataset: Path, log: Path, keep: Path | None = None) -> dict[str, Any]:
    report = dataset.with_suffix(".report.json")
    args = ["scripts/validate.py", "--dataset", str(dataset), "--report", str(report), "--chamfer-every", "0"]
    args.append("--overwrite")  # the report (and the kept dataset) of an earlier run are made again
    if keep is not None:
        args += ["--keep-successful", str(keep)]
    _run(args, log)
    return json.loads(report.read_text())


WRITE = True
"""False (``--no-write``): a smoke run that leaves the committed figures alone."""


def _write(name: str, value: dict[str, Any]) -> Path | None:
    if not WRITE:
        return None
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / name
    path.write_text(json.dumps(value, indent=1) + "\n")
    return path


def validity(tasks: list[str], n: int, work: Path) -> dict[str, Any]:
    """Open-loop success of ``n`` ADR demos per task, disturbances re-created in the sim."""
    log = work / "validity.log"
    rows = {}
    for task in tasks:
        t0 = time.perf_counter()
        source = _source(task, work, log)
        data = _generate(source, work / f"{task}_adr_{n}.zarr", n, adr=True, log=log)
        report = _validate(data, log)
        per = report["per_episode"]
        rows[task] = {
            "demos": report["episodes"],
            "successes": report["successes"],
            "success_rate": report["success_rate"],
            "disturbed_episodes": report["disturbed_episodes"],
            "disturbances": int(sum(e["disturbances"] for e in per)),
            "mean_steps": sum(e["steps"] for e in per) / max(len(per), 1),
            "seconds": time.perf_counter() - t0,
        }
    # Tasks measured before with the same settings are kept (one task can be added at a time).
    stored = RESULTS_DIR / "validity.json"
    previous = json.loads(stored.read_text()) if stored.exists() else {}
    if previous.get("adr") == ADR and previous.get("n") == n:
        rows = {**{t: r for t, r in previous["tasks"].items() if t not in rows}, **rows}
    tasks = list(rows)
    result = {"adr": ADR, "n": n, "tasks": rows}
    _write("validity.json", result)
    lines = [
        f"ADR demos from one source demo (expert, reset seed 0), `[adr]` = `{json.dumps(ADR)}`, replayed open-loop "
        "with every stored disturbance re-created by `move_object` (goal >= 95 %):",
        "",
        "| task | demos | disturbed | disturbances | succeed open-loop | mean length (steps) |",
        "|---|---|---|---|---|---|",
    ]
    for task, r in rows.items():
        lines.append(
            f"| {task} | {r['demos']} | {r['disturbed_episodes']} | {r['disturbances']} | "
            f"{r['successes']}/{r['demos']} ({100 * r['success_rate']:.1f} %) | {r['mean_steps']:.1f} |"
        )
    command = f"python benchmarks/adr.py validity --tasks {' '.join(tasks)} --n {n}"
    if WRITE:
        key = ", ".join(f"{t} {r['successes']}/{r['demos']}" for t, r in rows.items())
        write_section(
            "Disturbance resistance (ADR): validity of disturbed demos",
            command,
            "\n".join(lines),
            page="adr",
            summary=f"disturbed demos that succeed open-loop: {key} (goal ≥ 95 %)",
        )
    return result


def policy(
    task: str,
    n: int,
    budget: int,
    episodes: int,
    work: Path,
    report_only: bool = False,
    settings: tuple[str, ...] = SETTINGS,
) -> dict[str, Any]:
    """DP3 on plain DemoGen vs DemoGen + ADR data, evaluated with ``--disturb 2`` and without.

    With ``report_only`` nothing runs: the JSON and the section are rewritten from the reports
    a finished run left in ``work``.
    """
    log = work / f"policy_{task}.log"
    source = _source(task, work, log)
    kept: dict[str, Path] = {}
    data_rows: dict[str, Any] = {}

    def prepare(setting: str) -> None:
        data = _generate(source, work / f"{task}_{setting}_{n}.zarr", n, adr=ADR_TABLES.get(setting, False), log=log)
        keep = work / f"{task}_{setting}_{n}_ok.zarr"
        report = _validate(data, log, keep)
        kept[setting] = keep
        data_rows[setting] = {"generated": report["episodes"], "kept": report["successes"]}

    def train(setting: str) -> dict[str, Any]:
        out = work / f"run_{task}_{setting}_{budget}"
        args = ["scripts/train.py", "--dataset", str(kept[setting]), "--config", "cpu", "--seed", "0"]
        args += ["--obs-action-pairs", str(budget), "--out", str(out), "--device", "cpu", "--no-progress"]
        for override in QUICK_SET:
            args += ["--set", override]
        done = out / "train_log.json"
        if done.is_file() and (out / "ckpt.pt").is_file():  # a finished training: reuse it
            return {"ckpt": str(out / "ckpt.pt"), "train_s": float(json.loads(done.read_text()).get("seconds", 0.0))}
        t0 = time.perf_counter()
        _run(args, work / f"train_{task}_{setting}.log")
        return {"ckpt": str(out / "ckpt.pt"), "train_s": time.perf_counter() - t0}

    def evaluate(setting: str, ckpt: str, disturb: int) -> dict[str, Any]:
        report = work / f"eval_{task}_{setting}_d{disturb}.json"
        args = ["scripts/evaluate.py", "--env", TASKS[task], "--policy", ckpt, "--episodes", str(episodes)]
        args += ["--seed", "0", "--report", str(report), "--device", "cpu", "--no-progress", "--overwrite"]
        if disturb:
            args += ["--disturb", str(disturb)]
        if not report_only:
            _run(args, work / f"eval_{task}_{setting}_d{disturb}.log")
        r = json.loads(report.read_text())
        return {"success_rate": r["success_rate"], "episodes": r["episodes"], "protocols": r.get("protocols", {})}

    if report_only:
        stored = json.loads((RESULTS_DIR / f"policy_{task}.json").read_text())
        for setting in settings:
            report = json.loads((work / f"{task}_{setting}_{n}.report.json").read_text())
            data_rows[setting] = {"generated": report["episodes"], "kept": report["successes"]}
        runs = {s: {"ckpt": "", "train_s": stored["train_s"][s]} for s in settings}
        evals = {(s, d): evaluate(s, "", d) for s in settings for d in (2, 0)}
    else:
        with ThreadPoolExecutor(2) as pool:  # two processes at a time: the two CPU cores
            list(pool.map(prepare, settings))
            runs = dict(zip(settings, pool.map(train, settings), strict=True))
            jobs = {(s, d): pool.submit(evaluate, s, runs[s]["ckpt"], d) for s in settings for d in (2, 0)}
            evals = {key: job.result() for key, job in jobs.items()}
    result = {
        "task": task,
        "n": n,
        "budget": budget,
        "episodes": episodes,
        "adr": {s: ADR_TABLES[s] for s in settings if s in ADR_TABLES},
        "data": data_rows,
        "train_s": {s: runs[s]["train_s"] for s in settings},
        "success_rate": {s: {f"disturb_{d}": evals[(s, d)]["success_rate"] for d in (2, 0)} for s in settings},
        "disturbance_protocol": {s: evals[(s, 2)]["protocols"].get("disturbances") for s in settings},
    }
    _write(f"policy_{task}.json", result)
    sr = result["success_rate"]
    lines = [
        f"{task}: DP3 (`cpu` preset, overrides {', '.join(QUICK_SET)}, {budget:,} obs-action pairs, seed 0) trained on "
        f"{n} DemoGen demos from one source, plain or with ADR (`[adr]` = `{json.dumps(ADR)}`; through the skill: "
        f'the same with `span = "skill"`), only the ones that succeed open-loop kept; {episodes} evaluation '
        "episodes (seed 0) with `evaluate.py --disturb 2` and without.",
        "",
        "| data | demos kept | success, --disturb 2 | of which both disturbances applied | success, no disturbance |",
        "|---|---|---|---|---|",
    ]
    for s in settings:
        label = LABELS[s]
        d, proto = data_rows[s], result["disturbance_protocol"][s] or {}
        full = proto.get("fully_disturbed_episodes", 0)
        wins = round(full * (proto.get("success_rate_fully_disturbed") or 0.0))
        lines.append(
            f"| {label} | {d['kept']}/{d['generated']} | {100 * sr[s]['disturb_2']:.0f} % | "
            f"{wins}/{full} succeed | {100 * sr[s]['disturb_0']:.0f} % |"
        )
    goals = []
    for s in (x for x in settings if x != "demogen" and "demogen" in settings):
        gain = 100 * (sr[s]["disturb_2"] - sr["demogen"]["disturb_2"])
        loss = 100 * (sr["demogen"]["disturb_0"] - sr[s]["disturb_0"])
        goals.append(
            f"{LABELS[s]}: >= 30 points higher under disturbance {'met' if gain >= 30 else 'missed'} "
            f"({gain:+.0f} points), no loss without disturbance {'met' if loss <= 0 else 'missed'} "
            f"({-loss:+.0f} points)"
        )
    lines += [
        "",
        f"Goals: {'; '.join(goals)}. One training seed, {episodes} episodes each (a success rate's standard error is "
        f"up to {100 * (0.25 / episodes) ** 0.5:.0f} points). The protocol moves the cube at steps drawn in 10-60 % "
        "of the episode limit, wherever it is then (on the table, in the closing gripper, lifted).",
    ]
    command = f"python benchmarks/adr.py policy --task {task} --n {n} --budget {budget} --episodes {episodes}"
    if WRITE:
        key = "; ".join(
            f"{LABELS[s]} {100 * sr[s]['disturb_2']:.0f} % / {100 * sr[s]['disturb_0']:.0f} %" for s in settings
        )
        key = f"success with / without `--disturb 2`: {key} ({episodes} episodes, one seed)"
        write_section(
            f"Disturbance resistance (ADR): DP3 on {task}", command, "\n".join(lines), page="adr", summary=key
        )
    return result


def picture(task: str, work: Path, out: Path, episode: int = 0) -> Path:
    """A picture of one ADR demo: the EE path seen from above and from the side, the displacements marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from demogen_gym.data import keys
    from demogen_gym.data.dataset import load_dataset

    log = work / "picture.log"
    data = work / f"{task}_adr_picture.zarr"
    if not data.exists():
        _generate(_source(task, work, log), data, episode + 1, adr=True, log=log)
    ds = load_dataset(data)
    ep = ds.episode(episode)
    rows = ep.extras[keys.META_DISTURBANCES.split("/", 1)[1]]
    start = ep.extras[keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]][int(rows[0, 2])]
    poses = np.vstack([start[None, :3], rows[:, 3:6]])
    frames = [0, *(int(f) for f in rows[:, 1]), ep.length]
    ee = ep.action[:, :3]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    colours = plt.cm.viridis(np.linspace(0.0, 0.85, len(frames) - 1))
    for ax, (i, j, name) in zip(axes[:2], ((0, 1, "top view (x, y)"), (1, 2, "side view (y, z)")), strict=True):
        for k in range(len(frames) - 1):
            seg = ee[frames[k] : frames[k + 1] + 1]
            label = "EE path, undisturbed" if k == 0 else f"after disturbance {k} (frame {frames[k]})"
            ax.plot(seg[:, i], seg[:, j], "-o", ms=2.5, color=colours[k], label=label)
        for k, p in enumerate(poses):
            ax.plot(p[i], p[j], "s", ms=11, mfc="none", mec=colours[k], mew=2)
            if k:
                q = poses[k - 1]
                ax.annotate("", xy=(p[i], p[j]), xytext=(q[i], q[j]), arrowprops={"arrowstyle": "->", "color": "red"})
                f = int(rows[k - 1, 1])
                ax.plot(ee[f, i], ee[f, j], "X", ms=11, color="red")
        ax.set_title(f"EE commands, {name}", fontsize=10)
        ax.set_xlabel("xyz"[i] + " (m)")
        ax.set_ylabel("xyz"[j] + " (m)")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7, loc="best")
    # The synthetic cloud just before and at the first disturbance: the cube's points jump.
    f = int(rows[0, 1])
    ax = axes[2]
    for t, colour, label in ((f - 1, "tab:blue", f"frame {f - 1}"), (f, "tab:red", f"frame {f} (displaced)")):
        pc = ep.point_cloud[t]
        low = pc[:, 2] < 0.045  # the cube (4 cm) is below the hand here
        ax.scatter(pc[low, 0], pc[low, 1], s=4, c=colour, label=label, alpha=0.7)
        ax.scatter(pc[~low, 0], pc[~low, 1], s=2, c=colour, alpha=0.15)
    ax.set_title("synthetic cloud, top view: the frames around disturbance 1", fontsize=10)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)
    fig.suptitle(
        f"{task}: one DemoGen + ADR demo ({len(rows)} disturbances, hold {ADR['hold_steps']} steps). "
        "Squares: the cube's poses, red arrows: its displacements, red X: the EE when it is displaced",
        fontsize=10,
    )
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="stage", required=True)
    v = sub.add_parser("validity", help="open-loop validity of ADR demos")
    v.add_argument("--tasks", nargs="+", choices=sorted(TASKS), default=["PickCube", "ButtonSmall"])
    v.add_argument("--n", type=int, default=100)
    p = sub.add_parser("policy", help="DP3 with and without ADR data, with and without disturbance")
    p.add_argument("--task", choices=sorted(TASKS), default="PickCube")
    p.add_argument("--n", type=int, default=300)
    p.add_argument("--budget", type=int, default=30_000)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--report-only", action="store_true", help="rewrite the JSON and section from a finished run")
    p.add_argument("--settings", nargs="+", choices=SETTINGS, default=list(SETTINGS), help="data settings compared")
    g = sub.add_parser("picture", help="docs/images/adr_pick_cube.png: one ADR demo, displacements marked")
    g.add_argument("--task", choices=sorted(TASKS), default="PickCube")
    g.add_argument("--out", default=str(ROOT / "docs" / "images" / "adr_pick_cube.png"))
    for s in (v, p, g):
        s.add_argument("--work", default=f"outputs/adr/{s.prog.split()[-1]}", help="work folder (not committed)")
        s.add_argument("--no-write", action="store_true", help="write no JSON and no section (a smoke run)")
    a = parser.parse_args(argv)
    global WRITE
    WRITE = not a.no_write
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    if a.stage == "picture":
        print(picture(a.task, work, Path(a.out)))
        return 0
    if a.stage == "validity":
        out = validity(a.tasks, a.n, work)
    else:
        out = policy(a.task, a.n, a.budget, a.episodes, work, a.report_only, tuple(a.settings))
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
