"""Chunk digests: each committed chunk's hash, recorded by its position and checked on load.

Fletcher-32 (the outer chunk filter of :mod:`demogen_gym.data.dataset`) checks that a chunk's
bytes are whole, not that they are in their place: two chunks of one array swapped, a chunk
copied over another array's, or an edit that recomputes the checksum all decode without error,
to a different array. So every commit also publishes a manifest of the committed chunks, the
JSON file :data:`~demogen_gym.data.keys.DIGESTS_FILE` (``chunk_digests.json``) beside the
arrays. It is not a zarr key: zarr readers (diffusion_policy, DP3) ignore it, and the arrays,
their chunking and codecs, and the root attributes are what they were. Its format::

    {"format": "demogen-chunk-digests", "version": 1, "hash": "sha256",
     "committed_episodes": 100,
     "arrays": {"data/point_cloud": {"rows": 8100, "chunks": {"0.0.0": "<hex>", ...}, "tail": "<hex>"},
                "meta/episode_ends": {"rows": 100, "chunks": {"0": "<hex>"}, "tail": "<hex>"}, ...}}

``rows`` are the array's committed rows; ``chunks`` maps zarr's key of each chunk holding
some of them (its position in the chunk grid) to the SHA-256 digest of its bytes as
stored; ``tail``, where the last of those chunks is partial, is the digest of its committed
rows decoded (see the commit protocol below). The ``meta`` group's attribute
:data:`~demogen_gym.data.keys.ATTR_CHUNK_DIGESTS` names the manifest, so that a dataset
written with one and found without it is an error rather than a dataset of the earlier layout.

**Datasets of the earlier layout** (neither the manifest nor that attribute: everything written
before chunk digests) still load, checked by Fletcher-32 alone; :meth:`DemoWriter.open
<demogen_gym.data.dataset.DemoWriter.open>` gives one a manifest of its chunks as they are
(their checksums verified by its load) when it resumes it.

**On load**, :func:`~demogen_gym.data.dataset.load_dataset` reads through :class:`DigestStore`:
it hashes the bytes zarr fetches, so the bytes checked are the bytes decoded, in one read, and
only chunks that are read are hashed. A chunk whose digest is not the one committed at its
position is handed to zarr as absent (never decoded), and the loader raises
:class:`~demogen_gym.exceptions.ChunkDigestError` naming the file, the array and the chunk before
it returns any value. A manifest that is missing (with the attribute), unreadable, of another
version, or that lacks a committed chunk or array is the same error.

**In the commit protocol** (:meth:`DemoWriter.append_many
<demogen_gym.data.dataset.DemoWriter.append_many>`) the rows are staged, then the manifest of
the new state is published by one atomic rename, then the committed episode count. A kill:

* while staging: the manifest is the last commit's, the episode count too. The chunks holding
  only committed rows are untouched (an append writes from the first uncommitted row on), but
  the last partial chunk of an array may have been rewritten whole, its committed rows the same
  and its bytes not. A repair (``load_dataset(repair=True)``, ``DemoWriter.open``) of an array
  holding uncommitted rows accepts that one chunk if its committed rows, decoded, match
  ``tail``; ``DemoWriter.open`` then records its new digest;
* between the manifest and the count: the manifest describes every chunk on disk, a prefix of
  which is committed; it is checked for that prefix;
* ``DemoWriter.open`` publishes the manifest of the committed part before it truncates the rest
  (truncating deletes whole chunks past the end and rewrites none), so a kill during a resume
  leaves one of the states above.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import re
from collections.abc import AsyncGenerator, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from numpy.typing import NDArray
from zarr.abc.store import ByteRequest
from zarr.core.buffer import Buffer, BufferPrototype, default_buffer_prototype
from zarr.storage import LocalStore, WrapperStore

from demogen_gym.data import keys
from demogen_gym.exceptions import ChunkDigestError, DatasetError

__all__ = [
    "HASH",
    "VERSION",
    "ArrayDigests",
    "DigestStore",
    "Manifest",
    "array_digests",
    "chunk_digest",
    "read_manifest",
    "region",
    "rows_digest",
    "write_manifest",
]

HASH = "sha256"
"""The hash of every digest (hashlib), written as hex. SHA-256 rather than BLAKE2b: with the SHA
instructions of current x86 and ARM CPUs, OpenSSL's SHA-256 hashes about 1.7 times as fast
(900 vs 525 MB/s on the development machine), which is most of the check's cost on load."""
VERSION = 1
"""The manifest format this module writes and reads."""
_HEX = re.compile(r"[0-9a-f]{64}")

