"""Demonstration datasets on disk: the zarr layout, a crash-safe writer and a strict loader.

Layout (zarr format 2, the diffusion_policy / DP3 ``ReplayBuffer`` layout, plus what
DemoGen needs). ``T`` is the total number of steps, ``E`` of episodes, ``N`` points,
``K`` objects:

=================================  ==============  =========================================
key                                shape           meaning
=================================  ==============  =========================================
``data/point_cloud``               (T, N, 3|6)     observation clouds, world frame
``data/agent_pos``                 (T, 8)          EE pose + gripper opening
``data/action``                    (T, 8)          absolute EE-pose actions
``data/point_labels`` (optional)   (T, N)          per-point object labels
``meta/episode_ends``              (E,)            exclusive end index of each episode
``meta/initial_object_poses``      (E, K, 7)       object poses at reset
``meta/first_frame_point_labels``  (E, N)          labels of each episode's first cloud
``meta/episode_seeds``             (E,)            reset seed of each episode
``meta/camera_intrinsics``         (3, 3)          pinhole K
``meta/camera_extrinsics``         (4, 4)          world-from-camera, OpenCV axes
=================================  ==============  =========================================

Root attributes: ``env_id``, ``env_kwargs``, ``object_names``, ``camera_resolution``,
``episodes_tried``, ``demogen_format_version``. Extra per-episode arrays (e.g. a generated
episode's target configuration) go under ``meta/`` with a leading axis of ``E``.

Integrity: every chunk carries a Fletcher-32 checksum (a numcodecs filter, readable by
any zarr-2 reader with numcodecs), so a damaged chunk fails loudly instead of decoding
to wrong numbers.

Crash safety: an episode's rows are appended to every array first and ``meta/episode_ends``
last; zarr writes each chunk by atomic rename. A writer killed mid-episode therefore leaves
rows past the last committed end, which :meth:`DemoWriter.open` discards — committed
episodes are never lost or altered.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr
from numpy.typing import NDArray

from demogen_gym import keys
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, MissingKeyError
from demogen_gym.pose import ACTION_DIM, AGENT_POS_DIM, POSE_DIM

__all__ = ["Episode", "DatasetInfo", "DemoDataset", "DemoWriter", "load_dataset"]

_STEP_KEYS = (keys.DATA_POINT_CLOUD, keys.DATA_AGENT_POS, keys.DATA_ACTION)
_DATA_POINT_LABELS = f"{keys.DATA_GROUP}/{keys.POINT_LABELS}"
_CHUNK_STEPS = 64  # an append rewrites the last partial chunk: keep chunks small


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
        for name, arr, dim in (("agent_pos", self.agent_pos, AGENT_POS_DIM), ("action", self.action, ACTION_DIM)):
            if np.shape(arr) != (t, dim):
                raise ValueError(f"{name} must be (T={t}, {dim}), got {np.shape(arr)}")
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
    """

    env_id: str
    env_kwargs: Mapping[str, Any]
    object_names: tuple[str, ...]
    camera_intrinsics: NDArray[np.float64]
    camera_extrinsics: NDArray[np.float64]
    camera_resolution: tuple[int, int]
    episodes_tried: int | None = None

    def __post_init__(self) -> None:
        if np.shape(self.camera_intrinsics) != (3, 3):
            raise ValueError(f"camera_intrinsics must be 3x3, got {np.shape(self.camera_intrinsics)}")
        if np.shape(self.camera_extrinsics) != (4, 4):
            raise ValueError(f"camera_extrinsics must be 4x4, got {np.shape(self.camera_extrinsics)}")
        try:
            json.dumps(dict(self.env_kwargs))
        except TypeError as err:
            raise ValueError(f"env_kwargs must be JSON-serialisable: {err}") from None


def _checksum() -> list[Any]:
    """A Fletcher-32 checksum filter for every chunk.

    A chunk cut short can otherwise decode to plausible numbers (blosc does not check),
    i.e. a silently wrong dataset.
    """
    return [numcodecs.Fletcher32()]


def _fill_value(dtype: Any) -> Any:
    """A fill value no real row can equal, so that zarr never skips writing a chunk.

    zarr leaves a chunk off disk when it holds only the fill value; with NaN (never valid
    here) or the most negative integer (labels, seeds and indices are never negative) every
    written chunk is stored, and a missing chunk always means a truncated file.
    """
    dtype = np.dtype(dtype)
    return np.nan if np.issubdtype(dtype, np.floating) else np.iinfo(dtype).min


