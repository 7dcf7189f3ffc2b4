"""Segment-and-transform of point clouds: every point moved by its segment's transform.

The paper's synthesis moves each source point rigidly with the segment it belongs to (the
robot, or an object to-do / doing / done). Written with numpy it is a gathered copy of the
source frames, a batched matrix product over all points, and one fancy-indexed overwrite
per object — four passes over the output and a dozen temporaries per demo. This is one
pass: for each output frame and point, read the source point, pick its segment's 3x4
transform, write the moved point (and copy its colour).

Three builds of the same loop, in float32 with the same operation order, hence the same bits
(tested): a C function compiled once per machine into the user's cache folder and loaded with
ctypes (the default: loading it costs ~1 ms, where numba's import and the load of its cached
kernel cost ~1 s of a process's first call, several times the synthesis itself); numba's,
where no C compiler is found; and numpy's (elementwise, ~5x slower), where neither is.
``DEMOGEN_SEGMENT_KERNEL`` (``c``, ``numba`` or ``numpy``) picks one. The matrix-product path is
kept as the reference of the definition (it agrees to float32 rounding, ≤ 1e-6 m).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "KERNEL_ENV",
    "kernel_backend",
    "kernel_cache_dir",
    "numba_cache_dir",
    "transform_segments",
    "transform_segments_numpy",
]

KERNEL_ENV = "DEMOGEN_SEGMENT_KERNEL"
"""Environment variable naming the kernel build (``c``, ``numba`` or ``numpy``; unset: the first that works)."""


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


def _exact_numpy(points, frames, group, T, out) -> None:  # noqa: ANN001 - the kernel's signature
    """The kernel's loop as numpy passes, in its operation order (float32: the same bits)."""
    src = points[frames]
    g = group[frames]
    x, y, z = src[..., 0], src[..., 1], src[..., 2]
    out[..., 3:] = src[..., 3:]
    for k in range(T.shape[1]):
        mask = g == k
        if not mask.any():
            continue
        for r in range(3):
            v = T[:, k, r, 0, None] * x
            v += T[:, k, r, 1, None] * y
            v += T[:, k, r, 2, None] * z
            v += T[:, k, r, 3, None]
            np.copyto(out[..., r], v, where=mask)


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


_C_SOURCE = r"""
#include <stdint.h>
/* out[t, p] = T[t, g] . points[frames[t], p], g = group[frames[t], p]; channels past xyz copied. */
void demogen_transform_segments(const float *points, int64_t n_pts, int64_t dim, const int64_t *frames,
                                int64_t n_frames, const int8_t *group, const float *T, int64_t n_groups,
                                float *out) {
    for (int64_t t = 0; t < n_frames; t++) {
        const int64_t s = frames[t];
        const float *src = points + s * n_pts * dim;
        const int8_t *gs = group + s * n_pts;
        const float *Tt = T + t * n_groups * 12;
        float *o = out + t * n_pts * dim;
        for (int64_t p = 0; p < n_pts; p++) {
            const float *M = Tt + (int64_t)gs[p] * 12;
            const float x = src[p * dim], y = src[p * dim + 1], z = src[p * dim + 2];
            o[p * dim + 0] = M[0] * x + M[1] * y + M[2] * z + M[3];
            o[p * dim + 1] = M[4] * x + M[5] * y + M[6] * z + M[7];
            o[p * dim + 2] = M[8] * x + M[9] * y + M[10] * z + M[11];
            for (int64_t c = 3; c < dim; c++) o[p * dim + c] = src[p * dim + c];
        }
    }
}
"""
# No contraction into fused multiply-adds and no fast-math: each product and sum rounded to float32
# in the source's order, as numba (without fastmath) and numpy do.
_C_FLAGS = ("-O2", "-shared", "-fPIC", "-std=c99", "-ffp-contract=off", "-fno-fast-math")

_KERNEL: list = []
"""The chosen kernel and its name, found on the first call: importing numba is a third of the
package's start-up, and a process that never synthesises a cloud need not pay it."""


