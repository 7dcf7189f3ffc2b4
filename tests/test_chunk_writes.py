"""The writer's own chunk and metadata writes (:mod:`demogen_gym.data.chunk_writes`) against zarr's API.

What must hold: the files on disk are zarr's, byte for byte, for every commit pattern (appends
that start inside a chunk, single episodes, a resume, a failed commit's leftovers), every dtype
of the layout and both chunk layouts; the commits' partition does not change the result; every
file still goes through the file write that fault injection replaces; a failed write leaves no
write behind it; a forked child can write.
"""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
import zarr.storage._local as zarr_local

from demogen_gym.data import chunk_writes
from demogen_gym.data import dataset as dataset_module
from demogen_gym.data.chunk_writes import Rows
from demogen_gym.data.dataset import BufferedCommits, DemoWriter, Episode, load_dataset
from demogen_gym.exceptions import MalformedDatasetError
from tests.reliability_tools import same_dataset
from tests.test_dataset import INFO, make_episode

# Lengths crossing the 64-row chunks: appends begin inside chunks holding committed rows.
LENGTHS = (70, 5, 64, 30, 9, 131)


def episodes(n_points: int = 16) -> list[Episode]:
    out = []
    for i, t in enumerate(LENGTHS):
        ep = make_episode(t, i, n=n_points)
        rng = np.random.default_rng(100 + i)
        out.append(
            Episode(
                point_cloud=ep.point_cloud,
                agent_pos=ep.agent_pos,
                action=ep.action,
                initial_object_poses=ep.initial_object_poses,
                first_frame_labels=ep.first_frame_labels,
                seed=ep.seed,
                point_labels=ep.point_labels,
                extras={**ep.extras, "source_index": np.int64(i % 2)},
                step_extras={"object_stages": rng.integers(0, 3, (t, 1)).astype(np.int8)},
            )
        )
    return out