class DemoWriter:
    """Appends episodes to a zarr dataset, one committed episode at a time.

    Example:
        >>> writer = DemoWriter.create("/tmp/demo.zarr", info, overwrite=True)  # doctest: +SKIP
        >>> writer.append(episode)  # doctest: +SKIP
    """

    def __init__(self, path: str | Path, group: zarr.Group) -> None:
        self.path = Path(path)
        self._group = group
        # Array handles and the committed ends are kept here: every zarr metadata lookup
        # is a round trip through zarr's event loop (~1 ms), the bulk of a small append.
        self._arrays: dict[str, zarr.Array] = {}
        ends = group[keys.META_EPISODE_ENDS]
        self._arrays[keys.META_EPISODE_ENDS] = ends
        self._ends = [int(v) for v in ends[:]] if ends.shape[0] else []

    @classmethod
    def create(cls, path: str | Path, info: DatasetInfo, overwrite: bool = False) -> DemoWriter:
        """Start a new dataset at ``path``.

        Raises:
            DatasetError: if ``path`` exists and ``overwrite`` is False.
        """
        path = Path(path)
        if path.exists() and not overwrite:
            raise DatasetError(f"{path}: already exists (pass overwrite=True, or open() it to append)")
        path.parent.mkdir(parents=True, exist_ok=True)
        group = zarr.open_group(str(path), mode="w", zarr_format=2)
        group.attrs.update(
            {
                keys.ATTR_FORMAT_VERSION: keys.FORMAT_VERSION,
                keys.ATTR_ENV_ID: info.env_id,
                keys.ATTR_ENV_KWARGS: dict(info.env_kwargs),
                keys.ATTR_OBJECT_NAMES: list(info.object_names),
                keys.ATTR_CAMERA_RESOLUTION: [int(v) for v in info.camera_resolution],
                keys.ATTR_EPISODES_TRIED: info.episodes_tried,
            }
        )
        for key, value in (
            (keys.META_CAMERA_INTRINSICS, info.camera_intrinsics),
            (keys.META_CAMERA_EXTRINSICS, info.camera_extrinsics),
        ):
            group.create_array(key, data=np.asarray(value, np.float64), filters=_checksum())
        group.create_array(
            keys.META_EPISODE_ENDS,
            shape=(0,),
            chunks=(4096,),
            dtype=np.int64,
            fill_value=_fill_value(np.int64),
            filters=_checksum(),
        )
        return cls(path, group)

    @classmethod
    def open(cls, path: str | Path) -> DemoWriter:
        """Reopen an existing dataset to append, discarding rows of an unfinished episode."""
        path = Path(path)
        load_dataset(path, repair=True)  # validates what is committed
        writer = cls(path, zarr.open_group(str(path), mode="r+", zarr_format=2))
        writer._truncate_uncommitted()
        return writer

    @property
    def num_episodes(self) -> int:
        """Committed episodes."""
        return len(self._ends)

    def set_attr(self, name: str, value: Any) -> None:
        """Set a root attribute (e.g. ``episodes_tried`` at the end of a collection)."""
        self._group.attrs[name] = value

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
        for key, values in steps.items():
            self._append_rows(key, np.concatenate(values), start)
        for key, values in per_episode.items():
            self._append_rows(key, np.concatenate(values), n_eps)
        ends = start + np.cumsum([e.length for e in episodes])
        self._arrays[keys.META_EPISODE_ENDS].append(ends.astype(np.int64))  # the commit point
        self._ends.extend(int(v) for v in ends)

    def _append_rows(self, key: str, value: NDArray[Any], expected_len: int) -> None:
        g = self._group
        if key not in self._arrays and key in g:
            self._arrays[key] = g[key]
        if key not in self._arrays:
            if expected_len != 0:
                raise DatasetError(f"{self.path}: key {key!r} appears only from episode {self.num_episodes} on")
            chunk0 = _CHUNK_STEPS if key.startswith(keys.DATA_GROUP + "/") else 1024
            g.create_array(
                key,
                shape=(0, *value.shape[1:]),
                chunks=(chunk0, *value.shape[1:]),
                dtype=value.dtype,
                fill_value=_fill_value(value.dtype),
                filters=_checksum(),
            )
            self._arrays[key] = g[key]
        arr = self._arrays[key]
        if arr.shape[1:] != value.shape[1:]:
            raise DatasetError(f"{self.path}: key {key!r} holds rows of shape {arr.shape[1:]}, got {value.shape[1:]}")
        if arr.shape[0] != expected_len:  # leftovers of a killed write
            arr.resize((expected_len, *arr.shape[1:]))
        arr.append(value)

    def _truncate_uncommitted(self) -> None:
        g = self._group
        n_eps = self.num_episodes
        t = self._ends[-1] if n_eps else 0
        for group_name, length in ((keys.DATA_GROUP, t), (keys.META_GROUP, n_eps)):
            if group_name not in g:
                continue
            for name, arr in g[group_name].arrays():
                key = f"{group_name}/{name}"
                if key in (keys.META_EPISODE_ENDS, keys.META_CAMERA_INTRINSICS, keys.META_CAMERA_EXTRINSICS):
                    continue
                if arr.shape[0] > length:
                    arr.resize((length, *arr.shape[1:]))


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


