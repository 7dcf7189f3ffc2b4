"""Writing zarr-2 arrays at the codec's speed: zarr's own bytes, stored without its event loop.

Every write through zarr's synchronous API is a round trip through its event loop and then a
thread for each file: ~2 ms a file on this 2-core machine, against ~0.15 ms for the same file
written directly. A commit of 5,184 generated steps made ~500 such writes (81 chunks of clouds,
81 of each short per-step array, the metadata of ten new arrays and of every resize), which cost
4-12x the synthesis that produced them.

Here the bytes are still zarr's: the array metadata by zarr's own metadata records
(``ArrayV2Metadata``, whose ``.zarray`` and ``.zattrs`` match what ``Group.create_array`` and
``Array.resize`` write), each chunk by the array's own codecs (numcodecs filters, then its
compressor: zarr-2's pipeline, given the array so that blosc shuffles by item size). Each file is
stored by zarr's own atomic file write (``zarr.storage._local._put``: a temp file, then a rename)
from a small thread pool (blosc, hashing and file writes release the GIL). What is on disk is what
zarr writes, byte for byte (``tests/test_chunk_writes.py``), in the same order: an array's metadata
with its new shape before its chunks. The crash-safety argument of :mod:`demogen_gym.data.dataset`
holds as before, and the fault injection of the reliability tests, which replaces that file write,
still sees every file.

Reading stays with zarr. Arrays this does not cover (another store or format, chunked along more
than the first axis, Fortran order) are written through zarr's API.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import zarr
import zarr.storage._local as zarr_local
from numpy.typing import NDArray
from zarr.core.array import AsyncArray
from zarr.core.buffer import default_buffer_prototype
from zarr.core.dtype import parse_dtype
from zarr.core.group import AsyncGroup, GroupMetadata
from zarr.core.metadata.v2 import ArrayV2Metadata
from zarr.storage import LocalStore, StorePath

from demogen_gym.data.digests import chunk_digest

__all__ = ["ArraySpec", "Rows", "append_rows", "create_arrays", "direct_writes_apply", "write_group"]

_T = TypeVar("_T")
_R = TypeVar("_R")
_POOL: ThreadPoolExecutor | None = None
_POOL_GUARD = threading.Lock()


def _reset_pool() -> None:
    # A forked child (the fault-injection tests, Ray's workers) inherits the executor but not its threads.
    global _POOL
    _POOL = None


os.register_at_fork(after_in_child=_reset_pool)


def _map(fn: Callable[[_T], _R], items: Sequence[_T]) -> list[_R]:
    """``fn`` over ``items`` in the pool, in order; a single item runs here.

    Every task has ended when this returns or raises (those not started are cancelled after a
    failure or an interrupt): no file write of a failed commit lands after the caller has seen it
    fail.
    """
    if len(items) <= 1:
        return [fn(item) for item in items]
    global _POOL
    with _POOL_GUARD:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)), thread_name_prefix="chunks")
        pool = _POOL
    futures = [pool.submit(fn, item) for item in items]
    try:
        wait(futures, return_when=FIRST_EXCEPTION)
    finally:  # after a failure, and after an interrupt of this wait (Ctrl-C) too
        for future in futures:
            future.cancel()  # those not started; the others finish their file (each write is one rename)
        wait(futures)
    for future in futures:  # a failure, not the cancellations it caused
        if not future.cancelled() and future.exception() is not None:
            raise future.exception()  # type: ignore[misc]
    return [future.result() for future in futures]


def _put(path: Path, data: bytes) -> None:
    # Looked up at each call, not bound at import: the reliability tests' fault injection replaces it.
    zarr_local._put(path, default_buffer_prototype().buffer.from_bytes(data))


def _local_root(store_path: StorePath) -> Path | None:
    store = store_path.store
    return Path(store.root) if isinstance(store, LocalStore) and hasattr(zarr_local, "_put") else None


def direct_writes_apply(arr: zarr.Array) -> bool:
    """Whether :func:`append_rows` writes ``arr``'s files itself (else it appends through zarr's API)."""
    meta = arr.metadata
    return (
        isinstance(meta, ArrayV2Metadata)
        and _local_root(arr.store_path) is not None
        and arr.ndim >= 1
        and tuple(arr.chunks[1:]) == tuple(arr.shape[1:])
        and meta.order == "C"
        and meta.fill_value is not None
    )


@dataclass(frozen=True)
class ArraySpec:
    """A new array of a zarr-2 group: 0 rows of ``row_shape``, chunked along the first axis only.

    Attributes:
        key: its path in the group (``data/point_cloud``).
        row_shape: the shape of one row.
        chunk_rows: rows per chunk.
        dtype: its dtype.
        fill_value: the value of rows never written.
        filters: numcodecs filters, in order (``compressor`` is None: the layout puts blosc here).
    """

    key: str
    row_shape: tuple[int, ...]
    chunk_rows: int
    dtype: np.dtype[Any]
    fill_value: Any
    filters: tuple[Any, ...]

    def metadata(self) -> ArrayV2Metadata:
        """The record zarr's ``create_array`` makes for it (same ``.zarray`` bytes)."""
        return ArrayV2Metadata(
            shape=(0, *self.row_shape),
            dtype=parse_dtype(np.dtype(self.dtype), zarr_format=2),
            chunks=(self.chunk_rows, *self.row_shape),
            fill_value=self.fill_value,
            order="C",
            filters=self.filters,
            compressor=None,
            dimension_separator=".",
            attributes={},
        )


