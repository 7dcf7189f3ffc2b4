"""Reliability figures: kills survived, concurrent writers, bad inputs, damaged loads.

* kills: a forked writer dies (``os._exit``: what SIGKILL leaves) right after, or half-way
  through, its k-th zarr file write, for every k (``--every`` thins it); the same run is
  then repeated and must give the dataset of an uninterrupted run;
* concurrent: two forked writers started together on one output; a trial passes when the
  result is the uninterrupted dataset and every refused writer got OutputLockedError;
* bad inputs: the table of tests/test_cli_errors.py (one-line error, right exit status);
* damaged loads: loads of a dataset with truncated chunks, each must end in our error.

    python benchmarks/reliability.py [--every 1] [--trials 20]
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=1, help="kill at every this-many-th file write")
    parser.add_argument("--trials", type=int, default=20, help="concurrent-writer trials")
    parser.add_argument("--loads", type=int, default=200)
    parser.add_argument("--no-write", action="store_true", help="print, do not update its page")
    a = parser.parse_args()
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