# What can be wrong with a chunk read through DigestStore.
_EDITED = "edited"
_MISSING = "missing"
_UNCOMMITTED = "uncommitted"
_RANGED = "ranged"


def chunk_digest(data: Any) -> str:
    """Hex SHA-256 of ``data`` (bytes or any C-contiguous buffer)."""
    return hashlib.sha256(data).hexdigest()


def rows_digest(rows: NDArray[Any]) -> str:
    """Hex SHA-256 of decoded rows: their C-order bytes, little-endian as stored."""
    rows = np.ascontiguousarray(rows, dtype=rows.dtype.newbyteorder("<"))
    return chunk_digest(rows.tobytes())


@dataclass(frozen=True)
class ArrayDigests:
    """One array's entry in the manifest.

    Attributes:
        rows: the committed rows it covers.
        chunks: chunk key (``3.0.0``) to the digest of the chunk's stored bytes, for every chunk
            holding some of the ``rows``, in the order of the chunk grid.
        tail: digest of the committed rows of the last chunk, decoded, when that chunk is
            partial (None otherwise).
    """

    rows: int
    chunks: Mapping[str, str]
    tail: str | None = None


@dataclass(frozen=True)
class Manifest:
    """The digests of a dataset's committed chunks, by array and position.

    Attributes:
        committed_episodes: the committed episode count of the commit that published it.
        arrays: array key (``data/point_cloud``) to its entry.
    """

    committed_episodes: int
    arrays: Mapping[str, ArrayDigests]

    def to_json(self) -> str:
        """The manifest document (compact JSON: it is rewritten by every commit)."""
        arrays: dict[str, Any] = {}
        for key, entry in sorted(self.arrays.items()):  # one order, whichever order the arrays were written in
            doc: dict[str, Any] = {keys.DIGESTS_ROWS: entry.rows, keys.DIGESTS_CHUNKS: dict(entry.chunks)}
            if entry.tail is not None:
                doc[keys.DIGESTS_TAIL] = entry.tail
            arrays[key] = doc
        return json.dumps(
            {
                keys.DIGESTS_FORMAT: keys.DIGESTS_FORMAT_NAME,
                keys.DIGESTS_VERSION: VERSION,
                keys.DIGESTS_HASH: HASH,
                keys.DIGESTS_COMMITTED: self.committed_episodes,
                keys.DIGESTS_ARRAYS: arrays,
            },
            separators=(",", ":"),
        )

    @classmethod
    def parse(cls, text: str, where: str) -> Manifest:
        """Read a manifest document, checking every field.

        Args:
            text: the document.
            where: what to name in messages (the dataset and the file).

        Raises:
            ChunkDigestError: it is not a manifest of this version, or a field is malformed.
        """

        def damaged(why: str) -> ChunkDigestError:
            return ChunkDigestError(f"{where} is damaged ({why})")

        def count(value: Any) -> bool:
            return type(value) is int and value >= 0

        try:
            doc = json.loads(text)
        except ValueError as err:
            raise damaged(f"not JSON: {err}") from None
        if not isinstance(doc, dict) or doc.get(keys.DIGESTS_FORMAT) != keys.DIGESTS_FORMAT_NAME:
            raise damaged(f"not a {keys.DIGESTS_FORMAT_NAME!r} document")
        if doc.get(keys.DIGESTS_VERSION) != VERSION or doc.get(keys.DIGESTS_HASH) != HASH:
            raise ChunkDigestError(
                f"{where}: version {doc.get(keys.DIGESTS_VERSION)!r} with hash {doc.get(keys.DIGESTS_HASH)!r} "
                f"is not the one this demogen-gym reads ({VERSION}, {HASH!r})"
            )
        committed = doc.get(keys.DIGESTS_COMMITTED)
        if not count(committed):
            raise damaged(f"{keys.DIGESTS_COMMITTED!r} = {committed!r} is not a count")
        raw = doc.get(keys.DIGESTS_ARRAYS)
        if not isinstance(raw, dict):
            raise damaged(f"{keys.DIGESTS_ARRAYS!r} is not an object")
        arrays = {}
        for key, entry in raw.items():
            if not isinstance(entry, dict):
                raise damaged(f"the entry of {key!r} is not an object")
            rows, chunks = entry.get(keys.DIGESTS_ROWS), entry.get(keys.DIGESTS_CHUNKS)
            tail = entry.get(keys.DIGESTS_TAIL)
            if not count(rows):
                raise damaged(f"{key!r}: {keys.DIGESTS_ROWS!r} = {rows!r} is not a count")
            if not isinstance(chunks, dict) or not all(
                isinstance(v, str) and _HEX.fullmatch(v) for v in chunks.values()
            ):
                raise damaged(f"{key!r}: {keys.DIGESTS_CHUNKS!r} must map chunk keys to {HASH} hex digests")
            if tail is not None and not (isinstance(tail, str) and _HEX.fullmatch(tail)):
                raise damaged(f"{key!r}: {keys.DIGESTS_TAIL!r} must be a {HASH} hex digest")
            arrays[key] = ArrayDigests(rows, chunks, tail)
        return cls(committed, arrays)


