"""Reliability: writes that survive a kill at every moment, one writer at a time, no self-overwrite.

The kill tests are deterministic fault injection (tests/reliability_tools.py): a forked
child dies right after (or half-way through) its k-th file write, for every k of a small
run; the same "command" is then run again and must finish a dataset identical to that of
an uninterrupted run.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.data.safe_io import OutputLock, lock_path, refuse_self_overwrite
from demogen_gym.exceptions import MalformedDatasetError, OutputLockedError, SelfOverwriteError
from tests.reliability_tools import KILLED, plain_zarr_view, run_killed, same_dataset
from tests.test_dataset import INFO, as_earlier_layout, make_episode

ROOT = Path(__file__).parents[1]
# Lengths that cross the 64-row chunks: appends rewrite partial chunks holding committed rows.
LENGTHS = (70, 5, 64)


def writing_run(path: Path) -> None:
    """What every command does: resume ``path`` if it exists, else create it; append until done."""
    episodes = [make_episode(t, s) for s, t in enumerate(LENGTHS)]
    if path.exists():
        writer = DemoWriter.open(path)
    else:
        writer = DemoWriter.create(path, INFO, attrs={"run": {"n": len(episodes)}})
    with writer:
        for ep in episodes[writer.num_episodes :]:
            writer.append(ep)
        writer.set_attr(keys.ATTR_EPISODES_TRIED, len(episodes))


def check_every_kill(tmp_path, run, mid_write, ks=None):
    """Kill ``run`` at every file write k (or those in ``ks``), rerun it, compare with an uninterrupted run."""
    ref = tmp_path / "ref.zarr"
    code, writes = run_killed(lambda: run(ref))
    assert code == 0 and writes > 10
    expected = load_dataset(ref)
    survived = 0
    ks = range(1, writes + 1) if ks is None else ks
    for k in ks:
        out = tmp_path / f"k{k}.zarr"
        code, _ = run_killed(lambda out=out: run(out), die_at=k, mid_write=mid_write)
        assert code == KILLED, f"k={k}: the child did not die at write {k}"
        code, _ = run_killed(lambda out=out: run(out))
        assert code == 0, f"k={k}: the rerun failed"
        diffs = same_dataset(expected, load_dataset(out))
        assert not diffs, f"k={k}: {diffs}"
        assert plain_zarr_view(out) == plain_zarr_view(ref), f"k={k}"
        assert not list(out.rglob("*.partial")) and not lock_path(out).exists()
        survived += 1
    return survived, len(ks), writes


@pytest.mark.slow
@pytest.mark.parametrize("mid_write", [False, True], ids=["after-write", "mid-write"])
def test_a_kill_after_any_file_write_is_completed_by_the_rerun(tmp_path, mid_write):
    survived, tried, writes = check_every_kill(tmp_path, writing_run, mid_write)
    assert survived == tried == writes  # 103 of 103 writes each


@pytest.mark.parametrize("mid_write", [False, True], ids=["after-write", "mid-write"])
def test_a_kill_after_every_fourth_file_write_is_completed_by_the_rerun(tmp_path, mid_write):
    """The fast variant of the test above: every 4th write, offset so the two variants meet different writes."""
    _, writes = run_killed(lambda: writing_run(tmp_path / "count.zarr"))
    ks = range(1 + 2 * mid_write, writes + 1, 4)
    survived, tried, _ = check_every_kill(tmp_path, writing_run, mid_write, ks)
    assert survived == tried == len(ks) > 20


def test_killed_states_are_readable_with_repair_and_never_show_fill_values(tmp_path):
    ref = tmp_path / "ref.zarr"
    _, writes = run_killed(lambda: writing_run(ref))
    committed_seen = set()
    for k in range(1, writes + 1, 2):
        out = tmp_path / f"k{k}.zarr"
        run_killed(lambda out=out: writing_run(out), die_at=k)
        if not out.exists():  # died before the staged dataset was published
            continue
        ds = load_dataset(out, repair=True)  # never a loader crash or a fill value
        committed_seen.add(ds.num_episodes)
        for i in range(ds.num_episodes):
            np.testing.assert_array_equal(ds.episode(i).action, make_episode(LENGTHS[i], i).action)
    assert committed_seen == {0, 1, 2, 3}


def test_unfinished_rows_are_refused_without_repair(tmp_path):
    path = tmp_path / "d.zarr"
    with DemoWriter.create(path, INFO) as w:
        w.append(make_episode(5, 0))
    # A writer that died after writing the ends of episode 2 but before its commit count.
    with DemoWriter.open(path) as w:
        w._append_rows(keys.DATA_ACTION, make_episode(3, 1).action, 5)
        w._append_rows(keys.META_EPISODE_ENDS, np.array([8]), 1)
    with pytest.raises(MalformedDatasetError, match="1 episodes are committed .*unfinished write"):
        load_dataset(path)
    assert load_dataset(path, repair=True).num_episodes == 1


def test_integer_fill_values_are_refused(tmp_path):
    import zarr

    path = tmp_path / "d.zarr"
    with DemoWriter.create(path, INFO) as w:
        w.append_many([make_episode(5, 0), make_episode(5, 1)])
    root = zarr.open_group(str(path), mode="r+")
    labels = root[keys.META_FIRST_FRAME_LABELS]
    labels[1] = labels.fill_value  # an episode whose labels chunk was never written
    as_earlier_layout(path)  # (with the digests, the edited chunk is refused before its values are read)
    with pytest.raises(MalformedDatasetError, match="'meta/first_frame_point_labels' holds the fill value -32768"):
        load_dataset(path)


# --- one writer at a time ---------------------------------------------------------------------

HOLDER = """
import sys, time
from demogen_gym.data.safe_io import OutputLock
lock = OutputLock(sys.argv[1]).acquire()
print("locked", flush=True)
time.sleep(60)
"""


def start_holder(path):
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(path)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_writer_stops_at_once_naming_the_holder(tmp_path):
    path = tmp_path / "d.zarr"
    with DemoWriter.create(path, INFO) as w:
        w.append(make_episode(4, 0))
    holder = start_holder(path)
    try:
        t0 = time.perf_counter()
        for attempt in (lambda: DemoWriter.open(path), lambda: DemoWriter.create(path, INFO, overwrite=True)):
            with pytest.raises(
                OutputLockedError, match=rf"d\.zarr: being written by another writer \(pid {holder.pid},"
            ):
                attempt()
        assert time.perf_counter() - t0 < 2
        assert load_dataset(path).num_episodes == 1  # untouched
    finally:
        holder.kill()
        holder.wait()
    # The holder died with SIGKILL: its lock file (with its pid) stays, the OS lock does not.
    assert lock_path(path).read_text().strip() == str(holder.pid)
    with DemoWriter.open(path) as w:
        w.append(make_episode(4, 1))
    assert load_dataset(path).num_episodes == 2 and not lock_path(path).exists()


def test_two_writers_in_one_process_are_refused_too(tmp_path):
    path = tmp_path / "d.zarr"
    first = DemoWriter.create(path, INFO)
    with pytest.raises(OutputLockedError, match=r"this process"):
        DemoWriter.open(path)
    first.close()
    DemoWriter.open(path).close()


def test_lock_file_unlinked_between_open_and_flock_is_not_trusted(tmp_path):
    a = OutputLock(tmp_path / "x").acquire()
    a.release()
    b = OutputLock(tmp_path / "x").acquire()
    with pytest.raises(OutputLockedError):
        OutputLock(tmp_path / "x").acquire()
    b.release()


# --- no command writes over its own input ----------------------------------------------------


def test_self_overwrite_is_refused_by_path_link_and_nesting(tmp_path):
    src = tmp_path / "src.zarr"
    src.mkdir()
    (tmp_path / "alias").symlink_to(src)
    os.link(tmp_path.joinpath("f.json").write_text("{}") and tmp_path / "f.json", tmp_path / "g.json")
    for out, inp in (
        (src, src),
        (tmp_path / "sub" / ".." / "src.zarr", src),
        (tmp_path / "alias", src),
        (tmp_path / "g.json", tmp_path / "f.json"),
        (src / "inner.zarr", src),
        (tmp_path, src),
    ):
        with pytest.raises(SelfOverwriteError, match="would overwrite the input"):
            refuse_self_overwrite(out, [inp])
    refuse_self_overwrite(tmp_path / "other.zarr", [src])
