import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from demogen_gym.data import keys
from demogen_gym.data.dataset import BufferedCommits, DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.exceptions import ChunkDigestError, DatasetError, MalformedDatasetError, MissingKeyError

INFO = DatasetInfo(
    env_id="DemoGen/PickCube-v0",
    env_kwargs={"point_labels": True},
    object_names=("cube",),
    camera_intrinsics=np.eye(3),
    camera_extrinsics=np.eye(4),
    camera_resolution=(128, 128),
)


def make_episode(t, seed, n=16):
    rng = np.random.default_rng(seed)
    return Episode(
        point_cloud=rng.normal(size=(t, n, 3)).astype(np.float32),
        agent_pos=rng.normal(size=(t, 8)).astype(np.float32),
        action=rng.normal(size=(t, 8)).astype(np.float32),
        initial_object_poses=rng.normal(size=(1, 7)),
        first_frame_labels=rng.integers(0, 2, n).astype(np.int32),
        seed=seed,
        point_labels=rng.integers(0, 2, (t, n)).astype(np.int32),
        extras={"target": rng.normal(size=(1, 7))},
    )


def write(path, episodes):
    w = DemoWriter.create(path, INFO, overwrite=True)
    for ep in episodes:
        w.append(ep)
    return w


def as_earlier_layout(path):
    """Make ``path`` a dataset of the layout before chunk digests (neither the manifest nor the meta attribute).

    For tests that edit chunks on purpose to reach the checks behind the digests (which hold for
    datasets of that layout, and for anything a writer committed wrong).
    """
    (Path(path) / keys.DIGESTS_FILE).unlink()
    del zarr.open_group(str(path), mode="r+")[keys.META_GROUP].attrs[keys.ATTR_CHUNK_DIGESTS]
    return path


def test_round_trip(tmp_path):
    eps = [make_episode(5, 0), make_episode(300, 1), make_episode(7, 2)]
    write(tmp_path / "d.zarr", eps)
    ds = load_dataset(tmp_path / "d.zarr")
    assert ds.num_episodes == 3 and ds.num_steps == 312
    np.testing.assert_array_equal(ds.episode_ends, [5, 305, 312])
    for i, ep in enumerate(eps):
        got = ds.episode(i)
        for field in (
            "point_cloud",
            "agent_pos",
            "action",
            "initial_object_poses",
            "first_frame_labels",
            "point_labels",
        ):
            np.testing.assert_array_equal(getattr(got, field), getattr(ep, field))
        assert got.seed == ep.seed
        np.testing.assert_array_equal(got.extras["target"], ep.extras["target"])
    assert ds.info.env_id == INFO.env_id and ds.info.object_names == ("cube",)
    assert ds.info.env_kwargs == {"point_labels": True}


def test_layout_is_replay_buffer_compatible(tmp_path):
    """What diffusion_policy / DP3's ReplayBuffer reads: zarr v2, data/<key> over time, meta/episode_ends."""
    write(tmp_path / "d.zarr", [make_episode(4, 0), make_episode(6, 1)])
    root = zarr.open_group(str(tmp_path / "d.zarr"), mode="r", zarr_format=2)
    assert (tmp_path / "d.zarr" / ".zgroup").exists()
    assert root["data/point_cloud"].shape == (10, 16, 3)
    assert root["data/agent_pos"].shape == (10, 8) and root["data/action"].shape == (10, 8)
    assert root["meta/episode_ends"][:].tolist() == [4, 10]
    assert json.loads((tmp_path / "d.zarr" / "data" / "action" / ".zarray").read_text())["zarr_format"] == 2


def test_missing_key_names_file_and_key(tmp_path):
    path = tmp_path / "d.zarr"
    write(path, [make_episode(4, 0)])
    shutil.rmtree(path / "data" / "agent_pos")
    with pytest.raises(MissingKeyError, match=r"d\.zarr: missing key 'data/agent_pos'"):
        load_dataset(path)