def kernel_cache_dir() -> Path:
    """The user's cache folder of this package (``$XDG_CACHE_HOME/demogen_gym``, else ``~/.cache/demogen_gym``)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "demogen_gym"


def numba_cache_dir() -> Path:
    """Where numba's build of the kernel is cached: ``$NUMBA_CACHE_DIR``, else the user's cache folder.

    numba's default is a ``__pycache__`` beside this file, inside the installed package, which a
    read-only install cannot keep (every process would compile again).
    """
    return Path(os.environ.get("NUMBA_CACHE_DIR") or kernel_cache_dir() / "numba")


def _c_library_path() -> Path:
    ident = hashlib.sha256("\0".join([_C_SOURCE, *_C_FLAGS, platform.machine()]).encode()).hexdigest()[:16]
    return kernel_cache_dir() / "kernels" / f"segment_transform-{ident}.so"


def _c_kernel() -> Callable[..., Any] | None:
    """The C build, compiled into the user's cache if it is not there (None: no compiler, or it failed)."""
    path = _c_library_path()
    if not path.is_file():
        cc = shutil.which(os.environ.get("CC") or "cc")
        if cc is None:
            return None
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
            source, built = Path(tmp) / "kernel.c", Path(tmp) / "kernel.so"
            source.write_text(_C_SOURCE)
            done = subprocess.run([cc, *_C_FLAGS, str(source), "-o", str(built)], capture_output=True, timeout=120)
            if done.returncode != 0 or not built.is_file():
                return None
            os.replace(built, path)  # whole or absent: another process may be loading it
    try:
        fn = ctypes.CDLL(str(path)).demogen_transform_segments  # CDLL: the GIL is released during the call
    except (OSError, AttributeError):
        return None
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    fn.argtypes, fn.restype = [p, i64, i64, p, i64, p, p, i64, p], None

    def run(points, frames, group, T, out) -> None:  # noqa: ANN001 - the kernel's signature
        fn(
            points.ctypes.data,
            points.shape[1],
            points.shape[2],
            frames.ctypes.data,
            frames.shape[0],
            group.ctypes.data,
            T.ctypes.data,
            T.shape[1],
            out.ctypes.data,
        )

    return run


def _numba_kernel() -> Callable[..., Any] | None:
    # numba reads its cache folder once, at import; a folder the user set wins.
    os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_dir()))
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a core dependency; keep working without it
        return None
    return numba.njit(cache=True, nogil=True)(_body)


_BUILDS: dict[str, Callable[[], Callable[..., Any] | None]] = {
    "c": _c_kernel,
    "numba": _numba_kernel,
    "numpy": lambda: _exact_numpy,
}


def _kernel() -> tuple[str, Callable[..., Any]]:
    if not _KERNEL:
        wanted = os.environ.get(KERNEL_ENV, "").strip().lower()
        if wanted and wanted not in _BUILDS:
            raise ValueError(f"{KERNEL_ENV}={wanted!r}: expected one of {', '.join(_BUILDS)}")
        for name in [wanted] if wanted else list(_BUILDS):
            kernel = _BUILDS[name]()
            if kernel is not None:
                _KERNEL.append((name, kernel))
                break
        else:
            raise RuntimeError(f"{KERNEL_ENV}={wanted!r}: that build of the kernel is not available here")
    return _KERNEL[0]


def kernel_backend() -> str:
    """The build of the kernel this process uses (``c``, ``numba`` or ``numpy``), choosing it if not yet done."""
    return _kernel()[0]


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
    _, kernel = _kernel()
    points = np.ascontiguousarray(points, np.float32)
    frames = np.ascontiguousarray(frames, np.int64)
    group = np.ascontiguousarray(group, np.int8)
    T = np.ascontiguousarray(np.asarray(transforms, np.float32)[:, :, :3, :])
    n_src, n_pts, dim = points.shape
    if dim < 3 or group.shape != (n_src, n_pts) or T.shape[0] != len(frames):
        raise ValueError(
            f"transform_segments: points {points.shape}, group {group.shape}, frames {frames.shape} and "
            f"transforms {np.shape(transforms)} do not fit together"
        )
    # The compiled builds index without checks: an index out of range would read past the arrays.
    if len(frames) and (frames.min() < 0 or frames.max() >= n_src):
        raise ValueError(f"transform_segments: source frames must lie in [0, {n_src})")
    if group.size and (group.min() < 0 or group.max() >= T.shape[1]):
        raise ValueError(f"transform_segments: segments must lie in [0, {T.shape[1]})")
    out = np.empty((len(frames), n_pts, dim), np.float32)
    kernel(points, frames, group, T, out)
    return out