def _where(root: Path) -> str:
    return f"{root}: chunk digest manifest {keys.DIGESTS_FILE!r}"


def read_manifest(root: Path, marked: bool) -> Manifest | None:
    """The manifest of the dataset at ``root``, or None for a dataset of the earlier layout.

    Args:
        root: the dataset folder.
        marked: the ``meta`` group carries :data:`~demogen_gym.data.keys.ATTR_CHUNK_DIGESTS` (it was
            written with a manifest, which must then be there).

    Raises:
        ChunkDigestError: the manifest is missing though ``marked``, or unreadable, or damaged.
    """
    file = root / keys.DIGESTS_FILE
    try:
        text = file.read_bytes().decode()
    except FileNotFoundError:
        if marked:
            raise ChunkDigestError(
                f"{_where(root)} is missing (the dataset was written with one: restore it, or the dataset, from a copy)"
            ) from None
        return None
    except (OSError, UnicodeDecodeError) as err:
        raise ChunkDigestError(f"{_where(root)} cannot be read ({type(err).__name__}: {err})") from None
    return Manifest.parse(text, _where(root))


def write_manifest(root: Path, manifest: Manifest) -> None:
    """Publish ``manifest`` at ``root`` by one atomic rename (a reader or a kill sees the old one or the new).

    Written through zarr's store, as every chunk and metadata file is: the same atomic write (a
    ``*.partial`` temp file, which :meth:`DemoWriter.open <demogen_gym.data.dataset.DemoWriter.open>`
    removes after a kill, then a rename), and the same place where fault injection kills a writer.
    """
    LocalStore(root).set_sync(
        keys.DIGESTS_FILE, default_buffer_prototype().buffer.from_bytes(manifest.to_json().encode())
    )


def region(arr: zarr.Array, rows: int) -> list[tuple[int, ...]]:
    """The grid positions of the chunks holding ``arr``'s first ``rows`` rows (what zarr reads for them)."""
    shape = (rows, *arr.shape[1:]) if arr.ndim else ()
    return list(arr.metadata.chunk_grid.all_chunk_coords(shape))


def _tail_start(arr: zarr.Array, rows: int) -> int | None:
    """The first row of the last chunk of ``rows`` when that chunk is partial, else None."""
    if not arr.ndim or not rows or not rows % arr.chunks[0]:
        return None
    return rows - rows % arr.chunks[0]