def test_truncated_file_is_rejected(tmp_path):
    path = tmp_path / "d.zarr"
    write(path, [make_episode(300, 0), make_episode(300, 1)])
    chunks = sorted((path / "data" / "point_cloud").glob("[0-9]*"))
    chunks[-1].unlink()  # a chunk lost
    n = len(chunks)
    with pytest.raises(MalformedDatasetError, match=rf"'data/point_cloud' is truncated: {n - 1} of {n} chunks"):
        load_dataset(path)
    write(path, [make_episode(300, 0)])
    chunk = sorted((path / "data" / "action").glob("[0-9]*"))[0]
    chunk.write_bytes(chunk.read_bytes()[:20])  # a chunk cut short
    # Its digest is not the committed one: it is never decoded.
    with pytest.raises(ChunkDigestError, match=r"'data/action' chunk 0\.0: its digest is not the one committed"):
        load_dataset(path)
    # Blosc alone may decode a cut chunk to plausible numbers; without digests the chunk checksum catches it.
    with pytest.raises(MalformedDatasetError, match=r"'data/action' cannot be read .*checksum"):
        load_dataset(as_earlier_layout(path))


def test_inconsistent_episode_ends_are_rejected(tmp_path):
    path = tmp_path / "d.zarr"
    write(path, [make_episode(4, 0), make_episode(4, 1)])
    root = zarr.open_group(str(path), mode="r+")
    root["meta/episode_ends"][:] = [4, 12]
    with pytest.raises(ChunkDigestError, match="'meta/episode_ends' chunk 0: its digest is not the one committed"):
        load_dataset(path)
    as_earlier_layout(path)  # the checks behind the digests
    with pytest.raises(MalformedDatasetError, match="has 8 rows but 'meta/episode_ends' says 12"):
        load_dataset(path)
    root["meta/episode_ends"][:] = [4, 4]
    with pytest.raises(MalformedDatasetError, match="strictly increasing"):
        load_dataset(path)


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="no such dataset"):
        load_dataset(tmp_path / "nope.zarr")
    (tmp_path / "junk.zarr").mkdir()
    with pytest.raises(DatasetError, match="junk.zarr"):
        load_dataset(tmp_path / "junk.zarr")


def test_create_refuses_to_overwrite(tmp_path):
    write(tmp_path / "d.zarr", [make_episode(3, 0)])
    with pytest.raises(DatasetError, match="already exists"):
        DemoWriter.create(tmp_path / "d.zarr", INFO)


_KILLED_WRITER = """
import os, sys, numpy as np
sys.path.insert(0, {root!r})
from tests.test_dataset import make_episode, write
from demogen_gym.data.dataset import DemoWriter
import zarr.storage._local as local
w = write({path!r}, [make_episode(5, 0), make_episode(6, 1)])
real = local._put
calls = []
def dying_put(path, value, exclusive=False):
    calls.append(path)
    out = real(path, value, exclusive)
    if len(calls) >= 12:  # the new shapes and some chunks of the third episode on disk, before its commit
        os._exit(9)  # (>=: the chunks are written from a pool, two threads may count past 12 together)
    return out
local._put = dying_put
w.append(make_episode(7, 2))
"""


def test_killed_writer_loses_nothing(tmp_path):
    path = tmp_path / "d.zarr"
    code = _KILLED_WRITER.format(root=str(Path(__file__).parents[1]), path=str(path))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 9, proc.stderr
    with pytest.raises(MalformedDatasetError, match="unfinished write"):
        load_dataset(path)
    ds = load_dataset(path, repair=True)
    assert ds.num_episodes == 2 and ds.num_steps == 11
    w = DemoWriter.open(path)
    w.append(make_episode(7, 2))
    ds = load_dataset(path)
    assert ds.num_episodes == 3 and ds.episode_ends.tolist() == [5, 11, 18]
    np.testing.assert_array_equal(ds.episode(2).action, make_episode(7, 2).action)
    np.testing.assert_array_equal(ds.episode(1).action, make_episode(6, 1).action)


