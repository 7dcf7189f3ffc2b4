"""The one-pass segment-and-transform against its numpy reference, and its three builds against each other."""

import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demogen_gym.generation import segment_transform
from demogen_gym.generation.segment_transform import KERNEL_ENV, transform_segments, transform_segments_numpy


def case(dim, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.5, 0.5, (12, 64, dim)).astype(np.float32)
    frames = rng.integers(0, 12, 30)  # repeated and reordered source frames (holds, re-timing)
    group = rng.integers(0, 3, (12, 64)).astype(np.int8)
    T = np.tile(np.eye(4), (30, 3, 1, 1))
    T[:, :, :3, :3] = Rotation.random(90, random_state=seed).as_matrix().reshape(30, 3, 3, 3)
    T[:, :, :3, 3] = rng.uniform(-0.2, 0.2, (30, 3, 3))
    return points, frames, group, T


@pytest.mark.parametrize("dim", [3, 6])
def test_kernel_matches_the_reference_and_the_definition(dim):
    points, frames, group, T = case(dim)
    fast = transform_segments(points, frames, group, T)
    ref = transform_segments_numpy(points, frames, group, T)
    assert fast.shape == (30, 64, dim) and fast.dtype == np.float32
    np.testing.assert_allclose(fast, ref, atol=1e-6, rtol=0)
    # The definition, in float64: each point by its own segment's transform; colours copied.
    g = group[frames]
    src = points[frames].astype(np.float64)
    Tp = T[np.arange(30)[:, None], g]
    expected = np.einsum("fpij,fpj->fpi", Tp[..., :3, :3], src[..., :3]) + Tp[..., :3, 3]
    np.testing.assert_allclose(fast[..., :3], expected, atol=1e-6, rtol=0)
    np.testing.assert_array_equal(fast[..., 3:], points[frames][..., 3:])


def test_identity_transforms_give_the_source_bit_for_bit():
    points, frames, group, _ = case(6, seed=1)
    identity = np.tile(np.eye(4), (30, 3, 1, 1))
    np.testing.assert_array_equal(transform_segments(points, frames, group, identity), points[frames])


@pytest.fixture
def build(monkeypatch):
    """Run with one build of the kernel (``build("c")``), chosen afresh."""

    def use(name):
        monkeypatch.setenv(KERNEL_ENV, name)
        monkeypatch.setattr(segment_transform, "_KERNEL", [])
        return segment_transform.kernel_backend()

    return use


@pytest.mark.parametrize("dim", [3, 6])
def test_the_three_builds_give_the_same_bits(build, dim):
    for seed in range(5):
        points, frames, group, T = case(dim, seed)
        out = {}
        for name in ("c", "numba", "numpy"):
            assert build(name) == name
            out[name] = transform_segments(points, frames, group, T)
        assert out["c"].view(np.uint32).tolist() == out["numba"].view(np.uint32).tolist()
        assert out["numpy"].view(np.uint32).tolist() == out["numba"].view(np.uint32).tolist()


def test_no_frames_and_bad_indices(build):
    points, frames, group, T = case(3)
    for name in ("c", "numba", "numpy"):
        build(name)
        assert transform_segments(points, frames[:0], group, T[:0]).shape == (0, 64, 3)
        with pytest.raises(ValueError, match=r"source frames must lie in \[0, 12\)"):
            transform_segments(points, np.full(30, 12), group, T)
        with pytest.raises(ValueError, match=r"segments must lie in \[0, 3\)"):
            transform_segments(points, frames, np.full_like(group, 3), T)
    build("numpy")
    with pytest.raises(ValueError, match="DEMOGEN_SEGMENT_KERNEL='fortran': expected one of c, numba, numpy"):
        build("fortran")


FRESH = (
    "import numpy as np\n"
    "from demogen_gym.generation.segment_transform import kernel_backend, transform_segments\n"
    "transform_segments(np.zeros((1, 4, 3), np.float32), np.zeros(2, np.int64), np.zeros((1, 4), np.int8),"
    " np.tile(np.eye(4), (2, 1, 1, 1)))\n"
    "print(kernel_backend())\n"
)


def test_the_c_build_is_compiled_once_into_the_users_cache(tmp_path):
    """The first process compiles it into the user's cache; a later one loads it, with no compiler at all."""
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    env.pop(KERNEL_ENV, None)
    out = subprocess.run([sys.executable, "-c", FRESH], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == "c"
    (built,) = (tmp_path / "demogen_gym" / "kernels").glob("segment_transform-*.so")
    no_compiler = {**env, "CC": str(tmp_path / "no-such-compiler"), "PATH": ""}
    out = subprocess.run(
        [sys.executable, "-c", FRESH], env=no_compiler, capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "c" and built.is_file()
    # Without a compiler and without the cached build: numba's.
    built.unlink()
    out = subprocess.run(
        [sys.executable, "-c", FRESH], env=no_compiler, capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == "numba"


def test_the_numba_build_is_cached_outside_the_package(tmp_path):
    """A fresh process compiles into (then loads from) the user's cache, not the installed package."""
    code = (
        "import numpy as np\n"
        "from demogen_gym.generation.segment_transform import numba_cache_dir, transform_segments\n"
        "transform_segments(np.zeros((1, 4, 3), np.float32), np.zeros(2, np.int64), np.zeros((1, 4), np.int8),"
        " np.tile(np.eye(4), (2, 1, 1, 1)))\n"
        "print(numba_cache_dir())\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path), KERNEL_ENV: "numba"}
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == str(tmp_path / "demogen_gym" / "numba")
    cached = list((tmp_path / "demogen_gym" / "numba").rglob("*.nbi"))
    assert cached, "no numba index file in the user cache"