def _metadata_files(meta: ArrayV2Metadata | GroupMetadata) -> dict[str, bytes]:
    return {name: buf.to_bytes() for name, buf in meta.to_buffer_dict(default_buffer_prototype()).items()}


def write_group(store_path: StorePath, attributes: Mapping[str, Any], new: bool = False) -> zarr.Group:
    """Write a zarr-2 group's attributes (all of them), as ``Group.update_attributes`` writes them.

    Args:
        store_path: the group.
        attributes: its attributes, replacing those it has.
        new: the group does not exist yet (its ``.zgroup`` is written too).

    Returns:
        A handle on the group with these attributes.
    """
    meta = GroupMetadata(attributes=dict(attributes), zarr_format=2)
    root = _local_root(store_path)
    if root is None:
        group = zarr.open_group(store=store_path, mode="w" if new else "r+", zarr_format=2)
        return group.update_attributes(dict(attributes))
    folder = root / store_path.path if store_path.path else root
    files = _metadata_files(meta)
    # An existing group's .zgroup never changes: the attributes are one file, written by one rename.
    _map(lambda item: _put(*item), [(folder / name, data) for name, data in files.items() if new or name == ".zattrs"])
    return zarr.Group(AsyncGroup(meta, store_path))


def create_arrays(group: zarr.Group, specs: Iterable[ArraySpec]) -> list[zarr.Array]:
    """Create ``specs`` in ``group`` (with any missing parent groups), as ``group.create_array`` would.

    Returns:
        A handle on each new array, in order.
    """
    specs = list(specs)
    root = _local_root(group.store_path)
    if root is None or group.metadata.zarr_format != 2:
        return [
            group.create_array(
                s.key,
                shape=(0, *s.row_shape),
                chunks=(s.chunk_rows, *s.row_shape),
                dtype=s.dtype,
                fill_value=s.fill_value,
                filters=list(s.filters),
                compressors=None,
            )
            for s in specs
        ]
    base = root / group.store_path.path if group.store_path.path else root
    files: dict[Path, bytes] = {}
    for spec in specs:
        parent = Path(spec.key).parent
        while parent != Path("."):  # parent groups zarr would make, where there are none
            if not (base / parent / ".zgroup").exists() and base / parent / ".zgroup" not in files:
                files.update(
                    {base / parent / name: data for name, data in _metadata_files(GroupMetadata(zarr_format=2)).items()}
                )
            parent = parent.parent
    groups = dict(files)
    arrays = [spec.metadata() for spec in specs]
    for spec, meta in zip(specs, arrays, strict=True):
        files.update({base / spec.key / name: data for name, data in _metadata_files(meta).items()})
    # Parent groups first: a reader never finds an array under a folder that is not yet a group.
    _map(lambda item: _put(*item), list(groups.items()))
    _map(lambda item: _put(*item), [item for item in files.items() if item[0] not in groups])
    return [zarr.Array(AsyncArray(meta, group.store_path / spec.key)) for spec, meta in zip(specs, arrays, strict=True)]


class Rows:
    """Rows given as consecutive pieces (e.g. one per episode), sliced without joining them first.

    Joining a commit's clouds is a copy of all of them in one thread; a chunk that lies inside one
    piece is a view here, and one that spans pieces is joined by the pool thread that encodes it.
    """

    def __init__(self, pieces: Sequence[NDArray[Any]]) -> None:
        if not pieces:
            raise ValueError("Rows needs at least one piece")
        self.pieces = [np.asarray(p) for p in pieces]
        self.starts = np.concatenate([[0], np.cumsum([len(p) for p in self.pieces])])
        self.dtype = np.result_type(*self.pieces)
        self.row_shape = self.pieces[0].shape[1:]

    def __len__(self) -> int:
        return int(self.starts[-1])

    @property
    def shape(self) -> tuple[int, ...]:
        """The shape of the joined rows."""
        return (len(self), *self.row_shape)

    def rows(self, lo: int, hi: int) -> NDArray[Any]:
        """Rows ``lo`` to ``hi``: a view where they lie in one piece, else a joined copy."""
        first = int(np.searchsorted(self.starts, lo, side="right")) - 1
        last = int(np.searchsorted(self.starts, hi, side="left")) - 1
        if hi <= lo:
            return np.empty((0, *self.row_shape), self.dtype)
        if first == last:
            return self.pieces[first][lo - self.starts[first] : hi - self.starts[first]]
        parts = [
            self.pieces[k][max(lo, self.starts[k]) - self.starts[k] : min(hi, self.starts[k + 1]) - self.starts[k]]
            for k in range(first, last + 1)
        ]
        return np.concatenate(parts)


