"""Chunk digests by position (issue 37 item 6): a moved, swapped or edited chunk is refused on load.

Fault injection on small datasets: two chunks of one array swapped, a chunk put in another
array's place, an edit that keeps Fletcher-32 valid (only the digest can see it), the manifest
deleted or damaged, and a writer killed at each point of its commit protocol (and of its
resume) whose rerun must finish the dataset an uninterrupted run writes, chunk for chunk.
Without digests (a dataset of the earlier layout) the same swaps and edits load silently.
"""

import json
import re
import shutil
import threading

import numcodecs
import numpy as np
import pytest
import zarr
import zarr.storage._local as zarr_local

from demogen_gym.data import chunk_writes, digests, keys
from demogen_gym.data import dataset as dataset_module
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.exceptions import ChunkDigestError, MalformedDatasetError
from tests.reliability_tools import same_dataset
from tests.test_dataset import INFO, as_earlier_layout, make_episode

# Lengths crossing the 64-row chunks: appends rewrite partial chunks that hold committed rows.
LENGTHS = (70, 5, 64, 30, 9)
EPISODES = [make_episode(t, s) for s, t in enumerate(LENGTHS)]
STEP_ARRAYS = (keys.DATA_POINT_CLOUD, keys.DATA_AGENT_POS, keys.DATA_ACTION, f"{keys.DATA_GROUP}/{keys.POINT_LABELS}")
REFUSED = "its digest is not the one committed (moved, swapped or edited)"


@pytest.fixture(scope="module", autouse=True)
def small_chunks():
    """Every per-step array in 64-row chunks (the clouds' layout): the cases here need arrays of several chunks.

    With the default layout the short rows of these small episodes would fit in one chunk.
    """
    with pytest.MonkeyPatch.context() as m:
        m.setattr(dataset_module, "_CHUNK_BYTES", 0)
        yield


def commits(writer, episodes=EPISODES):
    """The commits of every run here: two, then two, then one episode."""
    for batch in (episodes[:2], episodes[2:4], episodes[4:]):
        writer.append_many(batch)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    path = tmp_path_factory.mktemp("digests") / "d.zarr"
    with DemoWriter.create(path, INFO) as w:
        commits(w)
    return path


@pytest.fixture
def dataset(pristine, tmp_path):
    path = tmp_path / "d.zarr"
    shutil.copytree(pristine, path)  # the manifest's keys are relative: a copy is as valid
    return path


def manifest(path):
    return json.loads((path / keys.DIGESTS_FILE).read_text())


def chunk_files(path, key):
    return sorted((path / key).glob("[0-9]*"), key=lambda p: tuple(int(i) for i in p.name.split(".")))


def refused(path, key, chunk, message=REFUSED):
    """Assert the load fails naming the file, the array and the chunk, on one line."""
    with pytest.raises(ChunkDigestError) as err:
        load_dataset(path)
    assert str(err.value) == f"{path}: key {key!r} chunk {chunk}: {message}"


def edit_keeping_checksum(chunk, dtype, index, delta):
    """Change one stored value, re-encoding the chunk as zarr does: blosc, then a fresh Fletcher-32."""
    blosc = numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE)
    values = np.frombuffer(blosc.decode(numcodecs.Fletcher32().decode(chunk.read_bytes())), dtype).copy()
    values[index] += delta
    chunk.write_bytes(bytes(numcodecs.Fletcher32().encode(blosc.encode(values))))


def test_every_committed_chunk_has_its_digest_by_position(dataset):
    doc = manifest(dataset)
    assert doc[keys.DIGESTS_HASH] == digests.HASH and doc[keys.DIGESTS_COMMITTED] == len(EPISODES)
    group = zarr.open_group(str(dataset), mode="r")
    assert group[keys.META_GROUP].attrs[keys.ATTR_CHUNK_DIGESTS] == keys.DIGESTS_FILE
    assert keys.ATTR_CHUNK_DIGESTS not in group.attrs  # the root attributes are what they were
    listed = {f"{g}/{name}" for g in (keys.DATA_GROUP, keys.META_GROUP) for name, _ in group[g].arrays()}
    assert set(doc[keys.DIGESTS_ARRAYS]) == listed
    for key, entry in doc[keys.DIGESTS_ARRAYS].items():
        files = {p.name: p for p in (dataset / key).glob("[0-9]*")}
        assert set(entry[keys.DIGESTS_CHUNKS]) == set(files), key  # every chunk, nothing else
        for name, value in entry[keys.DIGESTS_CHUNKS].items():
            assert value == digests.chunk_digest(files[name].read_bytes()), (key, name)
        rows = entry[keys.DIGESTS_ROWS]
        assert rows == group[key].shape[0]
        start = rows - rows % group[key].chunks[0]  # the tail: the last chunk's rows, decoded
        assert entry.get(keys.DIGESTS_TAIL) == (digests.rows_digest(group[key][start:]) if start < rows else None)
    assert load_dataset(dataset).num_episodes == len(EPISODES)


