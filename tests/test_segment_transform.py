"""The one-pass segment-and-transform against its numpy reference."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demogen_gym.generation.segment_transform import transform_segments, transform_segments_numpy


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


def test_the_kernel_is_cached_outside_the_package(tmp_path):
    """A fresh process compiles into (then loads from) the user's cache, not the installed package."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from demogen_gym.generation.segment_transform import numba_cache_dir, transform_segments\n"
        "transform_segments(np.zeros((1, 4, 3), np.float32), np.zeros(2, np.int64), np.zeros((1, 4), np.int8),"
        " np.tile(np.eye(4), (2, 1, 1, 1)))\n"
        "print(numba_cache_dir())\n"
    )
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path)}
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.strip() == str(tmp_path / "demogen_gym" / "numba")
    cached = list((tmp_path / "demogen_gym" / "numba").rglob("*.nbi"))
    assert cached, "no numba index file in the user cache"