def _encode(meta: ArrayV2Metadata, block: NDArray[Any]) -> bytes:
    """One chunk's stored bytes: the filters in order, then the compressor (zarr-2's pipeline)."""
    buf: Any = block
    for codec in meta.filters or ():
        buf = codec.encode(buf)
    if meta.compressor is not None:
        buf = meta.compressor.encode(buf)
    return buf if isinstance(buf, bytes) else bytes(memoryview(buf).cast("B"))


@dataclass
class _Rows:
    """One array's part of a batch: ``value`` to follow its first ``before`` rows."""

    meta: ArrayV2Metadata  # with the new shape
    folder: Path
    value: Rows
    head: NDArray[Any] | None  # the rows of the chunk where ``value`` begins, before it
    before: int
    dtype: np.dtype[Any]

    def block(self, start: int) -> NDArray[Any]:
        """The rows of the chunk starting at row ``start``, padded with the fill value (C order, the stored dtype)."""
        c0 = self.meta.chunks[0]
        end = self.before + len(self.value)
        stop = min(start + c0, end)
        if start >= self.before and stop - start == c0:
            rows = self.value.rows(start - self.before, stop - self.before)  # a whole chunk of new rows
            return np.ascontiguousarray(rows, dtype=self.dtype)
        block = np.full(self.meta.chunks, self.meta.fill_value, dtype=self.dtype)
        lo = max(start, self.before)
        if start < self.before:
            block[: self.before - start] = self.head
        block[lo - start : stop - start] = self.value.rows(lo - self.before, stop - self.before)
        return block


def append_rows(
    items: Sequence[tuple[zarr.Array, NDArray[Any] | Rows, NDArray[Any] | None]],
) -> list[tuple[zarr.Array, dict[str, str]]]:
    """Append rows to several arrays along their first axis, writing each touched chunk once.

    First every array's metadata with its new shape, then every touched chunk (built from the
    committed rows it already holds, the new rows and the fill value, and encoded), all from the
    pool. The two batches keep zarr's order: no chunk lies past its array's end on disk.

    Args:
        items: per array, the array, the rows (an array or :class:`Rows`, cast to its dtype; of its
            row shape) and the rows already
            in the chunk where they begin (from that chunk's first row to the array's end) when
            that chunk is partial (None: read back).

    Returns:
        Per item, a handle on the array with its new shape and, for every chunk written, its
        name (``3.0.0``) to the digest of its stored bytes (empty where zarr did the append).
    """
    out: list[tuple[zarr.Array, dict[str, str]]] = []
    parts: list[tuple[int, _Rows]] = []
    for i, (arr, value, head) in enumerate(items):
        if not len(value):
            out.append((arr, {}))
            continue
        rows = value if isinstance(value, Rows) else Rows([value])
        if not direct_writes_apply(arr):
            arr.append(rows.rows(0, len(rows)))
            out.append((arr, {}))
            continue
        before = arr.shape[0]
        c0 = arr.chunks[0]
        first = before - before % c0
        if before > first and (head is None or len(head) != before - first):
            head = arr[first:before]
        meta = arr.metadata.update_shape((before + len(value), *arr.shape[1:]))
        folder = _local_root(arr.store_path) / arr.store_path.path
        parts.append((i, _Rows(meta, folder, rows, head, before, arr.dtype)))
        out.append((zarr.Array(AsyncArray(meta, arr.store_path)), {}))
    _map(lambda item: _put(*item), [(p.folder / ".zarray", _metadata_files(p.meta)[".zarray"]) for _, p in parts])

    def store(task: tuple[int, _Rows, int]) -> tuple[int, str, str]:
        i, part, start = task
        data = _encode(part.meta, part.block(start))
        name = part.meta.encode_chunk_key((start // part.meta.chunks[0],) + (0,) * (len(part.meta.shape) - 1))
        _put(part.folder / name, data)
        return i, name, chunk_digest(data)

    tasks = [
        (i, part, start)
        for i, part in parts
        for start in range(
            part.before - part.before % part.meta.chunks[0], part.before + len(part.value), part.meta.chunks[0]
        )
    ]
    for i, name, digest in _map(store, tasks):
        out[i][1][name] = digest
    return out
