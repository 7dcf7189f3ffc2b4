"""Demonstration datasets on disk: the zarr layout, a crash-safe writer and a strict loader.

Layout (zarr format 2, the diffusion_policy / DP3 ``ReplayBuffer`` layout, plus what
DemoGen needs). ``T`` is the total number of steps, ``E`` of episodes, ``N`` points,
``K`` objects:

=================================  ==============  =========================================
key                                shape           meaning
=================================  ==============  =========================================
``data/point_cloud``               (T, N, 3|6)     observation clouds, world frame
``data/agent_pos``                 (T, Dp)         proprio, e.g. EE pose + gripper opening
``data/action``                    (T, Da)         absolute actions, e.g. EE pose + gripper
``data/point_labels`` (optional)   (T, N)          per-point object labels
``meta/episode_ends``              (E,)            exclusive end index of each episode
``meta/initial_object_poses``      (E, K, 7)       object poses at reset
``meta/first_frame_point_labels``  (E, N)          labels of each episode's first cloud
``meta/episode_seeds``             (E,)            reset seed of each episode
``meta/camera_intrinsics``         (3, 3)          pinhole K
``meta/camera_extrinsics``         (4, 4)          world-from-camera, OpenCV axes
=================================  ==============  =========================================

Root attributes: ``env_id``, ``env_kwargs``, ``object_names``, ``camera_resolution``,
``episodes_tried``, ``demogen_format_version``, ``action_layout`` and ``agent_pos_layout``
(the parts of ``Da`` / ``Dp``, :mod:`demogen_gym.data.layout`; a dataset without them is
``SINGLE_ARM``, 8-D). Extra per-episode arrays (e.g. a generated
episode's target configuration) go under ``meta/`` with a leading axis of ``E``.

Integrity: every chunk is compressed (blosc) and then checksummed (Fletcher-32), both as
numcodecs filters (readable by any zarr-2 reader with numcodecs). Decoding therefore checks
the stored bytes *before* blosc sees them: a damaged chunk fails loudly instead of decoding
to wrong numbers or crashing blosc (a truncated chunk given to blosc could segfault the
process). Datasets of the earlier layout (checksum inside the compression) are still read;
their chunk sizes are checked against the blosc header first.

Position: a checksum does not say where a chunk belongs (two chunks swapped, or one copied
over another array's, decode without error), so each commit also publishes the digest of
every committed chunk by its position, in ``chunk_digests.json`` beside the arrays, and the
loader checks every chunk it reads against it (:mod:`demogen_gym.data.digests`, which also
gives the manifest's format). Datasets written before it (no manifest) still load, checked by
their checksums alone, and gain a manifest when :meth:`DemoWriter.open` resumes them.

Crash safety (a kill at any moment, including before the first commit):

* a new dataset is built in a staging folder next to the output and published by one
  rename, with every root attribute already set, so an output either does not exist or is
  a valid dataset of 0 committed episodes;
* zarr writes every chunk and metadata file by an atomic rename, so each is the old or the
  new version, never a torn one;
* a commit appends rows to every array, then ``meta/episode_ends``, then publishes the
  manifest of the chunk digests of the new state (one atomic rename), and last writes the
  committed episode count (the root attribute ``committed_episodes``) in one atomic write.
  What lies past that count is unfinished: :func:`load_dataset` refuses it unless
  ``repair=True``, and :meth:`DemoWriter.open` discards it (and the half-written temp files)
  before appending, having published the manifest of what is committed (how each kill is
  recovered: :mod:`demogen_gym.data.digests`);
* integer arrays are filled with their most negative value, floats with NaN, so a chunk
  that was never written reads as values the loader rejects.

This holds for a killed *process* (the OS keeps what was written); nothing is fsync'ed, so
a power loss may still lose recent commits. One writer at a time: a writer holds an OS
file lock on ``<output>.lock`` beside the resolved output (see :mod:`demogen_gym.data.safe_io`).
"""

from __future__ import annotations

import json
import math
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr
from numpy.typing import NDArray
from zarr.storage import LocalStore, StorePath

from demogen_gym.data import keys
from demogen_gym.data.chunk_writes import ArraySpec, Rows, append_rows, create_arrays, write_group
from demogen_gym.data.digests import DigestStore, Manifest, array_digests, read_manifest, write_manifest
from demogen_gym.data.layout import SINGLE_ARM, Layout, layout_from_attr
from demogen_gym.data.safe_io import OutputLock
from demogen_gym.exceptions import (
    ChunkDigestError,
    DatasetError,
    DemoGenError,
    LayoutError,
    MalformedDatasetError,
    MissingKeyError,
)
from demogen_gym.geometry.pose import POSE_DIM

__all__ = [
    "Episode",
    "DatasetInfo",
    "DemoDataset",
    "DemoWriter",
    "BufferedCommits",
    "check_dataset",
    "dataset_size",
    "load_dataset",
]

_STEP_KEYS = (keys.DATA_POINT_CLOUD, keys.DATA_AGENT_POS, keys.DATA_ACTION)
_DATA_POINT_LABELS = f"{keys.DATA_GROUP}/{keys.POINT_LABELS}"
_CHUNK_STEPS = 64  # an append rewrites the last partial chunk: keep chunks small
# ...but not tiny: per-step arrays of short rows (proprio, actions, stages) get chunks of up to this size.
# Storing a file costs ~0.15 ms whatever its size, and 64 rows of 8 floats (2 KB) made 4 of every 5
# files of a generated dataset and half of its write time.
_CHUNK_BYTES = 1 << 18
# Per-episode arrays: this many episodes a chunk, halved (down to _CHUNK_STEPS) while a chunk is larger than
# _CHUNK_BYTES: every commit rewrites the last one, and 1024 first-frame labels of 1024 points are 2 MB.
_CHUNK_EPISODES = 1024
# Blosc's own worker threads share global state: decoding a damaged chunk there crashed the
# process in about 1 load in 5. Its single-threaded (context) API is safe and as fast here.
numcodecs.blosc.use_threads = False
_BLOSC_HEADER = 16


