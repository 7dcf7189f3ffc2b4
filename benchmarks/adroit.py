"""DemoGen/AdroitRelocate-v0: the scripted expert's success rate over seeded episodes, both ranges.

Each episode runs the expert in the Gym loop of the unwrapped env (no rendering: the expert
reads privileged state) for the id's whole step limit, not stopping at the first success, so
that the ball's final distance to the goal says where the expert leaves it. Reported per
range: successes (success at any step), median / max steps to the first success, the failed
seeds, the episodes where an action was clipped (a target outside the base's joint ranges),
and the final ball-goal distance.

With ``--pipeline N`` it runs the DemoGen pipeline instead, with the project's own commands:
``scripts/collect.py`` (one source demo, seed 0), ``scripts/generate.py`` (N random targets on
the generation range, seed 0), ``scripts/validate.py`` (open-loop replay of every generated
demo, Chamfer distance of the synthetic clouds every 5th frame), and ``scripts/visualize.py``
for a picture of the source and the generated demos (``--png``).

With ``--policy PAIRS`` (after ``--pipeline`` with the same ``--workdir``) it trains DP3
(``scripts/train.py --config cpu``, seed 0, a budget of PAIRS obs-action pairs) on the one
source demo and on the generated demos that succeeded, and evaluates each with
``scripts/evaluate.py`` on 20 fixed evaluation-range configurations.

Usage: python benchmarks/adroit.py [--seeds 50]
       python benchmarks/adroit.py --pipeline 100 [--workdir DIR] [--png docs/images/adroit_relocate.png]
       python benchmarks/adroit.py --policy 30000 --workdir DIR

Writes ``benchmarks/results/adroit/expert.json`` (or ``pipeline.json``) and the "Adroit
relocate expert" (or "Adroit relocate pipeline") section of its page ``benchmarks/results/adroit.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if not __package__:  # run as a file (python benchmarks/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._results import write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.envs.adroit_env import AdroitRelocate, AdroitRelocateEnv  # noqa: E402
from demogen_gym.envs.registry import ENVS  # noqa: E402
from demogen_gym.experts import make_expert  # noqa: E402

ROOT = Path(__file__).parent.parent
OUT = Path(__file__).parent / "results" / "adroit" / "expert.json"
PIPELINE_OUT = OUT.with_name("pipeline.json")
POLICY_OUT = OUT.with_name("policy.json")


def run_range(ranges: str, seeds: range) -> dict:
    """Expert rollouts on one object range; returns the per-range figures."""
    env_id = AdroitRelocate.env_id
    env = AdroitRelocateEnv(ranges=ranges, terminate_on_success=False)
    env.render_observations = False
    expert = make_expert(env, env_id)
    limit = ENVS[env_id].max_episode_steps
    lengths, failed, clipped, distances = [], [], [], []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        expert.reset()
        any_clip, first_success = False, None
        for step in range(1, limit + 1):
            obs, _, _, _, info = env.step(expert(obs))
            any_clip |= bool(info[keys.ACTION_CLIPPED])
            if info[keys.IS_SUCCESS] and first_success is None:
                first_success = step
        poses = info[keys.OBJECT_POSES]
        distances.append(float(np.linalg.norm(poses["ball"][:3] - poses["goal"][:3])))
        if first_success is not None:
            lengths.append(first_success)
        else:
            failed.append(seed)
        if any_clip:
            clipped.append(seed)
    env.close()
    n = len(seeds)
    return {
        "workspace": ranges,
        "episodes": n,
        "successes": n - len(failed),
        "success_rate": (n - len(failed)) / n,
        "median_steps": float(np.median(lengths)) if lengths else None,
        "max_steps": max(lengths) if lengths else None,
        "failed_seeds": failed,
        "clipped_seeds": clipped,
        "final_distance_median_m": float(np.median(distances)),
        "final_distance_max_m": float(np.max(distances)),
    }


def _run(script: str, *args: str) -> str:
    """Run ``scripts/<script>`` with this interpreter; return its stdout (raise on failure)."""
    cmd = [sys.executable, str(ROOT / "scripts" / script), *args]
    print("$", " ".join(cmd[1:]), flush=True)
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"{script} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return done.stdout


def pipeline(n: int, workdir: Path, png: Path | None) -> None:
    """Collect one source, generate ``n`` demos from it, validate them; write the figures."""
    source, generated, report = workdir / "source.zarr", workdir / "generated.zarr", workdir / "report.json"
    t0 = time.perf_counter()
    _run("collect.py", "--env", AdroitRelocate.env_id, "--episodes", "1", "--seed", "0", "--out", str(source))
    t1 = time.perf_counter()
    targets = ("--n", str(n), "--mode", "random", "--seed", "0")
    gen_out = _run("generate.py", "--source", str(source), *targets, "--out", str(generated))
    t2 = time.perf_counter()
    kept = ("--keep-successful", str(workdir / "generated_ok.zarr"), "--overwrite")
    _run("validate.py", "--dataset", str(generated), "--report", str(report), "--chamfer-every", "5", *kept)
    t3 = time.perf_counter()
    if png is not None:
        drawn = ("--dataset", str(source), "--generated", str(generated), "--report", str(report))
        _run("visualize.py", *drawn, "--out", str(png), "--overwrite")
    r = json.loads(report.read_text())
    failed = [e["episode"] for e in r["per_episode"] if not e["success"]]
    parse = [line.strip() for line in gen_out.splitlines() if line.lstrip().startswith(("motion", "skill"))]
    figures = {
        "env_id": AdroitRelocate.env_id,
        "generated": r["episodes"],
        "open_loop_successes": r["successes"],
        "open_loop_success_rate": r["success_rate"],
        "failed_episodes": failed,
        "source_parse": parse,
        "chamfer_m": r["chamfer_m"],
        "seconds": {"collect": t1 - t0, "generate": t2 - t1, "validate": t3 - t2},
    }
    PIPELINE_OUT.parent.mkdir(parents=True, exist_ok=True)
    PIPELINE_OUT.write_text(json.dumps(figures, indent=2))
    chamfer = r["chamfer_m"]["all"]
    rows = [
        f"| {stage} | {1000 * c['synthetic']:.1f} | {1000 * c['one_step_floor']:.1f} | "
        f"{c['synthetic_over_one_step']:.2f} | {c['frames']} |"
        for stage, c in r["chamfer_m"].items()
    ]
    body = "\n".join(
        [
            f"One source demo of `{AdroitRelocate.env_id}` (expert, seed 0; parse: {'; '.join(parse)}), "
            f"{n} demos generated from it for random targets of the ball and the goal on the generation range "
            "(seed 0): the hand-base pose moves with the object of each skill, the 24 finger joint targets are "
            "copied. Replayed open-loop in the simulator: "
            f"**{r['successes']}/{r['episodes']} succeed ({100 * r['success_rate']:.1f} %)**"
            + (f"; failed episodes {failed}" if failed else "")
            + f". Synthetic clouds against the replay's (every 5th frame): {1000 * chamfer['synthetic']:.1f} mm "
            f"Chamfer, {chamfer['synthetic_over_one_step']:.2f}x the one-step floor. Figures in "
            f"`{PIPELINE_OUT.relative_to(ROOT)}` (collect {t1 - t0:.0f} s, generate {t2 - t1:.0f} s, "
            f"validate {t3 - t2:.0f} s).",
            "",
            "| object stages | synthetic Chamfer (mm) | one-step floor (mm) | ratio | frames |",
            "|---|---|---|---|---|",
            *rows,
        ]
    )
    command = f"python benchmarks/adroit.py --pipeline {n}" + (f" --png {png}" if png is not None else "")
    summary = (
        f"{r['successes']}/{r['episodes']} generated demos succeed open-loop; Chamfer "
        f"{1000 * chamfer['synthetic']:.1f} mm, {chamfer['synthetic_over_one_step']:.2f}x the one-step floor"
    )
    write_section("Adroit relocate pipeline", command, body, page="adroit", summary=summary)
    print(body)


def policy(pairs: int, workdir: Path, episodes: int = 20, only: str | None = None) -> None:
    """DP3 from the one source vs from its DemoGen demos: train each, evaluate each; write the figures.

    ``only`` (``"source"`` or ``"demogen"``) trains just that setting. The default 30k-pair run
    writes ``policy.json`` and the "Adroit relocate DP3" section; another budget or setting
    its own file and section, named by both.
    """
    named = {"source": ("1 source", "source.zarr"), "demogen": ("DemoGen (1 source)", "generated_ok.zarr")}
    settings = {name: workdir / file for key, (name, file) in named.items() if only in (None, key)}
    suffix = "" if pairs == 30000 and only is None else f"_{pairs}" + (f"_{only}" if only else "")
    out = POLICY_OUT.with_name(f"policy{suffix}.json")
    section = "Adroit relocate DP3" + (f" ({pairs} pairs{', ' + only + ' only' if only else ''})" if suffix else "")
    missing = [str(p) for p in settings.values() if not p.exists()]
    if missing:
        raise SystemExit(f"run --pipeline with --workdir {workdir} first: missing {missing}")
    rows, figures = [], {"env_id": AdroitRelocate.env_id, "pairs": pairs, "episodes": episodes, "settings": {}}
    for i, (name, data) in enumerate(settings.items()):
        run = workdir / f"dp3_{i}{suffix}"
        t0 = time.perf_counter()
        _run("train.py", "--dataset", str(data), "--config", "cpu", "--obs-action-pairs", str(pairs), "--seed", "0",
             "--out", str(run), "--no-progress", "--overwrite")  # fmt: skip
        t1 = time.perf_counter()
        report = run / "eval.json"
        _run("evaluate.py", "--env", AdroitRelocate.env_id, "--policy", str(run / "ckpt.pt"), "--episodes",
             str(episodes), "--report", str(report), "--no-progress", "--overwrite")  # fmt: skip
        t2 = time.perf_counter()
        r = json.loads(report.read_text())
        rate = float(r["success_rate"])
        figures["settings"][name] = {"success_rate": rate, "train_s": t1 - t0, "eval_s": t2 - t1}
        rows.append(
            f"| {name} | {round(rate * episodes)}/{episodes} ({100 * rate:.0f} %) | {t1 - t0:.0f} | {t2 - t1:.0f} |"
        )
        out.write_text(json.dumps(figures, indent=2))
    body = "\n".join(
        [
            f"DP3 (`--config cpu`, seed 0, {pairs} obs-action pairs) on `{AdroitRelocate.env_id}`, trained on the one "
            "source demo or on the DemoGen demos generated from it that succeed open-loop, evaluated with "
            f"`scripts/evaluate.py` on {episodes} fixed evaluation-range configurations (seed 0). One training "
            f"seed: a quick CPU check, not the paper's protocol. Figures in `{out.relative_to(ROOT)}`.",
            "",
            "| training data | success | train (s) | evaluate (s) |",
            "|---|---|---|---|",
            *rows,
        ]
    )
    command = f"python benchmarks/adroit.py --policy {pairs} --workdir DIR" + (f" --only {only}" if only else "")
    summary = "; ".join(
        f"{name} {round(f['success_rate'] * episodes)}/{episodes}" for name, f in figures["settings"].items()
    )
    write_section(section, command, body, page="adroit", summary=f"{summary} ({pairs} pairs, one seed)")
    print(body)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--pipeline", type=int, default=None, metavar="N", help="run collect/generate N/validate")
    parser.add_argument("--workdir", type=Path, default=None, help="where the pipeline's datasets go (a temp dir)")
    parser.add_argument("--png", type=Path, default=None, help="picture of the source and generated demos")
    parser.add_argument("--policy", type=int, default=None, metavar="PAIRS", help="DP3: 1 source vs DemoGen")
    parser.add_argument("--only", choices=("source", "demogen"), default=None, help="with --policy: one setting")
    args = parser.parse_args()
    if args.policy is not None:
        if args.workdir is None:
            parser.error("--policy needs the --workdir of a --pipeline run")
        policy(args.policy, args.workdir, only=args.only)
        return
    if args.pipeline is not None:
        if args.workdir is None:
            with tempfile.TemporaryDirectory() as tmp:
                pipeline(args.pipeline, Path(tmp), args.png)
        else:
            args.workdir.mkdir(parents=True, exist_ok=True)
            pipeline(args.pipeline, args.workdir, args.png)
        return
    seeds = range(args.seeds)
    t0 = time.perf_counter()
    results = [run_range(w, seeds) for w in ("evaluation", "generation")]
    seconds = time.perf_counter() - t0
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"env_id": AdroitRelocate.env_id, "seconds": seconds, "ranges": results}, indent=2))
    rows = [
        f"| {r['workspace']} | {r['successes']}/{r['episodes']} ({100 * r['success_rate']:.0f} %) | "
        f"{r['median_steps']} / {r['max_steps']} | {r['failed_seeds'] or '-'} | {r['clipped_seeds'] or '-'} | "
        f"{1000 * r['final_distance_median_m']:.1f} / {1000 * r['final_distance_max_m']:.1f} |"
        for r in results
    ]
    for row in rows:
        print(row)
    env_id, figures = AdroitRelocate.env_id, OUT.relative_to(Path(__file__).parent.parent)
    body = "\n".join(
        [
            f"`AdroitRelocateExpert` on `{env_id}` (unwrapped env, no rendering), seeds 0–{args.seeds - 1}, "
            f"all {ENVS[env_id].max_episode_steps} steps run; success = ball centre within 5 cm of the "
            f"goal's. Goal: ≥ 90 % on the evaluation range. Figures in `{figures}` ({seconds:.0f} s).",
            "",
            "| range | success | median / max steps to success | failed seeds | seeds with a clipped action | "
            "final ball-goal distance, median / max (mm) |",
            "|---|---|---|---|---|---|",
            *rows,
        ]
    )
    summary = ", ".join(f"{r['workspace']} range {r['successes']}/{r['episodes']}" for r in results)
    write_section(
        "Adroit relocate expert",
        f"python benchmarks/adroit.py --seeds {args.seeds}",
        body,
        page="adroit",
        summary=f"{summary} (goal ≥ 90 % on the evaluation range)",
    )


if __name__ == "__main__":
    main()
