"""Segment-and-transform of point clouds: every point moved by its segment's transform.

The paper's synthesis moves each source point rigidly with the segment it belongs to (the
robot, or an object to-do / doing / done). Written with numpy it is a gathered copy of the
source frames, a batched matrix product over all points, and one fancy-indexed overwrite
per object — four passes over the output and a dozen temporaries per demo. This is one
pass: for each output frame and point, read the source point, pick its segment's 3x4
transform, write the moved point (and copy its colour). Compiled with numba where it is
installed (a dependency of the core); the numpy path is kept as the reference and the
fallback, and the two agree to float32 rounding (tested, ≤ 1e-6 m).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["numba_cache_dir", "transform_segments", "transform_segments_numpy"]


def transform_segments_numpy(
    points: NDArray[np.float32], frames: NDArray[np.int64], group: NDArray[np.int8], transforms: NDArray[np.floating]
) -> NDArray[np.float32]:
    """Reference implementation of :func:`transform_segments` (numpy, several passes)."""
    clouds = points[frames].astype(np.float32, copy=True)
    xyz = clouds[..., :3]
    T = np.asarray(transforms, np.float32)
    g = group[frames]
    out = np.matmul(xyz, np.swapaxes(T[:, 0, :3, :3], 1, 2)) + T[:, 0, None, :3, 3]
    for k in range(1, T.shape[1]):
        f, p = np.nonzero(g == k)
        if len(f):
            out[f, p] = np.einsum("mij,mj->mi", T[f, k, :3, :3], xyz[f, p]) + T[f, k, :3, 3]
    clouds[..., :3] = out
    return clouds


def _body(points, frames, group, T, out):  # pragma: no cover - compiled by numba
    n_pts, dim = points.shape[1], points.shape[2]
    for t in range(frames.shape[0]):
        s = frames[t]
        for p in range(n_pts):
            g = group[s, p]
            x, y, z = points[s, p, 0], points[s, p, 1], points[s, p, 2]
            out[t, p, 0] = T[t, g, 0, 0] * x + T[t, g, 0, 1] * y + T[t, g, 0, 2] * z + T[t, g, 0, 3]
            out[t, p, 1] = T[t, g, 1, 0] * x + T[t, g, 1, 1] * y + T[t, g, 1, 2] * z + T[t, g, 1, 3]
            out[t, p, 2] = T[t, g, 2, 0] * x + T[t, g, 2, 1] * y + T[t, g, 2, 2] * z + T[t, g, 2, 3]
            for c in range(3, dim):
                out[t, p, c] = points[s, p, c]


_KERNEL: list = []
"""The compiled kernel, made on the first call (``[None]`` without numba): importing numba is a
third of the package's start-up, and a process that never synthesises a cloud need not pay it."""


def numba_cache_dir() -> Path:
    """Where the compiled kernel is cached: ``$NUMBA_CACHE_DIR``, else the user's cache folder.

    numba's default is a ``__pycache__`` beside this file, inside the installed package, which a
    read-only install cannot keep (every process would compile again).
    """
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(os.environ.get("NUMBA_CACHE_DIR") or Path(base) / "demogen_gym" / "numba")


def _kernel():  # noqa: ANN202 - a numba dispatcher, or None
    if not _KERNEL:
        # numba reads its cache folder once, at import; a folder the user set wins.
        os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_dir()))
        try:
            import numba
        except ImportError:  # pragma: no cover - numba is a core dependency; keep working without it
            _KERNEL.append(None)
        else:
            _KERNEL.append(numba.njit(cache=True, nogil=True)(_body))
    return _KERNEL[0]


def transform_segments(
    points: NDArray[np.float32], frames: NDArray[np.int64], group: NDArray[np.int8], transforms: NDArray[np.floating]
) -> NDArray[np.float32]:
    """Moved clouds: ``out[t, p] = T[t, g] · points[frames[t], p]`` with ``g = group[frames[t], p]``.

    Args:
        points: ``(S, N, D)`` source clouds (xyz first; other channels are copied).
        frames: ``(F,)`` source frame of each output frame.
        group: ``(S, N)`` segment of each source point, in ``[0, G)``.
        transforms: ``(F, G, 4, 4)`` (or ``(F, G, 3, 4)``) per output frame and segment.

    Returns:
        ``(F, N, D)`` float32 clouds.
    """
    kernel = _kernel()
    if kernel is None:
        return transform_segments_numpy(points, frames, group, transforms)
    T = np.ascontiguousarray(np.asarray(transforms, np.float32)[:, :, :3, :])
    out = np.empty((len(frames), points.shape[1], points.shape[2]), np.float32)
    kernel(np.ascontiguousarray(points, np.float32), np.asarray(frames, np.int64), group, T, out)
    return out
