"""Where the headline table's policies fail: each cell's evaluation again, with the stage every episode reached.

A success rate says how many of 20 episodes failed, not where. This reruns the evaluation of
finished ``sim_table`` cells (their kept checkpoint, their episodes, evaluation seed and limit)
with the :class:`~demogen_gym.learning.evaluation_protocols.ObjectStages` protocol, which reads the
simulator's EE and object poses at every step, and reports per cell and object how many
failed episodes never reached the object, reached it without moving it, moved it without
lifting it, or lifted it and still failed, with the median closest EE approach of the failed
and the successful episodes. Each rerun is checked against the cell file: the per-episode
successes must be the same (the evaluation is deterministic; a difference is reported, not
hidden, since an env change between the cell's commit and this one can flip an episode).

Usage:
    python studies/failure_stages/failure_stages.py --cells benchmarks/results/sim_table/quick/<task>/<cell>.json ...
    python studies/failure_stages/failure_stages.py --report-only

Writes ``studies/failure_stages/results/<task>/<cell>.json`` (a rerun skips the cells done) and
the section of this study's README.md from those files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
if not __package__:  # run as a file (python studies/X/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))  # the table's own package, `simtable`
from benchmarks._results import commit, write_section  # noqa: E402

SECTION = "Where the policies fail"
OUT = HERE / "results"
README = HERE / "README.md"
RUNS = ROOT / "runs" / "sim_table"
SCRIPT = "python studies/failure_stages/failure_stages.py"
COMMAND = f"{SCRIPT} --cells CELL.json ...; {SCRIPT} --report-only"


class CellError(ValueError):
    """A cell file that cannot be rerun (unreadable, unfinished, or without its checkpoint)."""


def _cell(path: Path, runs: Path) -> tuple[dict[str, Any], Path]:
    """The cell record at ``path`` and its checkpoint (a ``same_as`` cell's is its flat twin's)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise CellError(f"{path}: not a readable cell file ({err})") from None
    if not isinstance(record, dict) or "eval" not in record or "identity" not in record:
        raise CellError(f"{path}: not a finished sim_table cell (no 'eval' / 'identity')")
    stem = Path(record.get("same_as", path.name)).stem
    ckpt = runs / record["mode"] / path.parent.name / stem / "ckpt.pt"
    if not ckpt.is_file():
        raise CellError(f"{path}: its checkpoint {ckpt} is not kept (rerun the cell with --keep-checkpoints)")
    return record, ckpt


def rerun(path: Path, runs: Path, out: Path) -> dict[str, Any]:
    """Evaluate the cell at ``path`` again with the stages protocol; its result (cached in ``out``)."""
    record, ckpt = _cell(path, runs)
    target = out / path.parent.name / path.name
    if target.is_file():
        return json.loads(target.read_text())
    from demogen_gym.learning.evaluation import evaluate
    from demogen_gym.learning.evaluation_protocols import ObjectStages

    ident = record["identity"]
    protocol = ident.get("protocol")
    if protocol is not None:  # the held-out protocol: the same episodes, the same hold-out
        from simtable.core import record_hold_outs

        episodes, seed, limit = protocol["episodes"], protocol["eval_seed"], protocol["max_episode_steps"]
        hold_out = record_hold_outs(record)
    else:  # a cell of the archived tables, made before it
        episodes, seed, limit, hold_out = ident["episodes"], ident["eval_seed"], ident["max_episode_steps"], ()
    report = evaluate(
        record["task"],
        str(ckpt),
        episodes,
        seed,
        max_episode_steps=limit,
        progress=False,
        protocols=[ObjectStages()],
        hold_out=hold_out,
    )
    flags = [int(r.success) for r in report.results]
    result = {
        "cell": f"{path.parent.name}/{path.name}",
        "task": record["task"],
        "setting": record["setting"],
        "seed": record["seed"],
        "cell_commit": record.get("commit"),
        "commit": commit(),
        "cell_per_episode": record["eval"]["per_episode"],
        "per_episode": flags,
        "stages": report.protocols["stages"],
        "episodes": [r.extra["stages"] for r in report.results],
    }
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(target)  # atomic: a kill never leaves a file that looks finished
    return result


def _mm(x: float | None) -> str:
    return "–" if x is None else f"{x:.0f}"