def _read(group: zarr.Group, key: str, path: Path) -> NDArray[Any]:
    if key not in group:
        raise MissingKeyError(f"{path}: missing key {key!r}")
    arr = group[key]
    if not isinstance(arr, zarr.Array):
        raise MalformedDatasetError(f"{path}: key {key!r} is a group, expected an array")
    if arr.nchunks_initialized < arr.nchunks and arr.size > 0:
        raise MalformedDatasetError(
            f"{path}: key {key!r} is truncated: {arr.nchunks_initialized} of {arr.nchunks} chunks are on disk"
        )
    try:
        return arr[...]
    except Exception as err:  # a chunk file cut short fails to decompress
        raise MalformedDatasetError(f"{path}: key {key!r} cannot be read ({type(err).__name__}: {err})") from None


def load_dataset(path: str | Path, repair: bool = False) -> DemoDataset:
    """Read and validate a dataset written by :class:`DemoWriter` (or any same-layout zarr).

    Args:
        path: the ``.zarr`` directory.
        repair: ignore rows past the last committed episode (left by a killed writer)
            instead of rejecting them.

    Raises:
        DatasetError: the path is not a zarr group.
        MissingKeyError: a required key or attribute is absent (names file and key).
        MalformedDatasetError: a key has the wrong shape, dtype or content.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset")
    try:
        group = zarr.open_group(str(path), mode="r")
    except Exception as err:
        raise DatasetError(f"{path}: not a readable zarr group ({type(err).__name__}: {err})") from None

    attrs = dict(group.attrs)
    for name in (keys.ATTR_ENV_ID, keys.ATTR_OBJECT_NAMES):
        if name not in attrs:
            raise MissingKeyError(f"{path}: missing root attribute {name!r}")
    ends = _read(group, keys.META_EPISODE_ENDS, path)
    if ends.ndim != 1 or not np.issubdtype(ends.dtype, np.integer):
        raise MalformedDatasetError(
            f"{path}: key {keys.META_EPISODE_ENDS!r} must be a 1-D integer array, got {ends.dtype} {ends.shape}"
        )
    if len(ends) and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
        raise MalformedDatasetError(f"{path}: key {keys.META_EPISODE_ENDS!r} must be positive and strictly increasing")
    t, e = (int(ends[-1]) if len(ends) else 0), len(ends)

    data: dict[str, NDArray[Any]] = {}
    optional = (
        [f"{keys.DATA_GROUP}/{name}" for name, _ in group[keys.DATA_GROUP].arrays()] if keys.DATA_GROUP in group else []
    )
    for key in dict.fromkeys((*_STEP_KEYS, *optional)):
        arr = _read(group, key, path)
        if len(arr) < t or (len(arr) > t and not repair):
            raise MalformedDatasetError(
                f"{path}: key {key!r} has {len(arr)} rows but {keys.META_EPISODE_ENDS!r} says {t} "
                "(truncated or unfinished write)"
            )
        data[key] = arr[:t]
    pc = data[keys.DATA_POINT_CLOUD]
    if pc.ndim != 3 or pc.shape[2] not in (3, 6):
        raise MalformedDatasetError(f"{path}: key {keys.DATA_POINT_CLOUD!r} must be (T, N, 3|6), got {pc.shape}")
    for key, dim in ((keys.DATA_AGENT_POS, AGENT_POS_DIM), (keys.DATA_ACTION, ACTION_DIM)):
        if data[key].ndim != 2 or data[key].shape[1] != dim:
            raise MalformedDatasetError(f"{path}: key {key!r} must be (T, {dim}), got {data[key].shape}")
    for key, arr in data.items():
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            raise MalformedDatasetError(f"{path}: key {key!r} has non-finite values")

    k = len(attrs[keys.ATTR_OBJECT_NAMES])
    meta: dict[str, NDArray[Any]] = {}
    for name, _ in group[keys.META_GROUP].arrays():
        key = f"{keys.META_GROUP}/{name}"
        if key in (keys.META_EPISODE_ENDS, keys.META_CAMERA_INTRINSICS, keys.META_CAMERA_EXTRINSICS):
            continue
        value = _read(group, key, path)
        if len(value) < e or (len(value) > e and not repair):
            raise MalformedDatasetError(f"{path}: key {key!r} has {len(value)} entries for {e} episodes")
        meta[key] = value[:e]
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
    info = DatasetInfo(
        env_id=str(attrs[keys.ATTR_ENV_ID]),
        env_kwargs=dict(attrs.get(keys.ATTR_ENV_KWARGS) or {}),
        object_names=tuple(attrs[keys.ATTR_OBJECT_NAMES]),
        camera_intrinsics=_read(group, keys.META_CAMERA_INTRINSICS, path),
        camera_extrinsics=_read(group, keys.META_CAMERA_EXTRINSICS, path),
        camera_resolution=tuple(attrs.get(keys.ATTR_CAMERA_RESOLUTION) or (0, 0)),
        episodes_tried=attrs.get(keys.ATTR_EPISODES_TRIED),
    )
    return DemoDataset(path=path, info=info, data=data, meta=meta, episode_ends=ends.astype(np.int64), attrs=attrs)