def test_two_swapped_chunks_of_one_array_are_refused_and_load_silently_without_digests(dataset, tmp_path):
    rng = np.random.default_rng(0)
    silent = 0
    for trial in range(10):
        case = tmp_path / f"swap{trial}.zarr"
        shutil.copytree(dataset, case)
        key = STEP_ARRAYS[rng.integers(len(STEP_ARRAYS))]
        files = chunk_files(case, key)
        a, b = sorted(rng.choice(len(files), 2, replace=False))
        x, y = files[a].read_bytes(), files[b].read_bytes()
        files[a].write_bytes(y)
        files[b].write_bytes(x)
        refused(case, key, files[a].name)  # the first of the two in the array's order
        try:
            load_dataset(as_earlier_layout(case))
            silent += 1  # a different array, no error: what the digests are for
        except MalformedDatasetError:
            pass  # the last, partial chunk moved inward shows its fill values
    assert silent >= 1


def test_a_chunk_in_another_arrays_place_is_refused(dataset, tmp_path):
    copied = tmp_path / "copied.zarr"
    shutil.copytree(dataset, copied)
    # Same shape and dtype: the checksum and the codecs pass it.
    shutil.copyfile(copied / keys.DATA_AGENT_POS / "1.0", copied / keys.DATA_ACTION / "1.0")
    refused(copied, keys.DATA_ACTION, "1.0")
    moved = tmp_path / "moved.zarr"
    shutil.copytree(dataset, moved)
    (moved / keys.DATA_ACTION / "0.0").replace(moved / keys.DATA_AGENT_POS / "0.0")
    refused(moved, keys.DATA_AGENT_POS, "0.0")  # the first array read with a wrong chunk
    shutil.copyfile(dataset / keys.DATA_AGENT_POS / "0.0", moved / keys.DATA_AGENT_POS / "0.0")
    with pytest.raises(MalformedDatasetError, match="'data/action' is truncated"):
        load_dataset(moved)  # the moved-away chunk: a hole where it was


@pytest.mark.parametrize(
    ("key", "chunk", "dtype", "index"),
    [
        (keys.DATA_POINT_CLOUD, "1.0.0", "<f4", 5),
        (keys.DATA_ACTION, "0.0", "<f4", 17),
        (f"{keys.DATA_GROUP}/{keys.POINT_LABELS}", "2.0", "<i2", 3),
        (keys.META_INITIAL_OBJECT_POSES, "0.0.0", "<f8", 0),
        (keys.META_EPISODE_SEEDS, "0", "<i8", 4),
    ],
)
def test_an_edit_that_keeps_the_checksum_valid_is_refused(dataset, tmp_path, key, chunk, dtype, index):
    before = load_dataset(dataset)
    edit_keeping_checksum(dataset / key / chunk, dtype, index, 1)
    refused(dataset, key, chunk)
    # The checksum alone passes it: a dataset of the earlier layout loads it as a different array.
    after = load_dataset(as_earlier_layout(dataset))
    assert same_dataset(before, after) == [key]