@dataclass(frozen=True)
class Episode:
    """One demonstration, in memory.

    Attributes:
        point_cloud: ``(T, N, 3|6)`` float32 observation clouds.
        agent_pos: ``(T, 8)`` float32 proprio.
        action: ``(T, 8)`` float32 absolute EE-pose actions.
        initial_object_poses: ``(K, 7)`` object poses at reset.
        first_frame_labels: ``(N,)`` labels of the first cloud.
        seed: the reset seed (-1 if none).
        point_labels: ``(T, N)`` per-frame labels, if recorded.
        extras: per-episode arrays stored under ``meta/`` (e.g. target configuration).
        step_extras: per-step arrays ``(T, ...)`` stored under ``data/`` (e.g. stages).
    """

    point_cloud: NDArray[np.float32]
    agent_pos: NDArray[np.float32]
    action: NDArray[np.float32]
    initial_object_poses: NDArray[np.float64]
    first_frame_labels: NDArray[np.int32]
    seed: int = -1
    point_labels: NDArray[np.int32] | None = None
    extras: Mapping[str, NDArray[Any]] = field(default_factory=dict)
    step_extras: Mapping[str, NDArray[Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = len(self.action)
        for name, value in self.step_extras.items():
            if len(value) != t:
                raise ValueError(f"step extra {name!r} must have T={t} rows, got {len(value)}")
        if t == 0:
            raise ValueError("an episode needs at least one step")
        pc = np.asarray(self.point_cloud)
        if pc.ndim != 3 or pc.shape[0] != t or pc.shape[2] not in (3, 6):
            raise ValueError(f"point_cloud must be (T={t}, N, 3|6), got {pc.shape}")
        # Their width is the dataset's layout's (checked by the writer and the loader).
        for name, arr in (("agent_pos", self.agent_pos), ("action", self.action)):
            if np.ndim(arr) != 2 or len(arr) != t:
                raise ValueError(f"{name} must be (T={t}, D), got {np.shape(arr)}")
        if np.ndim(self.initial_object_poses) != 2 or np.shape(self.initial_object_poses)[1] != POSE_DIM:
            raise ValueError(f"initial_object_poses must be (K, 7), got {np.shape(self.initial_object_poses)}")
        if np.shape(self.first_frame_labels) != (pc.shape[1],):
            raise ValueError(f"first_frame_labels must be (N={pc.shape[1]},), got {np.shape(self.first_frame_labels)}")
        if self.point_labels is not None and np.shape(self.point_labels) != pc.shape[:2]:
            raise ValueError(f"point_labels must be (T, N)={pc.shape[:2]}, got {np.shape(self.point_labels)}")

    @property
    def length(self) -> int:
        """Number of steps."""
        return len(self.action)


@dataclass(frozen=True)
class DatasetInfo:
    """Dataset-wide metadata: where the data came from and how to rebuild its env.

    Attributes:
        env_id: Gymnasium id of the task.
        env_kwargs: keyword arguments of ``gym.make`` (JSON-serialisable).
        object_names: the task's objects (label k is ``object_names[k - 1]``).
        camera_intrinsics: 3x3 K.
        camera_extrinsics: 4x4 world-from-camera (OpenCV axes).
        camera_resolution: (width, height).
        episodes_tried: episodes run to collect the stored ones (None if unknown).
        action_layout: the parts of each action (:mod:`demogen_gym.data.layout`).
        agent_pos_layout: the parts of each ``agent_pos``.
    """

    env_id: str
    env_kwargs: Mapping[str, Any]
    object_names: tuple[str, ...]
    camera_intrinsics: NDArray[np.float64]
    camera_extrinsics: NDArray[np.float64]
    camera_resolution: tuple[int, int]
    episodes_tried: int | None = None
    action_layout: Layout = SINGLE_ARM
    agent_pos_layout: Layout = SINGLE_ARM

    def __post_init__(self) -> None:
        for name in ("action_layout", "agent_pos_layout"):
            if not isinstance(getattr(self, name), Layout):
                raise ValueError(
                    f"DatasetInfo.{name} must be a demogen_gym.data.layout.Layout, got {getattr(self, name)!r}"
                )
        if np.shape(self.camera_intrinsics) != (3, 3):
            raise ValueError(f"camera_intrinsics must be 3x3, got {np.shape(self.camera_intrinsics)}")
        if np.shape(self.camera_extrinsics) != (4, 4):
            raise ValueError(f"camera_extrinsics must be 4x4, got {np.shape(self.camera_extrinsics)}")
        try:
            json.dumps(dict(self.env_kwargs))
        except TypeError as err:
            raise ValueError(f"env_kwargs must be JSON-serialisable: {err}") from None


def _codecs() -> dict[str, Any]:
    """Blosc, then a Fletcher-32 checksum of the compressed bytes (``create_array`` arguments).

    The checksum is the outermost layer so that a damaged chunk is caught before blosc
    decodes it; a chunk cut short can otherwise decode to plausible numbers or crash blosc.
    """
    return {
        "compressors": None,
        "filters": [numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE), numcodecs.Fletcher32()],
    }


def _chunk_rows(key: str, value: NDArray[Any] | Rows) -> int:
    """Rows per chunk of array ``key``: a power of two from ``_CHUNK_STEPS``, the largest within ``_CHUNK_BYTES``.

    Per-step arrays (``data/*``) start from ``_CHUNK_STEPS`` and double; per-episode ones start
    from ``_CHUNK_EPISODES`` and halve; neither goes below ``_CHUNK_STEPS``.
    """
    row_bytes = max(1, math.prod(value.shape[1:]) * value.dtype.itemsize)
    fits = max(1, _CHUNK_BYTES // row_bytes)  # rows of a chunk within the budget
    ceiling = _CHUNK_EPISODES if not key.startswith(keys.DATA_GROUP + "/") else fits
    rows = _CHUNK_STEPS
    while 2 * rows <= min(fits, ceiling):
        rows *= 2
    return rows


def _fill_value(dtype: Any) -> Any:
    """A fill value no real row can equal, so that zarr never skips writing a chunk.

    zarr leaves a chunk off disk when it holds only the fill value; with NaN (never valid
    here) or the most negative integer (labels, seeds and indices are never negative) every
    written chunk is stored, and a missing chunk always means a truncated file.
    """
    dtype = np.dtype(dtype)
    return np.nan if np.issubdtype(dtype, np.floating) else np.iinfo(dtype).min


def _remove_partials(path: Path) -> None:
    """Delete zarr's temp files (``*.partial``) of writes cut short by a kill."""
    for leftover in path.rglob("*.partial"):
        leftover.unlink(missing_ok=True)


def _arrays_of(group: zarr.Group) -> list[tuple[str, zarr.Array]]:
    """Every array of the dataset layout (``data/*``, ``meta/*``) by key."""
    out = []
    for name in (keys.DATA_GROUP, keys.META_GROUP):
        if name in group and isinstance(group[name], zarr.Group):
            out.extend((f"{name}/{child}", arr) for child, arr in group[name].arrays())
    return out


def _marked(group: zarr.Group) -> bool:
    """Whether the dataset was written with a chunk digest manifest (the ``meta`` group says so)."""
    if keys.META_GROUP not in group:
        return False
    meta = group[keys.META_GROUP]
    return isinstance(meta, zarr.Group) and keys.ATTR_CHUNK_DIGESTS in meta.attrs


def _publish(stage: Path, path: Path) -> None:
    """Put the finished ``stage`` at ``path`` by renames (the old ``path``, if any, is removed)."""
    if not path.exists():
        os.replace(stage, path)
        return
    old = path.with_name(f".{path.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    os.replace(path, old)
    os.replace(stage, path)  # a kill before this leaves no output: a rerun starts over
    if old.is_dir():
        shutil.rmtree(old, ignore_errors=True)
    else:
        old.unlink(missing_ok=True)


class DemoWriter:
    """Appends episodes to a zarr dataset, one committed episode at a time.

    The writer holds the output's lock from :meth:`create` / :meth:`open` to :meth:`close`
    (or the end of a ``with`` block, or the process).

    Example:
        >>> with DemoWriter.create("/tmp/demo.zarr", info, overwrite=True) as writer:  # doctest: +SKIP
        ...     writer.append(episode)
    """

    def __init__(
        self, path: str | Path, group: zarr.Group, lock: OutputLock | None = None, manifest: Manifest | None = None
    ) -> None:
        self.path = Path(path)
        self._group = group
        self._lock = lock
        # The chunk digests of the committed state (create() and open() publish it): each commit
        # hashes only the chunks it wrote. None: the dataset's own (none yet for the earlier layout).
        if manifest is None:
            manifest = read_manifest(self.path, _marked(group)) or Manifest(0, {})
        self._manifest = manifest
        self._tails: dict[str, NDArray[Any]] = {}  # per array, the committed rows of its last partial chunk
        self._members: set[str] | None = None  # the keys of the dataset's arrays (listed on the first commit)
        # Array handles and the committed ends are kept here: every zarr metadata lookup
        # is a round trip through zarr's event loop (~1 ms), the bulk of a small append.
        self._arrays: dict[str, zarr.Array] = {}
        ends = group[keys.META_EPISODE_ENDS]
        self._arrays[keys.META_EPISODE_ENDS] = ends
        committed = group.attrs.get(keys.ATTR_COMMITTED_EPISODES)
        n = ends.shape[0] if committed is None else int(committed)
        self._ends = [int(v) for v in ends[:n]] if n else []

    # The root attributes a dataset derived from a generated one keeps: where its targets were
    # drawn, how its source was parsed and how it was generated.
    DERIVED_ATTRS: tuple[str, ...] = (keys.ATTR_WORKSPACES, keys.ATTR_PARSE_DISTANCE, keys.ATTR_GENERATION)

    @classmethod
    def create_like(cls, path: str | Path, like: DemoDataset) -> DemoWriter:
        """Start a new dataset at ``path`` (replacing one there) of ``like``'s task, layout and generation attributes.

        For datasets derived from another one's episodes (the successful replays of a
        validation, the same demos with re-rendered observations).
        """
        attrs = {name: like.attrs[name] for name in cls.DERIVED_ATTRS if name in like.attrs}
        return cls.create(path, DatasetInfo(**{**like.info.__dict__}), overwrite=True, attrs=attrs)

    @classmethod
    def create(
        cls, path: str | Path, info: DatasetInfo, overwrite: bool = False, attrs: Mapping[str, Any] | None = None
    ) -> DemoWriter:
        """Start a new dataset at ``path`` (built aside and published by a rename).

        Args:
            path: the ``.zarr`` directory.
            info: dataset-wide metadata.
            overwrite: replace an existing ``path``.
            attrs: more root attributes, set before the dataset appears at ``path`` (what a
                resumed run checks must never be missing from an output).

        Raises:
            DatasetError: if ``path`` exists and ``overwrite`` is False.
            OutputLockedError: another writer holds ``path``.
        """
        path = Path(path)
        if path.is_symlink():  # staged and published at its target (a rename would replace the link itself)
            path = Path(os.path.realpath(path))
        lock = OutputLock(path).acquire()
        try:
            if path.exists() and not overwrite:
                raise DatasetError(f"{path}: already exists (pass overwrite=True, or open() it to append)")
            stage = path.with_name(f".{path.name}.staging")
            shutil.rmtree(stage, ignore_errors=True)  # left by a killed create (we hold the lock)
            stage.mkdir(parents=True)
            group = write_group(
                StorePath(LocalStore(stage)),
                {
                    keys.ATTR_FORMAT_VERSION: keys.FORMAT_VERSION,
                    keys.ATTR_ENV_ID: info.env_id,
                    keys.ATTR_ENV_KWARGS: dict(info.env_kwargs),
                    keys.ATTR_OBJECT_NAMES: list(info.object_names),
                    keys.ATTR_CAMERA_RESOLUTION: [int(v) for v in info.camera_resolution],
                    keys.ATTR_EPISODES_TRIED: info.episodes_tried,
                    keys.ATTR_ACTION_LAYOUT: info.action_layout.to_dict(),
                    keys.ATTR_AGENT_POS_LAYOUT: info.agent_pos_layout.to_dict(),
                    **dict(attrs or {}),
                    keys.ATTR_COMMITTED_EPISODES: 0,
                },
                new=True,
            )

            filters = tuple(_codecs()["filters"])
            cameras = (
                (keys.META_CAMERA_INTRINSICS, np.asarray(info.camera_intrinsics, np.float64)),
                (keys.META_CAMERA_EXTRINSICS, np.asarray(info.camera_extrinsics, np.float64)),
            )
            # Their fill value stays zarr's default for an array made from data (0.0): they are whole from the start.
            specs = [ArraySpec(key, value.shape[1:], len(value), value.dtype, 0.0, filters) for key, value in cameras]
            specs.append(
                ArraySpec(keys.META_EPISODE_ENDS, (), 4096, np.dtype(np.int64), _fill_value(np.int64), filters)
            )
            intrinsics, extrinsics, ends = create_arrays(group, specs)
            filled = append_rows([(intrinsics, cameras[0][1], None), (extrinsics, cameras[1][1], None)])
            arrays = {spec.key: arr for spec, arr in zip(specs, [a for a, _ in filled] + [ends], strict=True)}
            # Published with the rest: a new dataset has its manifest from the start.
            manifest = Manifest(0, {key: array_digests(stage, key, arr, arr.shape[0]) for key, arr in arrays.items()})
            members = set(arrays)
            write_manifest(stage, manifest)
            write_group(group.store_path / keys.META_GROUP, {keys.ATTR_CHUNK_DIGESTS: keys.DIGESTS_FILE})
            _publish(stage, path)
            writer = cls(path, zarr.open_group(str(path), mode="r+", zarr_format=2), lock, manifest)
            writer._members = members  # what it made: nothing to list
            return writer
        except BaseException:
            lock.release()
            raise

    @classmethod
    def open(cls, path: str | Path) -> DemoWriter:
        """Reopen an existing dataset to append, discarding what lies past the committed episodes.

        Raises:
            DatasetError: the committed part is not a valid dataset.
            OutputLockedError: another writer holds ``path``.
        """
        path = Path(path)
        lock = OutputLock(path).acquire()
        try:
            if path.is_dir():
                _remove_partials(path)
            load_dataset(path, repair=True)  # validates what is committed, chunk digests included
            writer = cls(path, zarr.open_group(str(path), mode="r+", zarr_format=2), lock)
            writer._reseal()
            writer._truncate_uncommitted()
            return writer
        except BaseException:
            lock.release()
            raise

    def close(self) -> None:
        """Release the output's lock (the data are committed already)."""
        if self._lock is not None:
            self._lock.release()

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def num_episodes(self) -> int:
        """Committed episodes."""
        return len(self._ends)

    def set_attr(self, name: str, value: Any) -> None:
        """Set a root attribute (e.g. ``episodes_tried`` at the end of a collection)."""
        if name == keys.ATTR_COMMITTED_EPISODES:
            raise DatasetError(f"{self.path}: {name!r} is written by commits only")
        self._set_attrs({name: value})

    def _set_attrs(self, values: Mapping[str, Any]) -> None:
        """Update root attributes in one atomic write of the attributes file."""
        self._group = write_group(self._group.store_path, {**self._group.attrs.asdict(), **values})

    def append(self, episode: Episode) -> None:
        """Write one episode; it is committed (visible to readers) only when this returns."""
        self.append_many([episode])

    def append_many(self, episodes: Sequence[Episode]) -> None:
        """Write several episodes as one commit (all or none become visible).

        One zarr append per array for the whole batch: zarr's fixed cost per operation
        (~1 ms) dominates small appends, so batching makes writing several times faster.
        """
        if not episodes:
            return
        n_eps = self.num_episodes
        start = self._ends[-1] if n_eps else 0
        for attr, name in ((keys.ATTR_AGENT_POS_LAYOUT, "agent_pos"), (keys.ATTR_ACTION_LAYOUT, "action")):
            layout = layout_from_attr(self._group.attrs.get(attr), f"{self.path}: root attribute {attr!r}")
            for episode in episodes:
                if np.shape(getattr(episode, name))[1] != layout.dim:
                    raise DatasetError(
                        f"{self.path}: episode {name} has {np.shape(getattr(episode, name))[1]} entries per step, "
                        f"but the dataset's {attr} {layout.name!r} has {layout.dim}"
                    )
        steps: dict[str, list[NDArray[Any]]] = {}
        per_episode: dict[str, list[NDArray[Any]]] = {}
        for episode in episodes:
            rows: dict[str, NDArray[Any]] = {
                keys.DATA_POINT_CLOUD: np.asarray(episode.point_cloud, np.float32),
                keys.DATA_AGENT_POS: np.asarray(episode.agent_pos, np.float32),
                keys.DATA_ACTION: np.asarray(episode.action, np.float32),
            }
            if episode.point_labels is not None:
                rows[_DATA_POINT_LABELS] = np.asarray(episode.point_labels, np.int16)
            for name, value in episode.step_extras.items():
                rows[f"{keys.DATA_GROUP}/{name}"] = np.asarray(value)
            meta: dict[str, NDArray[Any]] = {
                keys.META_INITIAL_OBJECT_POSES: np.asarray(episode.initial_object_poses, np.float64)[None],
                keys.META_FIRST_FRAME_LABELS: np.asarray(episode.first_frame_labels, np.int16)[None],
                keys.META_EPISODE_SEEDS: np.array([episode.seed], np.int64),
            }
            for name, value in episode.extras.items():
                meta[f"{keys.META_GROUP}/{name}"] = np.asarray(value)[None]
            for target, new in ((steps, rows), (per_episode, meta)):
                if target and set(target) != set(new):
                    raise DatasetError(f"{self.path}: episodes of one batch must have the same keys")
                for key, value in new.items():
                    target.setdefault(key, []).append(value)
        ends = start + np.cumsum([e.length for e in episodes])
        batches = (  # episode_ends after the rest, as its own batch: the ends never run ahead of the rows
            [(key, Rows(values), start) for key, values in steps.items()]  # not joined: see Rows
            + [(key, np.concatenate(values), n_eps) for key, values in per_episode.items()],
            [(keys.META_EPISODE_ENDS, ends.astype(np.int64), n_eps)],
        )
        written: dict[str, tuple[int, int]] = {}  # key: its rows before and after
        tails: dict[str, NDArray[Any]] = {}
        fresh: dict[str, dict[str, str]] = {}  # key: the digests of the chunks this commit stored
        for batch in batches:
            self._prepare_arrays(batch)
            stored = append_rows([(self._arrays[key], value, self._tails.get(key)) for key, value, _ in batch])
            for (key, value, before), (arr, digests) in zip(batch, stored, strict=True):
                self._arrays[key] = arr
                fresh[key] = digests
                written[key] = (before, before + len(value))
                tails[key] = self._tail_after(key, before, value)
        # The digests of the new state, published before the commit point: a kill between the two
        # leaves a manifest that also covers the committed prefix (see demogen_gym.data.digests).
        arrays = dict(self._manifest.arrays)
        for key, (before, after) in written.items():
            arrays[key] = array_digests(
                self.path,
                key,
                self._arrays[key],
                after,
                arrays.get(key),
                unchanged=before,
                tail_rows=tails[key],
                stored=fresh[key],
            )
        manifest = Manifest(n_eps + len(episodes), arrays)
        write_manifest(self.path, manifest)
        # The commit point: one atomic write of the root attributes.
        self._set_attrs({keys.ATTR_COMMITTED_EPISODES: n_eps + len(episodes)})
        self._manifest = manifest
        self._tails.update(tails)
        self._ends.extend(int(v) for v in ends)

    def _tail_after(self, key: str, before: int, value: NDArray[Any] | Rows) -> NDArray[Any]:
        """The rows of array ``key``'s last chunk once ``value`` follows its first ``before`` rows (none if it is full).

        Kept from commit to commit for the manifest's ``tail`` digest: reading them back through
        zarr costs ~1 ms an array, a quarter of a small commit.
        """
        arr = self._arrays[key]
        c0 = arr.chunks[0]
        first, last = before - before % c0, (before + len(value)) // c0 * c0
        rows = value if isinstance(value, Rows) else Rows([value])
        if last >= before:
            tail = rows.rows(last - before, len(rows))
        else:  # the chunk began in an earlier commit
            old = self._tails.get(key)
            if old is None or len(old) != before - first:
                old = arr[first:before]  # the first commit after a resume
            tail = np.concatenate([old[last - first :], rows.rows(0, len(rows))])
        return np.array(tail, dtype=arr.dtype)  # a copy (the batch is not kept), in the stored dtype

    def _append_rows(self, key: str, value: NDArray[Any], expected_len: int) -> dict[str, str]:
        """Append ``value`` to array ``key`` alone, after its first ``expected_len`` rows: one array of a commit.

        What a writer killed part-way through a commit leaves (the fault-injection tests use it).
        """
        self._prepare_arrays([(key, value, expected_len)])
        ((arr, digests),) = append_rows([(self._arrays[key], value, self._tails.get(key))])
        self._arrays[key] = arr
        self._tails.pop(key, None)  # rows past the committed ones: the next commit reads its tail back
        return digests

    def _prepare_arrays(self, batch: Sequence[tuple[str, NDArray[Any] | Rows, int]]) -> None:
        """Make each ``(key, rows, expected_len)`` of ``batch`` ready to take its rows after its first ``expected_len``.

        The arrays that do not exist yet are created together (:func:`~.chunk_writes.create_arrays`:
        through zarr's API each cost ~5 ms, a tenth of a 5,000-step commit); leftovers of a failed
        write are cut off.
        """
        g = self._group
        if self._members is None:  # every array of the dataset, listed once
            self._members = {key for key, _ in _arrays_of(g)}
        new = []
        for key, value, expected_len in batch:
            if key in self._arrays:
                continue
            if key in self._members:
                self._arrays[key] = g[key]
                continue
            if expected_len != 0:
                raise DatasetError(f"{self.path}: key {key!r} appears only from episode {self.num_episodes} on")
            new.append((key, value))
        specs = [
            ArraySpec(
                key,
                tuple(value.shape[1:]),
                _chunk_rows(key, value),
                value.dtype,
                _fill_value(value.dtype),
                tuple(_codecs()["filters"]),
            )
            for key, value in new
        ]
        for spec, arr in zip(specs, create_arrays(g, specs), strict=True):
            self._arrays[spec.key] = arr
            self._members.add(spec.key)
        for key, value, expected_len in batch:
            arr = self._arrays[key]
            if arr.shape[1:] != value.shape[1:]:
                raise DatasetError(
                    f"{self.path}: key {key!r} holds rows of shape {arr.shape[1:]}, got {value.shape[1:]}"
                )
            if arr.shape[0] != expected_len:  # leftovers of a failed write
                arr.resize((expected_len, *arr.shape[1:]))
                self._tails.pop(key, None)

    def _committed_rows(self, key: str, arr: zarr.Array) -> int:
        """The rows of array ``key`` that the committed episodes hold."""
        if key in (keys.META_CAMERA_INTRINSICS, keys.META_CAMERA_EXTRINSICS):
            return arr.shape[0]
        if key.startswith(keys.DATA_GROUP + "/"):
            return self._ends[-1] if self._ends else 0
        return self.num_episodes

    def _reseal(self) -> None:
        """Publish the manifest of the committed part as it is on disk, before the rest is truncated.

        The load before this checked every committed chunk (against the manifest, or by its
        checksum alone for a dataset of the earlier layout, which gains a manifest here). The
        digests of chunks holding only committed rows are kept; each array's last partial chunk is
        hashed again, as an unfinished commit may have rewritten it (its committed rows were
        checked by their ``tail`` digest). Truncating rewrites no chunk that holds committed rows.
        """
        arrays = {}
        for key, arr in _arrays_of(self._group):
            rows = self._committed_rows(key, arr)
            known = self._manifest.arrays.get(key)
            unchanged = min(rows, known.rows) if known is not None else 0
            arrays[key] = array_digests(self.path, key, arr, rows, known, unchanged)
        manifest = Manifest(self.num_episodes, arrays)
        # Unchanged (a resume with nothing to discard, or one refused after the open): the file stays as it is,
        # so that opening a dataset to append writes nothing until the first commit.
        if manifest != self._manifest or not (self.path / keys.DIGESTS_FILE).is_file():
            write_manifest(self.path, manifest)
        self._manifest = manifest
        if not _marked(self._group):  # after the manifest: a kill between the two leaves a manifest, which is checked
            self._group[keys.META_GROUP].attrs[keys.ATTR_CHUNK_DIGESTS] = keys.DIGESTS_FILE

    def _truncate_uncommitted(self) -> None:
        g = self._group
        n_eps = self.num_episodes
        t = self._ends[-1] if n_eps else 0
        for group_name, length in ((keys.DATA_GROUP, t), (keys.META_GROUP, n_eps)):
            if group_name not in g:
                continue
            for name, arr in g[group_name].arrays():
                key = f"{group_name}/{name}"
                if key in (keys.META_CAMERA_INTRINSICS, keys.META_CAMERA_EXTRINSICS):
                    continue
                if arr.shape[0] > length:
                    arr.resize((length, *arr.shape[1:]))
        if g.attrs.get(keys.ATTR_COMMITTED_EPISODES) != n_eps:  # a dataset of the earlier layout
            g.attrs[keys.ATTR_COMMITTED_EPISODES] = n_eps
        self._arrays = {keys.META_EPISODE_ENDS: g[keys.META_EPISODE_ENDS]}  # shapes changed under the old handles
        self._tails = {}
        self._members = None


class BufferedCommits:
    """Episodes handed to a :class:`DemoWriter` in commits by time or size, written by a thread.

    One commit per episode costs zarr's fixed ~1 ms per array operation on every episode;
    here episodes collect until ``seconds`` have passed since the last commit, ``max_bytes``
    are pending or ``every`` episodes are pending, and the commit (compression, file writes:
    both release the GIL) runs in a thread while the caller goes on synthesising. Every
    guarantee of :class:`DemoWriter` holds, as each batch is one :meth:`DemoWriter.append_many`:
    a kill loses the episodes not yet committed (at most ``seconds`` of work plus the
    commit in flight), which a rerun of a resumable producer regenerates identically.

    Args:
        writer: the open writer (its lock stays held by the caller).
        every: commit after this many pending episodes (None: by time and size only).
        seconds: commit once this long has passed since the last one.
        max_bytes: commit once this many bytes of episodes are pending.
        on_commit: called (in the writer thread) with the number of episodes each commit made visible.
    """

    def __init__(
        self,
        writer: DemoWriter,
        every: int | None = None,
        seconds: float = 1.0,
        max_bytes: int = 64 << 20,
        on_commit: Callable[[int], None] | None = None,
    ) -> None:
        if every is not None and every <= 0:
            raise DatasetError(f"{writer.path}: commit every must be positive, got {every}")
        self.writer = writer
        self.every, self.seconds, self.max_bytes = every, seconds, max_bytes
        self._on_commit = on_commit
        self._pending: list[Episode] = []
        self._bytes = 0
        self._last = time.monotonic()
        # One batch in flight and one waiting: synthesis runs ahead of the disk by at most that.
        self._queue: queue.Queue[list[Episode] | None] = queue.Queue(maxsize=1)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="demogen-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (batch := self._queue.get()) is not None:
            if self._error is not None:
                continue  # a failed commit: what follows it must not be committed
            try:
                self.writer.append_many(batch)
                if self._on_commit is not None:
                    self._on_commit(len(batch))
            except BaseException as err:  # re-raised in the caller's thread
                self._error = err

    def _check(self) -> None:
        if self._error is not None:
            raise self._error

    def add(self, episode: Episode) -> None:
        """Queue one episode; it becomes visible with the commit of its batch."""
        self._check()
        self._pending.append(episode)
        self._bytes += sum(np.asarray(a).nbytes for a in (episode.point_cloud, episode.agent_pos, episode.action))
        if (
            (self.every is not None and len(self._pending) >= self.every)
            or self._bytes >= self.max_bytes
            or time.monotonic() - self._last >= self.seconds
        ):
            self.flush()

    def flush(self) -> None:
        """Hand the pending episodes to the writer thread as one commit."""
        self._check()
        if self._pending:
            self._queue.put(self._pending)
        self._pending, self._bytes, self._last = [], 0, time.monotonic()

    def close(self) -> None:
        """Commit what is pending, wait for every commit, and raise a commit's error if one failed."""
        if self._thread.is_alive():
            try:
                if self._error is None and self._pending:
                    self._queue.put(self._pending)
                self._pending = []
            finally:
                self._queue.put(None)
                self._thread.join()
        self._check()

    def __enter__(self) -> BufferedCommits:
        return self

    def __exit__(self, *exc: object) -> None:
        # Episodes finished before an error or Ctrl-C are whole: committing them is safe and
        # saves their regeneration on the rerun.
        self.close()


@dataclass(frozen=True)
class DemoDataset:
    """A loaded, validated dataset, held in memory.

    Attributes:
        path: where it was read from.
        info: dataset-wide metadata.
        data: per-step arrays by key (``data/...``).
        meta: per-episode arrays by key (``meta/...``, without the camera matrices).
        episode_ends: ``(E,)`` exclusive ends.
        attrs: all root attributes as stored.
    """

    path: Path
    info: DatasetInfo
    data: Mapping[str, NDArray[Any]]
    meta: Mapping[str, NDArray[Any]]
    episode_ends: NDArray[np.int64]
    attrs: Mapping[str, Any] = field(default_factory=dict)

    @property
    def num_episodes(self) -> int:
        """Number of episodes."""
        return len(self.episode_ends)

    @property
    def num_steps(self) -> int:
        """Number of steps over all episodes."""
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    def episode_slice(self, i: int) -> slice:
        """Rows of episode ``i`` in the per-step arrays."""
        if not -self.num_episodes <= i < self.num_episodes:
            raise IndexError(f"{self.path}: episode {i} out of range (dataset has {self.num_episodes})")
        i %= self.num_episodes
        return slice(int(self.episode_ends[i - 1]) if i else 0, int(self.episode_ends[i]))

    def episode(self, i: int) -> Episode:
        """Episode ``i`` as an :class:`Episode`."""
        s = self.episode_slice(i)
        i %= self.num_episodes
        standard = {keys.META_INITIAL_OBJECT_POSES, keys.META_FIRST_FRAME_LABELS, keys.META_EPISODE_SEEDS}
        labels = self.data.get(_DATA_POINT_LABELS)
        core = {*_STEP_KEYS, _DATA_POINT_LABELS}
        return Episode(
            point_cloud=self.data[keys.DATA_POINT_CLOUD][s],
            agent_pos=self.data[keys.DATA_AGENT_POS][s],
            action=self.data[keys.DATA_ACTION][s],
            initial_object_poses=self.meta[keys.META_INITIAL_OBJECT_POSES][i],
            first_frame_labels=self.meta[keys.META_FIRST_FRAME_LABELS][i].astype(np.int32),
            seed=int(self.meta[keys.META_EPISODE_SEEDS][i]),
            point_labels=None if labels is None else labels[s].astype(np.int32),
            extras={k.split("/", 1)[1]: v[i] for k, v in self.meta.items() if k not in standard},
            step_extras={k.split("/", 1)[1]: v[s] for k, v in self.data.items() if k not in core},
        )


def _check_blosc_sizes(arr: zarr.Array, key: str, path: Path) -> None:
    """Earlier-layout arrays (blosc outside the checksum): each chunk's size must match its blosc header.

    Blosc reads as many bytes as its header says; a chunk cut short would be read past its
    end (a crash, not an error), so it is refused before decoding.
    """
    compressor = getattr(arr.metadata, "compressor", None)
    if compressor is None or getattr(compressor, "codec_id", None) != "blosc":
        return
    folder = path / key
    if not folder.is_dir():
        return
    for chunk in folder.iterdir():
        if chunk.name.startswith(".") or not chunk.is_file():
            continue
        with chunk.open("rb") as f:
            header = f.read(_BLOSC_HEADER)
        size = chunk.stat().st_size
        if len(header) < _BLOSC_HEADER or int.from_bytes(header[12:16], "little") != size:
            raise MalformedDatasetError(f"{path}: key {key!r} has a damaged chunk {chunk.name!r} (size {size} bytes)")


def _read(group: zarr.Group, key: str, path: Path, rows: int | None = None, whole: bool = True) -> NDArray[Any]:
    """Array ``key``, all of it or its first ``rows`` rows, checked for missing chunks and fill values.

    Args:
        group: the open root group.
        key: array path.
        path: the dataset (for messages).
        rows: read only this many leading rows (``None``: all).
        whole: also require every chunk of the array to be on disk (a finished dataset).
    """
    if key not in group:
        raise MissingKeyError(f"{path}: missing key {key!r}")
    arr = group[key]
    if not isinstance(arr, zarr.Array):
        raise MalformedDatasetError(f"{path}: key {key!r} is a group, expected an array")
    if whole and arr.size > 0 and arr.nchunks_initialized < arr.nchunks:
        raise MalformedDatasetError(
            f"{path}: key {key!r} is truncated: {arr.nchunks_initialized} of {arr.nchunks} chunks are on disk"
        )
    _check_blosc_sizes(arr, key, path)
    store = group.store_path.store
    checker = store if isinstance(store, DigestStore) else None
    n = arr.shape[0] if rows is None and arr.ndim else (rows or 0)
    if checker is not None:
        # A repair reads an array that may hold an unfinished commit's rows: its last chunk may be rewritten.
        checker.arm(key, arr, n, repair_tail=not whole and arr.ndim > 0 and arr.shape[0] > n)
    try:
        value = arr[...] if rows is None else arr[:rows]
    except Exception as err:  # a damaged chunk fails its checksum or its decompression
        if checker is not None:
            checker.check(key, None, n)  # a chunk not the committed one is the better explanation
        raise MalformedDatasetError(f"{path}: key {key!r} cannot be read ({type(err).__name__}: {err})") from None
    if checker is not None:
        checker.check(key, value, n)  # before any value is used
    fill = arr.fill_value
    if np.issubdtype(value.dtype, np.signedinteger) and fill is not None and fill == np.iinfo(value.dtype).min:
        if value.size and np.any(value == fill):
            # Our integer fill value is never a real value: this is a chunk that was never written.
            raise MalformedDatasetError(
                f"{path}: key {key!r} holds the fill value {int(fill)} (a chunk never written: truncated or "
                "unfinished write)"
            )
    return value


def dataset_size(path: str | Path) -> tuple[int, int]:
    """The committed episodes and steps of a dataset, from its attributes and episode ends alone.

    For a summary line: no array is read or checked but the ends (:func:`load_dataset` checks all).

    Raises:
        DatasetError: ``path`` is not a dataset of this layout.
    """
    path = Path(path)
    try:
        root = zarr.open_group(str(path), mode="r", zarr_format=2)
        ends = root[keys.META_EPISODE_ENDS]
        committed = root.attrs.get(keys.ATTR_COMMITTED_EPISODES)
        n = ends.shape[0] if committed is None else int(committed)
        return n, int(ends[n - 1]) if n else 0
    except (KeyError, OSError, ValueError, TypeError, zarr.errors.BaseZarrError) as err:
        raise DatasetError(f"{path}: not a dataset ({type(err).__name__}: {err})") from None


def load_dataset(path: str | Path, repair: bool = False) -> DemoDataset:
    """Read and validate a dataset written by :class:`DemoWriter` (or any same-layout zarr).

    A damaged dataset of any kind (missing, truncated or corrupt chunks, edited metadata or
    attributes) ends in one of the errors below, never in another exception or a crash.

    Args:
        path: the ``.zarr`` directory.
        repair: ignore what lies past the last committed episode (left by a killed writer)
            instead of rejecting it.

    Raises:
        DatasetError: the path is not a zarr group.
        MissingKeyError: a required key or attribute is absent (names file and key).
        MalformedDatasetError: a key has the wrong shape, dtype or content.
        ChunkDigestError: (a MalformedDatasetError) a chunk is not the one committed at its position
            (moved, swapped or edited: names file, key and chunk), or the digest manifest is missing
            or damaged (:mod:`demogen_gym.data.digests`).
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset")
    try:
        return _load(path, repair)
    except DemoGenError:
        raise
    except Exception as err:  # zarr or numpy on metadata no writer of ours produces
        raise MalformedDatasetError(f"{path}: cannot be read ({type(err).__name__}: {err})") from None


def _committed(attrs: Mapping[str, Any], stored: int, path: Path) -> int:
    """The committed episode count: the attribute, or every stored end for datasets without it."""
    value = attrs.get(keys.ATTR_COMMITTED_EPISODES)
    if value is None:
        return stored
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= stored:
        raise MalformedDatasetError(
            f"{path}: root attribute {keys.ATTR_COMMITTED_EPISODES!r} = {value!r} must be an integer in "
            f"[0, {stored}] (the stored episode ends)"
        )
    return value


def _check_attrs(attrs: Mapping[str, Any], path: Path) -> None:
    for name in (keys.ATTR_ENV_ID, keys.ATTR_OBJECT_NAMES):
        if name not in attrs:
            raise MissingKeyError(f"{path}: missing root attribute {name!r}")
    checks = (
        (keys.ATTR_ENV_ID, lambda v: isinstance(v, str), "a string"),
        (
            keys.ATTR_OBJECT_NAMES,
            lambda v: isinstance(v, list) and all(isinstance(n, str) for n in v),
            "a list of names",
        ),
        (keys.ATTR_ENV_KWARGS, lambda v: v is None or isinstance(v, dict), "a JSON object"),
        (
            keys.ATTR_CAMERA_RESOLUTION,
            lambda v: v is None or (isinstance(v, list) and len(v) == 2 and all(type(x) is int for x in v)),
            "[width, height]",
        ),
        (
            keys.ATTR_EPISODES_TRIED,
            lambda v: v is None or (type(v) is int and v >= 0),
            "a non-negative integer or null",
        ),
    )
    for name, ok, allowed in checks:
        if name in attrs and not ok(attrs[name]):
            raise MalformedDatasetError(f"{path}: root attribute {name!r} = {attrs[name]!r} must be {allowed}")


def _load(path: Path, repair: bool) -> DemoDataset:
    # Every chunk is read through the digest check (it passes everything for a dataset without a manifest).
    store = DigestStore(LocalStore(path, read_only=True))
    try:
        group = zarr.open_group(store=store, mode="r")
    except Exception as err:
        raise DatasetError(f"{path}: not a readable zarr group ({type(err).__name__}: {err})") from None

    attrs = dict(group.attrs)
    _check_attrs(attrs, path)
    store.use(read_manifest(path, _marked(group)))
    if keys.META_EPISODE_ENDS not in group:
        raise MissingKeyError(f"{path}: missing key {keys.META_EPISODE_ENDS!r}")
    ends_arr = group[keys.META_EPISODE_ENDS]
    if not isinstance(ends_arr, zarr.Array) or ends_arr.ndim != 1 or not np.issubdtype(ends_arr.dtype, np.integer):
        raise MalformedDatasetError(f"{path}: key {keys.META_EPISODE_ENDS!r} must be a 1-D integer array")
    e = _committed(attrs, ends_arr.shape[0], path)
    if e < ends_arr.shape[0] and not repair:
        raise MalformedDatasetError(
            f"{path}: key {keys.META_EPISODE_ENDS!r} has {ends_arr.shape[0]} entries but {e} episodes are committed "
            "(truncated or unfinished write)"
        )
    if store.manifest is not None and store.manifest.committed_episodes < e:
        # Published before each commit point: it can be ahead of the count (a kill between), never behind.
        raise ChunkDigestError(
            f"{path}: {keys.DIGESTS_FILE!r} was written for {store.manifest.committed_episodes} committed episodes, "
            f"but {e} are committed (a stale manifest)"
        )
    ends = _read(group, keys.META_EPISODE_ENDS, path, e, whole=not repair)
    if len(ends) and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
        raise MalformedDatasetError(f"{path}: key {keys.META_EPISODE_ENDS!r} must be positive and strictly increasing")
    t = int(ends[-1]) if len(ends) else 0

    def rows_of(key: str, expected: int, unit: str) -> NDArray[Any]:
        if key not in group:
            raise MissingKeyError(f"{path}: missing key {key!r}")
        arr = group[key]
        if not isinstance(arr, zarr.Array) or arr.ndim == 0:
            raise MalformedDatasetError(f"{path}: key {key!r} must be an array with a leading axis")
        n = arr.shape[0]
        if n < expected or (n > expected and not repair):
            if unit == "rows":
                raise MalformedDatasetError(
                    f"{path}: key {key!r} has {n} rows but {keys.META_EPISODE_ENDS!r} says {expected} "
                    "(truncated or unfinished write)"
                )
            raise MalformedDatasetError(f"{path}: key {key!r} has {n} entries for {expected} episodes")
        return _read(group, key, path, expected, whole=not repair)

    data: dict[str, NDArray[Any]] = {}
    optional = (
        [f"{keys.DATA_GROUP}/{name}" for name, _ in group[keys.DATA_GROUP].arrays()] if keys.DATA_GROUP in group else []
    )
    if e == 0:
        # Published before its first commit (or killed during it): valid, and empty. Arrays
        # the first commit created before it died hold only uncommitted rows.
        if not repair:
            meta_names = [f"{keys.META_GROUP}/{n}" for n, _ in group[keys.META_GROUP].arrays()]
            for key in (*optional, *meta_names):
                if key not in (keys.META_CAMERA_INTRINSICS, keys.META_CAMERA_EXTRINSICS) and group[key].shape[0]:
                    raise MalformedDatasetError(
                        f"{path}: key {key!r} has {group[key].shape[0]} rows but no episode is committed "
                        "(truncated or unfinished write)"
                    )
        info = _info(group, attrs, path)
        _check_committed_arrays(group, store, path)
        return DemoDataset(path=path, info=info, data={}, meta={}, episode_ends=np.zeros(0, np.int64), attrs=attrs)
    for key in dict.fromkeys((*_STEP_KEYS, *optional)):
        data[key] = rows_of(key, t, "rows")
    pc = data[keys.DATA_POINT_CLOUD]
    if pc.ndim != 3 or pc.shape[2] not in (3, 6):
        raise MalformedDatasetError(f"{path}: key {keys.DATA_POINT_CLOUD!r} must be (T, N, 3|6), got {pc.shape}")
    layouts = _layouts(attrs, path)
    for key, attr in ((keys.DATA_AGENT_POS, keys.ATTR_AGENT_POS_LAYOUT), (keys.DATA_ACTION, keys.ATTR_ACTION_LAYOUT)):
        dim = layouts[attr].dim
        if data[key].ndim != 2 or data[key].shape[1] != dim:
            raise MalformedDatasetError(
                f"{path}: key {key!r} must be (T, {dim}) for its layout {attr!r} = {layouts[attr].name!r}, "
                f"got {data[key].shape}"
            )

    k = len(attrs[keys.ATTR_OBJECT_NAMES])
    meta: dict[str, NDArray[Any]] = {}
    if keys.META_GROUP not in group:
        raise MissingKeyError(f"{path}: missing group {keys.META_GROUP!r}")
    for name, _ in group[keys.META_GROUP].arrays():
        key = f"{keys.META_GROUP}/{name}"
        if key in (keys.META_EPISODE_ENDS, keys.META_CAMERA_INTRINSICS, keys.META_CAMERA_EXTRINSICS):
            continue
        meta[key] = rows_of(key, e, "entries")
    for key, arr in (*data.items(), *meta.items()):
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            raise MalformedDatasetError(f"{path}: key {key!r} has non-finite values")
    for key in (keys.META_INITIAL_OBJECT_POSES, keys.META_FIRST_FRAME_LABELS, keys.META_EPISODE_SEEDS):
        if key not in meta:
            if e == 0:
                continue
            raise MissingKeyError(f"{path}: missing key {key!r}")
    if e and meta[keys.META_INITIAL_OBJECT_POSES].shape[1:] != (k, POSE_DIM):
        raise MalformedDatasetError(
            f"{path}: key {keys.META_INITIAL_OBJECT_POSES!r} must be (E, K={k}, 7), "
            f"got {meta[keys.META_INITIAL_OBJECT_POSES].shape}"
        )
    if e and meta[keys.META_FIRST_FRAME_LABELS].shape[1:] != pc.shape[1:2]:
        raise MalformedDatasetError(
            f"{path}: key {keys.META_FIRST_FRAME_LABELS!r} must be (E, N={pc.shape[1]}), "
            f"got {meta[keys.META_FIRST_FRAME_LABELS].shape}"
        )
    info = _info(group, attrs, path)
    _check_committed_arrays(group, store, path)
    return DemoDataset(path=path, info=info, data=data, meta=meta, episode_ends=ends.astype(np.int64), attrs=attrs)


def _check_committed_arrays(group: zarr.Group, store: DigestStore, path: Path) -> None:
    """Every array the manifest has committed rows of is still there (an optional one deleted would load without it).

    Checked last, so that a missing required key is reported as such first.
    """
    if store.manifest is None:
        return
    for key, entry in store.manifest.arrays.items():
        if entry.rows and key not in group:
            raise ChunkDigestError(
                f"{path}: key {key!r} has {entry.rows} committed rows in {keys.DIGESTS_FILE!r} but is not in the "
                "dataset"
            )


MAX_POSITION_M = 10.0
"""The farthest (m) a stored EE position may lie from the world origin: farther is another unit (mm) or a fault."""
QUAT_NORM_TOL = 1e-3
"""How far from 1 the norm of a stored quaternion may be (float32 rounding of a unit one is ~1e-7)."""


def check_dataset(ds: DemoDataset) -> DemoDataset:
    """What the commands rely on beyond :func:`load_dataset`'s structure: one line naming the key, row and expectation.

    Every command checks its input datasets with this before any work (``demogen_gym.cli.args``);
    library code may call it too. Returns ``ds``.

    Raises:
        MalformedDatasetError: the first thing found wrong.
    """
    if ds.num_episodes == 0:  # a begun, never-filled output: no key to read, no configuration to use
        raise MalformedDatasetError(f"{ds.path}: the dataset has no episodes (expected at least one)")
    layouts = {keys.ATTR_ACTION_LAYOUT: ds.info.action_layout, keys.ATTR_AGENT_POS_LAYOUT: ds.info.agent_pos_layout}
    _check_content(ds.data, ds.meta, ds.attrs, layouts, len(ds.info.object_names), Path(ds.path))
    _check_camera_and_scalars(ds, Path(ds.path))
    return ds


def _check_camera_and_scalars(ds: DemoDataset, path: Path) -> None:
    """Float camera matrices and object poses; a positive parse distance; a camera resolution of two sizes."""
    for key, value in (
        (keys.META_CAMERA_INTRINSICS, ds.info.camera_intrinsics),
        (keys.META_CAMERA_EXTRINSICS, ds.info.camera_extrinsics),
        *((k, ds.meta[k]) for k in (keys.META_INITIAL_OBJECT_POSES, keys.META_TARGET_OBJECT_POSES) if k in ds.meta),
    ):
        if not np.issubdtype(np.asarray(value).dtype, np.floating):
            raise MalformedDatasetError(f"{path}: key {key!r} must be float, got dtype {np.asarray(value).dtype}")
    if not ds.info.env_id.strip():
        raise MalformedDatasetError(f"{path}: root attribute {keys.ATTR_ENV_ID!r} is empty (expected an env id)")
    points = ds.info.env_kwargs.get("num_points")
    cloud = ds.data.get(keys.DATA_POINT_CLOUD)
    if points is not None and cloud is not None and cloud.ndim == 3 and points != cloud.shape[1]:
        raise MalformedDatasetError(
            f"{path}: root attribute {keys.ATTR_ENV_KWARGS!r} says num_points={points!r}, but "
            f"{keys.DATA_POINT_CLOUD!r} holds {cloud.shape[1]} points per frame"
        )
    distance = ds.attrs.get(keys.ATTR_PARSE_DISTANCE)
    if distance is not None:
        values = distance if isinstance(distance, list) else [distance]
        if not values or not all(_is_positive_number(v) for v in values):
            raise MalformedDatasetError(
                f"{path}: root attribute {keys.ATTR_PARSE_DISTANCE!r} must be a positive distance (m) or a list of "
                f"them, one per object; got {distance!r}"
            )
    resolution = ds.attrs.get(keys.ATTR_CAMERA_RESOLUTION)
    if resolution is not None and not (
        isinstance(resolution, list)
        and len(resolution) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in resolution)
    ):
        raise MalformedDatasetError(
            f"{path}: root attribute {keys.ATTR_CAMERA_RESOLUTION!r} must be [width, height] in pixels, got "
            f"{resolution!r}"
        )


def _is_positive_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def _check_content(
    data: Mapping[str, NDArray[Any]],
    meta: Mapping[str, NDArray[Any]],
    attrs: Mapping[str, Any],
    layouts: Mapping[str, Layout],
    k: int,
    path: Path,
) -> None:
    """The checks of :func:`check_dataset`.

    Float steps; EE positions within :data:`MAX_POSITION_M` and unit quaternions in every pose part of
    the actions and the proprio; first-frame labels in ``[0, K]`` with some object in each episode;
    initial object poses with unit quaternions; a ``workspaces`` attribute that parses.
    """
    for key in (keys.DATA_ACTION, keys.DATA_AGENT_POS, keys.DATA_POINT_CLOUD):
        if not np.issubdtype(data[key].dtype, np.floating):
            raise MalformedDatasetError(f"{path}: key {key!r} must be float, got dtype {data[key].dtype}")
    for key, attr in ((keys.DATA_ACTION, keys.ATTR_ACTION_LAYOUT), (keys.DATA_AGENT_POS, keys.ATTR_AGENT_POS_LAYOUT)):
        values = data[key]
        if not len(values):
            continue
        for part in layouts[attr].pose_parts:
            pos = np.abs(np.asarray(values[:, part.position], np.float64))
            if pos.max() > MAX_POSITION_M:
                row = int(np.argmax(pos.max(axis=1)))
                raise MalformedDatasetError(
                    f"{path}: key {key!r} row {row}: the {part.name!r} position {values[row, part.position].tolist()} "
                    f"lies over {MAX_POSITION_M:g} m from the origin (millimetres? metres expected)"
                )
            norms = np.linalg.norm(np.asarray(values[:, part.quaternion], np.float64), axis=1)
            bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)
            if len(bad):
                row = int(bad[0])
                raise MalformedDatasetError(
                    f"{path}: key {key!r} row {row}: the {part.name!r} quaternion "
                    f"{values[row, part.quaternion].tolist()} has norm {norms[row]:.4g}, not 1 ({len(bad)} such rows)"
                )
    labels = meta.get(keys.META_FIRST_FRAME_LABELS)
    if labels is not None and len(labels):
        if not np.issubdtype(labels.dtype, np.integer):
            raise MalformedDatasetError(
                f"{path}: key {keys.META_FIRST_FRAME_LABELS!r} must be integer labels, got {labels.dtype}"
            )
        if labels.min() < 0 or labels.max() > k:
            raise MalformedDatasetError(
                f"{path}: key {keys.META_FIRST_FRAME_LABELS!r} holds labels in [{labels.min()}, {labels.max()}]; "
                f"expected 0 (not an object) to {k} (the objects {attrs[keys.ATTR_OBJECT_NAMES]})"
            )
        if k:
            empty = np.flatnonzero(~np.any(labels > 0, axis=1))
            if len(empty):
                raise MalformedDatasetError(
                    f"{path}: key {keys.META_FIRST_FRAME_LABELS!r} episode {int(empty[0])}: no point is labelled "
                    f"as an object ({len(empty)} such episodes)"
                )
    poses = meta.get(keys.META_INITIAL_OBJECT_POSES)
    if poses is not None and poses.size:
        norms = np.linalg.norm(np.asarray(poses[..., 3:7], np.float64), axis=-1)
        if np.any(np.abs(norms - 1.0) > QUAT_NORM_TOL):
            e, o = (int(i) for i in np.argwhere(np.abs(norms - 1.0) > QUAT_NORM_TOL)[0])
            raise MalformedDatasetError(
                f"{path}: key {keys.META_INITIAL_OBJECT_POSES!r} episode {e} object {o}: quaternion norm "
                f"{norms[e, o]:.4g}, not 1"
            )
    workspaces = attrs.get(keys.ATTR_WORKSPACES)
    if workspaces is not None:
        from demogen_gym.exceptions import WorkspaceError
        from demogen_gym.geometry.workspace import Workspace

        if not isinstance(workspaces, Mapping):
            raise MalformedDatasetError(
                f"{path}: root attribute {keys.ATTR_WORKSPACES!r} must map range names to object ranges, "
                f"got {type(workspaces).__name__}"
            )
        for name, items in workspaces.items():
            try:
                if not isinstance(items, list):
                    raise WorkspaceError(f"expected a list of object ranges, got {type(items).__name__}")
                Workspace.from_list(items)
            except (WorkspaceError, TypeError, ValueError, KeyError) as err:
                raise MalformedDatasetError(
                    f"{path}: root attribute {keys.ATTR_WORKSPACES!r}[{name!r}]: {' '.join(str(err).split())}"
                ) from None


def _layouts(attrs: Mapping[str, Any], path: Path) -> dict[str, Layout]:
    """The action and proprio layouts stored as root attributes (``SINGLE_ARM`` where absent: older datasets)."""
    out = {}
    for attr in (keys.ATTR_ACTION_LAYOUT, keys.ATTR_AGENT_POS_LAYOUT):
        try:
            out[attr] = layout_from_attr(attrs.get(attr), f"{path}: root attribute {attr!r}")
        except LayoutError as err:
            raise MalformedDatasetError(str(err)) from None
    return out


def _check_format_version(attrs: Mapping[str, Any], path: Path) -> None:
    """The format version, where stated (datasets from before it have none): an integer this code reads."""
    if keys.ATTR_FORMAT_VERSION not in attrs:
        return
    version = attrs[keys.ATTR_FORMAT_VERSION]
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise MalformedDatasetError(
            f"{path}: root attribute {keys.ATTR_FORMAT_VERSION!r} must be a format number (1 to "
            f"{keys.FORMAT_VERSION}), got {version!r}"
        )
    if version > keys.FORMAT_VERSION:
        raise MalformedDatasetError(
            f"{path}: written in format {version} by a newer demogen-gym; this one reads formats 1 to "
            f"{keys.FORMAT_VERSION} (upgrade demogen-gym)"
        )


def _info(group: zarr.Group, attrs: Mapping[str, Any], path: Path) -> DatasetInfo:
    _check_format_version(attrs, path)
    layouts = _layouts(attrs, path)
    camera = {}
    for key, shape in ((keys.META_CAMERA_INTRINSICS, (3, 3)), (keys.META_CAMERA_EXTRINSICS, (4, 4))):
        camera[key] = _read(group, key, path)
        if camera[key].shape != shape or not np.all(np.isfinite(camera[key])):
            raise MalformedDatasetError(f"{path}: key {key!r} must be a finite {shape[0]}x{shape[1]} matrix")
    return DatasetInfo(
        env_id=str(attrs[keys.ATTR_ENV_ID]),
        env_kwargs=dict(attrs.get(keys.ATTR_ENV_KWARGS) or {}),
        object_names=tuple(attrs[keys.ATTR_OBJECT_NAMES]),
        camera_intrinsics=camera[keys.META_CAMERA_INTRINSICS],
        camera_extrinsics=camera[keys.META_CAMERA_EXTRINSICS],
        camera_resolution=tuple(attrs.get(keys.ATTR_CAMERA_RESOLUTION) or (0, 0)),
        episodes_tried=attrs.get(keys.ATTR_EPISODES_TRIED),
        action_layout=layouts[keys.ATTR_ACTION_LAYOUT],
        agent_pos_layout=layouts[keys.ATTR_AGENT_POS_LAYOUT],
    )
