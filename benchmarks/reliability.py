"""Reliability figures: kills survived, concurrent writers, bad inputs, damaged loads.

* kills: a forked writer dies (``os._exit``: what SIGKILL leaves) right after, or half-way
  through, its k-th zarr file write, for every k (``--every`` thins it); the same run is
  then repeated and must give the dataset of an uninterrupted run;
* concurrent: two forked writers started together on one output; a trial passes when the
  result is the uninterrupted dataset and every refused writer got OutputLockedError;
* bad inputs: the table of tests/test_cli_errors.py (one-line error, right exit status);
* damaged loads: loads of a dataset with truncated chunks, each must end in our error;
* ``--fuzz``: the two batteries of ``tests/cli_fuzz.py`` in full (every command's arguments
  mutated one option at a time; every damage of a dataset given to every command that reads
  datasets and to the loader), each case judged clean or broken; its own section.

    python benchmarks/reliability.py [--every 1] [--trials 20]
    python benchmarks/reliability.py --fuzz [--fuzz-seed 0]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._results import write_section  # noqa: E402
from demogen_gym.data.dataset import load_dataset  # noqa: E402
from demogen_gym.exceptions import DemoGenError, OutputLockedError  # noqa: E402
from tests.reliability_tools import KILLED, run_killed, same_dataset  # noqa: E402
from tests.test_reliability import writing_run  # noqa: E402


def kills(tmp: Path, every: int, mid_write: bool) -> tuple[int, int, int]:
    ref = tmp / f"ref{mid_write}.zarr"
    _, writes = run_killed(lambda: writing_run(ref))
    expected = load_dataset(ref)
    survived = tried = 0
    for k in range(1, writes + 1, every):
        out = tmp / f"k{k}_{mid_write}.zarr"
        code, _ = run_killed(lambda out=out: writing_run(out), die_at=k, mid_write=mid_write)
        tried += code == KILLED
        code, _ = run_killed(lambda out=out: writing_run(out))
        survived += code == 0 and not same_dataset(expected, load_dataset(out))
    return survived, tried, writes


def concurrent(tmp: Path, trials: int) -> tuple[int, int, int]:
    ref = tmp / "cref.zarr"
    run_killed(lambda: writing_run(ref))
    expected = load_dataset(ref)
    good = refused = 0
    for i in range(trials):
        out = tmp / f"c{i}.zarr"

        def one(out: Path = out) -> int:
            try:
                writing_run(out)
            except OutputLockedError:
                return 3
            return 0

        pids = []
        for _ in range(2):
            pid = os.fork()
            if pid == 0:
                os._exit(one())
            pids.append(pid)
        codes = [os.waitstatus_to_exitcode(os.waitpid(p, 0)[1]) for p in pids]
        refused += codes.count(3)
        ok = set(codes) <= {0, 3} and 0 in codes and not same_dataset(expected, load_dataset(out))
        good += ok
    return good, trials, refused


def damaged_loads(tmp: Path, n: int) -> tuple[int, int]:
    path = tmp / "damaged.zarr"
    run_killed(lambda: writing_run(path))
    for chunk in (path / "data" / "point_cloud").glob("[0-9]*"):
        chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    clean = 0
    for _ in range(n):
        try:
            load_dataset(path)
        except DemoGenError:
            clean += 1
    return clean, n


def fuzz(tmp: Path, seed: int) -> list:
    """Every case of both batteries (:mod:`tests.cli_fuzz`), run and judged: their outcomes."""
    from tests import cli_fuzz

    cases = [*cli_fuzz.cli_cases(seed, None), *cli_fuzz.damage_cases(seed, None)]
    paths = cli_fuzz.build_inputs(tmp, cases)
    return cli_fuzz.run_cases(cases, paths, tmp / "cases", timeout=120)


def fuzz_section(outcomes: list, seed: int, seconds: float) -> tuple[str, str]:
    """The fuzz section's body and its index line: tried / clean / broken per battery and per command."""
    from tests.cli_fuzz import Tally, known_damage

    def tally_row(name: str, group: list) -> str:
        t = Tally.of(group)
        known = sum(1 for o in t.broken if o.case.known or known_damage(o))
        return f"| {name} | {t.tried} | {t.clean} | {len(t.broken) - known} | {known} | {t.not_applicable} |"

    head = [
        "| battery / command | tried | clean | broken | known failures | not applicable |",
        "|---|---|---|---|---|---|",
    ]
    rows = []
    for battery, label in (("cli", "CLI arguments"), ("damage", "damaged datasets")):
        group = [o for o in outcomes if o.case.battery == battery]
        rows.append(tally_row(f"**{label}**", group))
        for command in sorted({o.case.command for o in group}):
            rows.append(tally_row(f"{label}: {command}", [o for o in group if o.case.command == command]))
    broken = [o for o in outcomes if o.verdict == "broken" and not (o.case.known or known_damage(o))]
    lines = [*head, *rows, ""]
    lines += [
        f"Seed {seed}; every case of both batteries; {seconds:.0f} s. A case is **clean** when the command runs",
        "(a valid input) or refuses with exit 1/2 and one `error:` line naming the option, value or file, with",
        "no traceback, and writes or changes nothing; otherwise **broken** (a traceback, a timeout, a signal, exit 0",
        "on an input that must be refused, or a partial output). Every damaged dataset must be refused.",
        "*Not applicable*: a damage with no target in that dataset, or the DemoGen release's demos absent",
        "(import_demogen's cases).",
        "`make test` runs a fixed sample of both (`tests/test_cli_fuzz.py`); all of them: `pytest -m slow` there.",
    ]
    if broken:
        lines += ["", "Broken:", "", *(f"- `{o.describe()}`" for o in broken)]
    cli = Tally.of(o for o in outcomes if o.case.battery == "cli")
    dmg = Tally.of(o for o in outcomes if o.case.battery == "damage")
    key = (
        f"fuzz: CLI arguments {cli.tried} tried, {cli.clean} clean, {len(cli.broken)} broken; damaged datasets "
        f"{dmg.tried} tried, {dmg.clean} clean, {len(dmg.broken)} broken"
    )
    return "\n".join(lines), key


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=1, help="kill at every this-many-th file write")
    parser.add_argument("--trials", type=int, default=20, help="concurrent-writer trials")
    parser.add_argument("--loads", type=int, default=200)
    parser.add_argument("--no-write", action="store_true", help="print, do not update its page")
    parser.add_argument("--fuzz", action="store_true", help="run the fuzz batteries (their own section) instead")
    parser.add_argument("--fuzz-seed", type=int, default=0, help="the batteries' seed (the same cases every run)")
    a = parser.parse_args()
    if a.fuzz:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as d:
            outcomes = fuzz(Path(d), a.fuzz_seed)
        body, key = fuzz_section(outcomes, a.fuzz_seed, time.perf_counter() - t0)
        print(body)
        if not a.no_write:
            command = f"python benchmarks/reliability.py --fuzz --fuzz-seed {a.fuzz_seed}"
            write_section("Reliability: fuzz batteries", command, body, page="reliability", summary=key)
        return 0
    if a.every <= 0 or a.trials <= 0 or a.loads <= 0:
        parser.error("--every, --trials and --loads must be positive")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        after = kills(tmp, a.every, False)
        mid = kills(tmp, a.every, True)
        conc = concurrent(tmp, a.trials)
        loads = damaged_loads(tmp, a.loads)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    table = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/test_cli_errors.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    summary = table.stdout.strip().splitlines()[-1] if table.stdout.strip() else table.stderr[-200:]
    command = f"python benchmarks/reliability.py --every {a.every} --trials {a.trials} --loads {a.loads}"
    rows = [
        (
            f"kills right after the k-th file write (3 episodes, {after[2]} writes)",
            f"{after[0]} / {after[1]} survived",
            f"`{command}`",
        ),
        (
            "kills half-way through the k-th file write",
            f"{mid[0]} / {mid[1]} survived",
            "same; fast test `pytest tests/test_reliability.py`, all k: `-m slow`",
        ),
        (
            "two writers started together on one output",
            f"{conc[0]} / {conc[1]} trials give the uninterrupted dataset; {conc[2]} refused (pid named)",
            "same",
        ),
        (
            "loads of a dataset with truncated chunks",
            f"{loads[0]} / {loads[1]} end in the loader's own error, 0 crashes",
            "same; fuzz: `pytest tests/test_loader_fuzz.py`",
        ),
        (
            "bad CLI inputs: 36 argument / config / path cases, disk full, Ctrl-C, a second writer",
            summary,
            "`pytest tests/test_cli_errors.py`",
        ),
    ]
    thinned = "" if a.every == 1 else f", every {a.every}th"
    body = "\n".join(
        ["| check | result | reproduce |", "|---|---|---|", *(f"| {c} | {r} | {how} |" for c, r, how in rows), ""]
        + [
            '"Survived": the killed output, completed by the same run started again, equals the',
            "uninterrupted run's dataset (content, episode ends and attributes). A kill is a forked",
            "writer's `os._exit` at a zarr file write (no cleanup runs: what SIGKILL leaves); every k",
            f"from 1 to the run's number of writes{thinned}. Total {time.perf_counter() - t0:.0f} s.",
        ]
    )
    print(body)
    if not a.no_write:
        key = (
            f"kills survived {after[0]}/{after[1]} right after and {mid[0]}/{mid[1]} half-way through a file write; "
            f"{conc[0]}/{conc[1]} concurrent-writer trials give the uninterrupted dataset; {loads[0]}/{loads[1]} "
            f"damaged loads end in the loader's own error; bad CLI inputs: {summary}"
        )
        write_section("Reliability", command, body, page="reliability", summary=key)
    return 0


if __name__ == "__main__":
    sys.exit(main())