def test_a_missing_or_damaged_manifest_is_an_error(dataset, tmp_path):
    where = f"{dataset}: chunk digest manifest {keys.DIGESTS_FILE!r}"
    file = dataset / keys.DIGESTS_FILE
    good = file.read_text()

    def fails(match):
        with pytest.raises(ChunkDigestError, match=match) as err:
            load_dataset(dataset)
        assert "\n" not in str(err.value) and str(dataset) in str(err.value)

    file.unlink()
    fails(f"^{where} is missing \\(the dataset was written with one")
    file.write_text(good[: len(good) // 2])
    fails(f"^{where} is damaged \\(not JSON")
    doc = json.loads(good)
    doc[keys.DIGESTS_VERSION] = 2
    file.write_text(json.dumps(doc))
    fails(f"^{where}: version 2 .* is not the one this demogen-gym reads")

    def edited(fn):
        doc = json.loads(good)
        fn(doc[keys.DIGESTS_ARRAYS])
        file.write_text(json.dumps(doc))

    edited(lambda arrays: arrays[keys.DATA_ACTION][keys.DIGESTS_CHUNKS].pop("1.0"))
    fails(r"key 'data/action' chunk 1\.0: no digest in 'chunk_digests.json' \(a damaged manifest\)")
    edited(lambda arrays: arrays.pop(keys.DATA_AGENT_POS))
    fails(r"key 'data/agent_pos': no chunk digests were committed for it")
    edited(lambda arrays: arrays[keys.DATA_ACTION][keys.DIGESTS_CHUNKS].update({"1.0": "0" * 64}))
    fails(r"key 'data/action' chunk 1\.0: its digest is not the one committed")
    edited(lambda arrays: arrays[keys.DATA_ACTION].update({keys.DIGESTS_ROWS: -1}))
    fails(r"is damaged \('data/action': 'rows' = -1 is not a count\)")
    file.write_text(good)
    shutil.rmtree(dataset / keys.DATA_GROUP / keys.POINT_LABELS)  # optional: would load without it
    fails(r"key 'data/point_labels' has 178 committed rows in 'chunk_digests.json' but is not in the dataset")


def test_a_manifest_of_an_earlier_commit_is_stale(tmp_path):
    path = tmp_path / "d.zarr"
    with DemoWriter.create(path, INFO) as w:
        w.append_many(EPISODES[:2])
        old = (path / keys.DIGESTS_FILE).read_text()
        w.append_many(EPISODES[2:4])
    (path / keys.DIGESTS_FILE).write_text(old)
    with pytest.raises(ChunkDigestError, match=r"was written for 2 committed episodes, but 4 are committed"):
        load_dataset(path)


def test_a_dataset_without_digests_still_loads_and_gains_them_when_resumed(dataset, pristine):
    """Datasets written before chunk digests (the committed benchmark data) load as they did."""
    as_earlier_layout(dataset)
    assert not same_dataset(load_dataset(pristine), load_dataset(dataset))
    extra = make_episode(12, 9)
    with DemoWriter.open(dataset) as w:
        w.append(extra)
    assert keys.DIGESTS_COMMITTED in manifest(dataset)
    ds = load_dataset(dataset)
    np.testing.assert_array_equal(ds.episode(len(EPISODES)).action, extra.action)
    shutil.copyfile(dataset / keys.DATA_ACTION / "0.0", dataset / keys.DATA_ACTION / "1.0")
    refused(dataset, keys.DATA_ACTION, "1.0")  # its older chunks are checked from now on too


class Killed(BaseException):
    """A kill at a point of the commit protocol (a BaseException: nothing in the writer catches it)."""


def _die_at_put(k):
    """Killed right after the commit's ``k``-th file write (zarr's atomic file write, which every file goes through)."""
    real = zarr_local._put
    calls = []
    guard = threading.Lock()  # the chunks are written from a pool

    def dying(path, value, exclusive=False):
        with guard:
            calls.append(path)
            n = len(calls)
        out = real(path, value, exclusive)
        if n == k:  # after this file is on disk
            raise Killed(str(path))
        return out

    return "_put", dying


def _die_after_batch(k):
    """Killed after the commit's ``k``-th batch of arrays is on disk (the second holds the episode ends)."""
    real = chunk_writes.append_rows
    calls = []

    def dying(items):
        out = real(items)
        calls.append(len(items))
        if len(calls) == k:
            raise Killed(f"batch {k}")
        return out

    return dying


def _manifest_killed(mid_write):
    real = digests.write_manifest

    def dying(root, m):
        if mid_write:  # the temp file written, the rename not done
            (root / f"{keys.DIGESTS_FILE}.0123abcd.partial").write_text(m.to_json()[:100])
        else:
            real(root, m)  # published; the committed count is not written yet
        raise Killed("manifest")

    return dying


def _killed(*_):
    raise Killed("truncate")


# Every point of a commit at which a kill leaves a different state. A commit of this layout writes
# the new shapes of 8 arrays (4 per step, 4 per episode), then their chunks, then the episode ends'
# shape and chunk, the manifest and the committed count.
KILL_POINTS = {
    "the first new shape": lambda m: m.setattr(zarr_local, *_die_at_put(1)),
    "every new shape, no chunk": lambda m: m.setattr(zarr_local, *_die_at_put(8)),
    "half the chunks": lambda m: m.setattr(zarr_local, *_die_at_put(12)),
    "the arrays but the episode ends": lambda m: m.setattr("demogen_gym.data.dataset.append_rows", _die_after_batch(1)),
    "after the episode ends": lambda m: m.setattr("demogen_gym.data.dataset.append_rows", _die_after_batch(2)),
    "writing the manifest": lambda m: m.setattr("demogen_gym.data.dataset.write_manifest", _manifest_killed(True)),
    "after the manifest": lambda m: m.setattr("demogen_gym.data.dataset.write_manifest", _manifest_killed(False)),
}


@pytest.fixture(scope="module")
def uninterrupted(pristine):
    return load_dataset(pristine), manifest(pristine)


@pytest.mark.parametrize("point", sorted(KILL_POINTS))
@pytest.mark.parametrize("resume_killed", [False, True], ids=["resumed", "resume-killed-too"])
def test_a_writer_killed_in_its_commit_is_finished_by_a_resume(
    tmp_path, monkeypatch, uninterrupted, point, resume_killed
):
    expected, expected_manifest = uninterrupted
    path = tmp_path / "d.zarr"
    w = DemoWriter.create(path, INFO)
    w.append_many(EPISODES[:2])
    with monkeypatch.context() as m:
        KILL_POINTS[point](m)
        with pytest.raises(Killed):
            w.append_many(EPISODES[2:4])
    w.close()  # what the OS does with a dead writer's lock
    # A consistent state: the unfinished commit is refused without repair, never as a bad digest ...
    with pytest.raises(MalformedDatasetError, match="unfinished write") as err:
        load_dataset(path)
    assert not isinstance(err.value, ChunkDigestError)
    # ... and the committed part reads, checked, with repair.
    assert load_dataset(path, repair=True).num_episodes == 2
    if resume_killed:  # the resume killed too, after its manifest, before it truncates
        with monkeypatch.context() as m:
            m.setattr(DemoWriter, "_truncate_uncommitted", _killed)
            with pytest.raises(Killed):
                DemoWriter.open(path)  # (it releases its lock, as the OS would)
        assert load_dataset(path, repair=True).num_episodes == 2
    with DemoWriter.open(path) as w:
        assert w.num_episodes == 2
        w.append_many(EPISODES[2:4])
        w.append_many(EPISODES[4:])
    assert not list(path.rglob("*.partial"))
    assert same_dataset(expected, load_dataset(path)) == []
    assert manifest(path) == expected_manifest  # chunk for chunk the same bytes


def test_a_repair_accepts_a_rewritten_last_chunk_only_with_its_committed_rows_intact(tmp_path, monkeypatch):
    path = tmp_path / "d.zarr"
    w = DemoWriter.create(path, INFO)
    w.append_many(EPISODES[:2])  # 75 rows: data chunk 1 holds rows 64..74, partial
    with monkeypatch.context() as m:
        m.setattr("demogen_gym.data.dataset.append_rows", _die_after_batch(1))  # every array but the episode ends
        with pytest.raises(Killed):
            w.append_many(EPISODES[2:4])
    w.close()
    chunk = path / keys.DATA_ACTION / "1.0"
    assert (
        digests.chunk_digest(chunk.read_bytes())
        != manifest(path)[keys.DIGESTS_ARRAYS][keys.DATA_ACTION][keys.DIGESTS_CHUNKS]["1.0"]
    )  # rewritten by the unfinished commit
    assert load_dataset(path, repair=True).num_episodes == 2
    edit_keeping_checksum(chunk, "<f4", 8 * 3, 1)  # row 67: committed
    with pytest.raises(ChunkDigestError, match=rf"key 'data/action' chunk 1\.0: {re.escape(REFUSED)}"):
        load_dataset(path, repair=True)
    with pytest.raises(ChunkDigestError):
        DemoWriter.open(path)