def _offset(v: list[float] | None) -> str:
    return "–" if v is None else f"{v[0]:+.0f} / {v[1]:+.0f}"


def section(results: list[dict[str, Any]]) -> str:
    """The README section body from the rerun files."""
    from simtable.core import LABELS

    lines = [
        "Each finished `sim_table` cell named below evaluated again (its checkpoint, episodes, seed and limit) with "
        "`evaluate.py --stages`: per object, how many **failed** episodes never came within 30 mm of it (EE to the "
        "object's reference point), reached it without moving it 10 mm, moved it without lifting it 20 mm, or lifted "
        "it and still failed; the median closest EE approach (mm) of the failed / the successful episodes; and the "
        "approach offset, the EE's position at its closest approach minus the object's, averaged over all episodes "
        "(a policy that misses to one side in every episode is biased, not noisy). 'same' counts the episodes whose "
        "success equals the cell file's.",
        "",
        "| cell | success | same | object | not reached | reached | moved | lifted | closest (mm): failed / ok "
        "| approach offset x / y (mm) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    fixed: set[str] = set()
    for r in results:
        same = sum(a == b for a, b in zip(r["per_episode"], r["cell_per_episode"], strict=True))
        n = len(r["per_episode"])
        label = f"{r['cell'].removesuffix('.json')} ({LABELS.get(r['setting'], r['setting'])})"
        for name, s in sorted((k, v) for k, v in r["stages"].items() if k != "thresholds_mm"):
            won = [e[name] for e, ok in zip(r["episodes"], r["per_episode"], strict=True) if ok and name in e]
            if won and not any(e["stage"] in ("moved", "lifted") for e in won):
                fixed.add(name)  # the task succeeds without moving it (Assembly's peg): its stages say nothing
                continue
            f = s["failures_by_stage"]
            lines.append(
                f"| {label} | {sum(r['per_episode'])}/{n} | {same}/{n} | {name} | {f['not reached']} | {f['reached']} "
                f"| {f['moved']} | {f['lifted']} | {_mm(s['closest_mm_failed'])} / {_mm(s['closest_mm_succeeded'])} "
                f"| {_offset(s.get('approach_offset_mm'))} |"
            )
            label = ""  # one cell's objects share its first columns
    commits = sorted({r["commit"] for r in results})
    lines += [""]
    if fixed:
        lines.append(f"Left out: objects that the successful episodes leave in place ({', '.join(sorted(fixed))}).")
    lines += [
        "The reach threshold is measured to the object's reference point, which is not always where it is grasped "
        "(Assembly's ring and NutAssembly's nut are held by their handles, 5-10 cm from it): there the moved and "
        "lifted stages are the ones to read.",
        f"Reruns at commit(s) {', '.join(commits)}; cells from `benchmarks/results/sim_table/`.",
    ]
    return "\n".join(lines)


def load(out: Path) -> list[dict[str, Any]]:
    """Every rerun file under ``out``, in task and cell order."""
    return [json.loads(p.read_text()) for p in sorted(out.glob("*/*.json"))]


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring); returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=Path, nargs="*", default=[], help="sim_table cell files to rerun")
    parser.add_argument("--runs-dir", type=Path, default=RUNS, help="the table's runs folder (checkpoints)")
    parser.add_argument("--out", type=Path, default=OUT, help="rerun files (committed)")
    parser.add_argument("--results", type=Path, default=README, help="the README whose section is written")
    parser.add_argument("--report-only", action="store_true", help="write the section from the rerun files")
    args = parser.parse_args(argv)
    if not args.cells and not args.report_only:
        parser.error("give --cells CELL.json ... or --report-only")
    try:
        for path in args.cells:  # every cell checked before any rerun
            _cell(path, args.runs_dir)
    except CellError as err:
        parser.error(str(err))
    for path in args.cells:
        r = rerun(path, args.runs_dir, args.out)
        print(f"{r['cell']}: {sum(r['per_episode'])}/{len(r['per_episode'])}, stages {json.dumps(r['stages'])}")
    results = load(args.out)
    if results:
        write_section(SECTION, COMMAND, section(results), args.results)
    print(f"{len(results)} reruns -> section {SECTION!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