def array_digests(
    root: Path,
    key: str,
    arr: zarr.Array,
    rows: int,
    known: ArrayDigests | None = None,
    unchanged: int = 0,
    tail_rows: NDArray[Any] | None = None,
    stored: Mapping[str, str] | None = None,
) -> ArrayDigests:
    """The manifest entry of array ``key`` for its first ``rows`` rows, hashing its chunk files.

    Args:
        root: the dataset folder.
        key: the array's key.
        arr: the array.
        rows: the rows to cover.
        known: the array's entry so far, whose digests of chunks holding only its first ``unchanged``
            rows are kept (a commit hashes only the chunks it wrote).
        unchanged: rows of ``known`` that nothing has written since.
        tail_rows: the rows of the last chunk as written, when partial (None: read back through zarr).
        stored: digests of chunks just stored, by name, from the bytes handed to the store (the
            others are read back from disk).

    Raises:
        DatasetError: a chunk that must be on disk is not (the write lost it).
    """
    keep = unchanged // arr.chunks[0] if known is not None and arr.ndim else 0
    chunks = {}
    for coords in region(arr, rows):
        name = arr.metadata.encode_chunk_key(coords)
        if known is not None and coords and coords[0] < keep and name in known.chunks:
            chunks[name] = known.chunks[name]
            continue
        if stored is not None and name in stored:
            chunks[name] = stored[name]
            continue
        try:
            chunks[name] = chunk_digest((root / key / name).read_bytes())
        except FileNotFoundError:
            raise DatasetError(f"{root}: key {key!r} chunk {name}: not on disk after its write") from None
    start = _tail_start(arr, rows)
    if start is not None and (tail_rows is None or len(tail_rows) != rows - start):
        tail_rows = arr[start:rows]
    return ArrayDigests(rows, chunks, None if start is None else rows_digest(tail_rows))


@dataclass
class _Checks:
    """What a :class:`DigestStore` (and its clones) expects, and what it found wrong."""

    root: Path
    manifest: Manifest | None = None
    expected: dict[str, dict[str, str]] = field(default_factory=dict)
    tails: dict[str, tuple[int, str, set[str]]] = field(default_factory=dict)
    found: dict[str, list[tuple[str, str]]] = field(default_factory=dict)