def test_episode_validates_shapes(tmp_path):
    ep = make_episode(3, 0)
    with pytest.raises(ValueError, match=r"agent_pos must be \(T=3, D\)"):
        Episode(ep.point_cloud, ep.agent_pos[:2], ep.action, ep.initial_object_poses, ep.first_frame_labels)
    # The width is the dataset's layout's: the writer refuses a 7-wide proprio for SINGLE_ARM.
    narrow = Episode(ep.point_cloud, ep.agent_pos[:, :7], ep.action, ep.initial_object_poses, ep.first_frame_labels)
    with pytest.raises(DatasetError, match=r"agent_pos has 7 entries per step, but .* 'single_arm' has 8"):
        write(tmp_path / "d.zarr", [narrow])
    assert ep.length == 3
    assert keys.DATA_ACTION == "data/action"


def test_append_many_is_one_commit_with_the_same_content(tmp_path):
    eps = [make_episode(5, 0), make_episode(9, 1), make_episode(3, 2)]
    one = write(tmp_path / "one.zarr", eps)
    many = DemoWriter.create(tmp_path / "many.zarr", INFO)
    many.append_many(eps[:2])
    many.append_many(eps[2:])
    assert one.num_episodes == many.num_episodes == 3
    a, b = load_dataset(tmp_path / "one.zarr"), load_dataset(tmp_path / "many.zarr")
    for key in a.data:
        np.testing.assert_array_equal(a.data[key], b.data[key])
    for key in a.meta:
        np.testing.assert_array_equal(a.meta[key], b.meta[key])
    odd = make_episode(4, 3)
    odd = Episode(odd.point_cloud, odd.agent_pos, odd.action, odd.initial_object_poses, odd.first_frame_labels)
    with pytest.raises(DatasetError, match="same keys"):
        many.append_many([make_episode(4, 4), odd])
    assert load_dataset(tmp_path / "many.zarr").num_episodes == 3


def test_buffered_commits_batch_by_count_and_time_with_the_same_content(tmp_path):
    eps = [make_episode(4 + i % 3, i) for i in range(7)]
    write(tmp_path / "ref.zarr", eps).close()
    sizes = []
    with DemoWriter.create(tmp_path / "by_count.zarr", INFO) as w:
        with BufferedCommits(w, every=3, seconds=1e9, on_commit=sizes.append) as commits:
            for ep in eps:
                commits.add(ep)
    assert sizes == [3, 3, 1]  # the last, partial batch is committed at close
    by_time = []
    with DemoWriter.create(tmp_path / "by_time.zarr", INFO) as w:
        with BufferedCommits(w, seconds=0.0, on_commit=by_time.append) as commits:
            for ep in eps:
                commits.add(ep)
    assert by_time == [1] * 7  # every add is past the time limit
    ref = load_dataset(tmp_path / "ref.zarr")
    for name in ("by_count", "by_time"):
        got = load_dataset(tmp_path / f"{name}.zarr")
        assert got.num_episodes == 7
        for key in ref.data:
            np.testing.assert_array_equal(ref.data[key], got.data[key])
        for key in ref.meta:
            np.testing.assert_array_equal(ref.meta[key], got.meta[key])


def test_buffered_commits_raise_a_failed_commit_and_commit_nothing_after_it(tmp_path):
    odd = make_episode(4, 3)
    odd = Episode(odd.point_cloud, odd.agent_pos, odd.action, odd.initial_object_poses, odd.first_frame_labels)
    with DemoWriter.create(tmp_path / "d.zarr", INFO) as w:
        commits = BufferedCommits(w, every=1, seconds=1e9)
        commits.add(odd)
        with pytest.raises(DatasetError, match="appears only from episode 1"):
            commits.add(make_episode(4, 0))  # a key the committed episode lacks: the writer refuses it
            commits.add(make_episode(4, 1))  # raises here if the thread failed already, else is skipped
            commits.close()
        with pytest.raises(DatasetError, match="appears only from episode 1"):
            commits.close()  # the error stays until handled, nothing more is committed
    assert load_dataset(tmp_path / "d.zarr", repair=True).num_episodes == 1  # the refused rows are uncommitted
