"""Fuzzing the loader (hypothesis): whatever is done to a small dataset's files, only our own errors come out.

Mutations: a flipped byte or a truncation of any file (chunks and zarr metadata), a deleted
file, and a root attribute set to an arbitrary JSON value. ``load_dataset`` must either
return a dataset or raise a :class:`~demogen_gym.exceptions.DemoGenError`; a decoder crash
would kill the test process itself.
"""

import json
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.exceptions import ChunkDigestError, DemoGenError
from tests.test_dataset import INFO, as_earlier_layout, make_episode

JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=6,
)
ATTRS = [
    keys.ATTR_ENV_ID,
    keys.ATTR_OBJECT_NAMES,
    keys.ATTR_ENV_KWARGS,
    keys.ATTR_CAMERA_RESOLUTION,
    keys.ATTR_EPISODES_TRIED,
    keys.ATTR_COMMITTED_EPISODES,
]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "d.zarr"
    with DemoWriter.create(path, INFO) as w:
        w.append_many([make_episode(70, 0), make_episode(5, 1)])
    files = sorted(p.relative_to(path) for p in path.rglob("*") if p.is_file())
    return path, files


def fresh(pristine, tmp_path_factory):
    src, files = pristine
    dst = tmp_path_factory.mktemp("case") / "d.zarr"
    shutil.copytree(src, dst)
    return dst, files


def load_survives(path):
    try:
        load_dataset(path)
    except DemoGenError:
        pass  # the loader's own error: what must come out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), kind=st.sampled_from(["flip", "truncate", "delete"]))
def test_damaged_files_end_in_our_errors(pristine, tmp_path_factory, data, kind):
    path, files = fresh(pristine, tmp_path_factory)
    target = path / data.draw(st.sampled_from(files))
    raw = target.read_bytes()
    if kind == "flip" and raw:
        i = data.draw(st.integers(0, len(raw) - 1))
        bit = data.draw(st.integers(0, 7))
        target.write_bytes(raw[:i] + bytes([raw[i] ^ (1 << bit)]) + raw[i + 1 :])
    elif kind == "truncate":
        target.write_bytes(raw[: data.draw(st.integers(0, max(len(raw) - 1, 0)))])
    else:
        target.unlink()
    load_survives(path)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_edited_attributes_end_in_our_errors(pristine, tmp_path_factory, data):
    path, _ = fresh(pristine, tmp_path_factory)
    attrs = json.loads((path / ".zattrs").read_text())
    name = data.draw(st.sampled_from(ATTRS))
    attrs[name] = data.draw(JSON)
    (path / ".zattrs").write_text(json.dumps(attrs))
    load_survives(path)


def test_200_loads_of_a_truncated_chunk_fail_cleanly(pristine, tmp_path_factory):
    path, files = fresh(pristine, tmp_path_factory)
    for chunk in (path / keys.DATA_POINT_CLOUD).glob("[0-9]*"):
        chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    for _ in range(20):  # their digests are not the committed ones: never decoded
        with pytest.raises(ChunkDigestError, match="'data/point_cloud' chunk 0.0.0: its digest is not the one"):
            load_dataset(path)
    as_earlier_layout(path)  # without digests they reach the checksum (and never blosc), 200 times
    for _ in range(200):
        with pytest.raises(DemoGenError, match="cannot be read"):
            load_dataset(path)