class DigestStore(WrapperStore[LocalStore]):
    """A read-only store that checks every chunk it fetches against the manifest, by position.

    Chunks of an array are checked once :meth:`arm` names the rows to be read; after zarr has
    read them, :meth:`check` raises for the first chunk that was wrong. A wrong chunk is handed
    to zarr as absent, so its bytes are never decoded. Without a manifest (:meth:`use` given
    None: a dataset of the earlier layout) it passes everything through.

    Args:
        store: the dataset's folder, opened read-only.
    """

    def __init__(self, store: LocalStore, checks: _Checks | None = None) -> None:
        super().__init__(store)
        self._checks = checks if checks is not None else _Checks(Path(store.root))

    def _with_store(self, store: LocalStore) -> DigestStore:
        return type(self)(store, self._checks)  # zarr's clones (read-only views) share the checks

    def use(self, manifest: Manifest | None) -> None:
        """Check against ``manifest`` from now on (None: check nothing)."""
        self._checks.manifest = manifest

    @property
    def manifest(self) -> Manifest | None:
        """The manifest in use."""
        return self._checks.manifest

    def arm(self, key: str, arr: zarr.Array, rows: int, repair_tail: bool = False) -> None:
        """Expect the committed digests for the chunks holding ``arr``'s first ``rows`` rows (call before reading them).

        Args:
            key: the array's key.
            arr: the array.
            rows: its committed rows (all of them for the camera matrices).
            repair_tail: the array holds rows past the committed ones (an unfinished commit, read by a
                repair), so its last partial chunk may have been rewritten whole by that commit: that
                chunk is then accepted if its committed rows, decoded, match the manifest's ``tail``.

        Raises:
            ChunkDigestError: the manifest has no digest for some of those chunks.
        """
        checks = self._checks
        if checks.manifest is None:
            return
        where = f"{checks.root}: key {key!r}"
        coords = region(arr, rows)
        entry = checks.manifest.arrays.get(key)
        if entry is None and coords:
            raise ChunkDigestError(
                f"{where}: no chunk digests were committed for it ({keys.DIGESTS_FILE!r} damaged, or the array "
                "was written by something else)"
            )
        if entry is not None and entry.rows < rows:
            raise ChunkDigestError(
                f"{where}: {keys.DIGESTS_FILE!r} covers {entry.rows} of its {rows} committed rows "
                "(a stale or damaged manifest)"
            )
        expected = {}
        for c in coords:
            name = arr.metadata.encode_chunk_key(c)
            if entry is None or name not in entry.chunks:
                raise ChunkDigestError(f"{where} chunk {name}: no digest in {keys.DIGESTS_FILE!r} (a damaged manifest)")
            expected[name] = entry.chunks[name]
        checks.expected[key] = expected
        checks.found.pop(key, None)
        checks.tails.pop(key, None)
        start = _tail_start(arr, rows)
        # Only when the manifest is the committed state's: one written for a later, unfinished commit
        # describes the chunks as that commit left them, byte for byte.
        if repair_tail and start is not None and entry is not None and entry.rows == rows and entry.tail is not None:
            last = {arr.metadata.encode_chunk_key(c) for c in coords if c[0] == start // arr.chunks[0]}
            checks.tails[key] = (start, entry.tail, last)

    def check(self, key: str, value: NDArray[Any] | None, rows: int) -> None:
        """Raise for the first chunk of ``key`` read since :meth:`arm` that was not the committed one.

        Args:
            key: the array's key.
            value: what zarr read (its first ``rows`` rows), or None if the read failed.
            rows: the rows armed.

        Raises:
            ChunkDigestError: naming the file, the array and the chunk.
        """
        checks = self._checks
        found = checks.found.pop(key, [])
        if not found:
            return
        order = list(checks.expected.get(key, {}))
        found.sort(key=lambda item: order.index(item[0]) if item[0] in order else len(order))
        start, tail, last = checks.tails.get(key, (0, None, set()))
        why = {
            _EDITED: "its digest is not the one committed (moved, swapped or edited)",
            _MISSING: "missing, though its digest was committed (moved or deleted)",
            _UNCOMMITTED: "no digest was committed for it",
            _RANGED: "read in part, which cannot be checked",
        }
        for name, problem in found:
            if problem == _EDITED and name in last and value is not None and rows_digest(value[start:rows]) == tail:
                continue  # rewritten by an unfinished commit, its committed rows intact
            raise ChunkDigestError(f"{checks.root}: key {key!r} chunk {name}: {why[problem]}")

    def _read_hashed(self, key: str, prototype: BufferPrototype) -> tuple[Buffer | None, str | None]:
        buf = self._store.get_sync(key, prototype=prototype)
        return buf, None if buf is None else chunk_digest(buf.as_buffer_like())

    async def get(self, key: str, prototype: BufferPrototype, byte_range: ByteRequest | None = None) -> Buffer | None:
        checks = self._checks
        # The armed array holding this key (a chunk key may itself hold "/": dimension_separator).
        array = next((a for a in checks.expected if key.startswith(a + "/")), None) if checks.manifest else None
        name = key[len(array) + 1 :] if array is not None else ""
        if array is None or name.startswith(".") or byte_range is not None:
            buf = await self._store.get(key, prototype, byte_range)
            if array is None or name.startswith("."):
                return buf  # zarr metadata, or an array not checked
            got = None
        else:
            # Read and hash in one worker thread (hashlib releases the GIL): the hashing overlaps
            # the other chunks' reads and zarr's decoding, at no extra thread hop.
            buf, got = await asyncio.to_thread(self._read_hashed, key, prototype)
        want = checks.expected[array].get(name)
        problem = None
        if want is None:
            problem = _UNCOMMITTED
        elif buf is None:
            problem = _MISSING
        elif byte_range is not None:
            problem = _RANGED  # zarr-2 arrays are read whole: not expected
        elif got != want:
            problem = _EDITED
        if problem is None:
            return buf
        checks.found.setdefault(array, []).append((name, problem))
        # Never decoded (zarr fills its place, and check() raises before a value is used), except
        # the one chunk a repair may accept by its decoded committed rows.
        tolerated = problem == _EDITED and name in checks.tails.get(array, (0, None, set()))[2]
        return buf if tolerated else None

    # Every read goes through get(): zarr's batched reads too.
    async def get_partial_values(
        self, prototype: BufferPrototype, key_ranges: Iterable[tuple[str, ByteRequest | None]]
    ) -> list[Buffer | None]:
        return [await self.get(key, prototype, byte_range) for key, byte_range in key_ranges]

    async def _get_many(
        self, requests: Iterable[tuple[str, BufferPrototype, ByteRequest | None]]
    ) -> AsyncGenerator[tuple[str, Buffer | None], None]:
        for key, prototype, byte_range in requests:
            yield key, await self.get(key, prototype, byte_range)