def files(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def write_pattern(path: Path, eps: list[Episode]) -> None:
    """Commits of every shape: two episodes, one alone, a resume, then the rest in one commit."""
    with DemoWriter.create(path, INFO) as w:
        w.append_many(eps[:2])
        w.append(eps[2])
    with DemoWriter.open(path) as w:
        w.append(eps[3])
        w.append_many(eps[4:])


@pytest.fixture(params=["default chunks", "64-row chunks"])
def layout(request, monkeypatch):
    if request.param == "64-row chunks":
        monkeypatch.setattr(dataset_module, "_CHUNK_BYTES", 0)
    return request.param


@pytest.mark.parametrize("n_points", [16, 1024])
def test_the_files_are_those_zarrs_api_writes_byte_for_byte(tmp_path, monkeypatch, layout, n_points):
    eps = episodes(n_points)
    ours, theirs = tmp_path / "ours.zarr", tmp_path / "theirs.zarr"
    puts = []
    real = zarr_local._put

    def counting(path, value, exclusive=False):
        puts.append(Path(path).name)
        return real(path, value, exclusive)

    with monkeypatch.context() as m:
        m.setattr(zarr_local, "_put", counting)
        write_pattern(ours, eps)
    with monkeypatch.context() as m:
        m.setattr(chunk_writes, "_local_root", lambda store_path: None)  # every write through zarr's API
        write_pattern(theirs, eps)
    a, b = files(ours), files(theirs)
    assert sorted(a) == sorted(b)
    assert [name for name in a if a[name] != b[name]] == []
    # The writes went through the file write that the fault injection replaces: chunks and metadata.
    assert {"0.0.0", "0.0", ".zarray", ".zgroup", ".zattrs"} <= set(puts)
    assert same_dataset(load_dataset(ours), load_dataset(theirs)) == []
    ds = load_dataset(ours)
    np.testing.assert_array_equal(ds.data["data/point_cloud"], np.concatenate([e.point_cloud for e in eps]))
    np.testing.assert_array_equal(
        ds.data["data/object_stages"], np.concatenate([e.step_extras["object_stages"] for e in eps])
    )


def test_leftovers_of_a_failed_commit_are_cut_and_rewritten_as_zarr_would(tmp_path, monkeypatch):
    eps = episodes()

    def run(path):
        with DemoWriter.create(path, INFO) as w:
            w.append_many(eps[:2])
            w._append_rows("data/action", eps[2].action, 75)  # a commit cut short: one array written
            w.append_many(eps[2:])  # the next commit cuts it back to the committed rows first

    ours, theirs = tmp_path / "ours.zarr", tmp_path / "theirs.zarr"
    run(ours)
    with monkeypatch.context() as m:
        m.setattr(chunk_writes, "_local_root", lambda store_path: None)
        run(theirs)
    a, b = files(ours), files(theirs)
    assert sorted(a) == sorted(b) and [name for name in a if a[name] != b[name]] == []


def test_how_the_episodes_are_split_into_commits_does_not_change_a_byte(tmp_path, layout):
    eps = episodes(64)
    one, each, buffered = tmp_path / "one.zarr", tmp_path / "each.zarr", tmp_path / "buffered.zarr"
    with DemoWriter.create(one, INFO) as w:
        w.append_many(eps)
    with DemoWriter.create(each, INFO) as w:
        for ep in eps:
            w.append(ep)
    with DemoWriter.create(buffered, INFO) as w, BufferedCommits(w, every=4) as commits:
        for ep in eps:
            commits.add(ep)
    assert files(one) == files(each) == files(buffered)


def test_rows_slice_pieces_as_their_join_does_and_view_within_one_piece():
    rng = np.random.default_rng(0)
    for _ in range(200):
        pieces = [rng.normal(size=(int(rng.integers(1, 9)), 2)) for _ in range(int(rng.integers(1, 6)))]
        rows, joined = Rows(pieces), np.concatenate(pieces)
        assert rows.shape == joined.shape and len(rows) == len(joined)
        lo = int(rng.integers(0, len(joined) + 1))
        hi = int(rng.integers(lo, len(joined) + 1))
        got = rows.rows(lo, hi)
        np.testing.assert_array_equal(got, joined[lo:hi])
        starts = np.cumsum([0] + [len(p) for p in pieces])
        k = int(np.searchsorted(starts, lo, side="right")) - 1
        if hi > lo and hi <= starts[k + 1]:  # inside piece k: no copy
            assert np.shares_memory(got, pieces[k])


def test_a_failed_file_write_fails_the_commit_and_no_write_of_it_lands_afterwards(tmp_path, monkeypatch):
    eps = episodes(1024)
    path = tmp_path / "d.zarr"
    real = zarr_local._put
    state = {"n": 0, "in_flight": 0, "failed": False, "late": []}
    guard = threading.Lock()

    def failing(p, value, exclusive=False):
        with guard:
            state["n"] += 1
            n = state["n"]
            if state["failed"]:
                state["late"].append(str(p))
            state["in_flight"] += 1
        try:
            if n == 20:
                raise OSError(28, "No space left on device")
            return real(p, value, exclusive)
        finally:
            with guard:
                state["in_flight"] -= 1

    with DemoWriter.create(path, INFO) as w:
        w.append_many(eps[:2])
        with monkeypatch.context() as m:
            m.setattr(zarr_local, "_put", failing)
            with pytest.raises(OSError, match="No space left"):
                w.append_many(eps[2:])
            with guard:
                assert state["in_flight"] == 0  # every write of the commit had ended when it raised
                state["failed"] = True
    assert state["late"] == []
    with pytest.raises(MalformedDatasetError, match="unfinished write"):
        load_dataset(path)
    with DemoWriter.open(path) as w:
        assert w.num_episodes == 2
        w.append_many(eps[2:])
    ref = tmp_path / "ref.zarr"
    with DemoWriter.create(ref, INFO) as w:
        w.append_many(eps[:2])
        w.append_many(eps[2:])
    assert files(path) == files(ref)


def test_a_forked_child_writes_after_its_parent_used_the_pool(tmp_path):
    eps = episodes(1024)
    with DemoWriter.create(tmp_path / "parent.zarr", INFO) as w:
        w.append_many(eps)  # the pool's threads now exist in this process
    pid = os.fork()
    if pid == 0:  # the child: the inherited pool has no threads; a new one must be made
        code = 1
        try:
            with DemoWriter.create(tmp_path / "child.zarr", INFO) as w:
                w.append_many(eps)
            code = 0
        finally:
            os._exit(code)
    deadline_steps = 600  # 60 s: a child waiting on threads it does not have would never end
    for _ in range(deadline_steps):
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        threading.Event().wait(0.1)
    else:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
        pytest.fail("the forked writer hung")
    assert os.waitstatus_to_exitcode(status) == 0
    assert files(tmp_path / "child.zarr") == files(tmp_path / "parent.zarr")


def test_a_dataset_written_here_reads_with_the_pristine_zarr_api(tmp_path):
    import zarr

    eps = episodes()
    path = tmp_path / "d.zarr"
    write_pattern(path, eps)
    root = zarr.open_group(str(path), mode="r", zarr_format=2)
    np.testing.assert_array_equal(root["data/agent_pos"][:], np.concatenate([e.agent_pos for e in eps]))
    np.testing.assert_array_equal(root["meta/episode_ends"][:], np.cumsum(LENGTHS))
    shutil.rmtree(path)
