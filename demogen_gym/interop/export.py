"""Exporting a dataset to other libraries' formats: LeRobot v3, Minari, robomimic, DP3.

Each writer reads a dataset of this package (:func:`~demogen_gym.data.dataset.load_dataset`) and
writes the same arrays, unchanged, in the other layout:

* **LeRobot v3** (written directly with pyarrow: lerobot pins an older torch): a directory
  with ``meta/info.json`` (``codebase_version`` ``"v3.0"``, the features, path templates),
  ``meta/stats.json``, ``meta/tasks.parquet``, ``meta/episodes/chunk-000/file-000.parquet``
  (per-episode lengths, row ranges and statistics) and ``data/chunk-000/file-000.parquet``
  (one row per frame: ``observation.state`` = ``agent_pos``, ``action``, the point cloud as
  ``observation.environment_state`` ``(N * C,)`` (or, as an option, ``observation.point_cloud``
  ``(N, C)``), and LeRobot's index columns).
* **Minari**: a dataset id under ``MINARI_DATASETS_PATH`` (ids that would leave it are
  refused) with the env spec of the task (``gymnasium.spec(env_id)`` and the dataset's kwargs),
  whose made env has exactly the dataset's spaces; dict observations ``{point_cloud,
  agent_pos[, point_labels]}``; per episode the ``seed`` or the reset ``options`` that
  reproduce its start; the object poses in the step infos; author, code permalink and
  requirements (:func:`export_minari`). Minari stores ``T + 1`` observations per episode; the
  dataset has none after the last action, so the last observation is repeated (its
  ``terminations`` entry is True).
* **robomimic** hdf5: ``data/demo_i/{actions, rewards, dones, obs/agent_pos,
  obs/point_cloud}``, ``num_samples`` per demo, ``data.attrs["total"]`` and
  ``data.attrs["env_args"]`` (env name, gym type, ``gym.make`` kwargs) as robomimic reads.
* **DP3** (3D Diffusion Policy's training code as it is): a zarr v2 directory with DP3's key
  names, ``data/state`` (= ``agent_pos``), ``data/action``, ``data/point_cloud`` (and
  ``data/img`` where the dataset has images) and ``meta/episode_ends``, compressed with
  blosc-lz4 only, which DP3's pinned zarr 2.12 / numcodecs 0.11 read (this package's own
  datasets add a Fletcher-32 filter, which numcodecs 0.11 does not know).

Rewards: the stored demos are successful ones, so the last step has reward 1, the others 0.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoDataset, load_dataset
from demogen_gym.exceptions import DatasetError, DemoGenError
from demogen_gym.geometry.pose import POSE_DIM

__all__ = [
    "FORMATS",
    "LEROBOT_VERSION",
    "LEROBOT_STATE",
    "LEROBOT_POINT_CLOUD",
    "LEROBOT_ENV_STATE",
    "LEROBOT_POINT_CLOUD_FEATURES",
    "LEROBOT_CLOUD_CHANNELS",
    "LEROBOT_DEFAULT_POINT_CLOUD_FEATURE",
    "lerobot_flat_cloud_names",
    "lerobot_flat_cloud_shape",
    "LEROBOT_REWARD",
    "LEROBOT_DONE",
    "LEROBOT_SUCCESS",
    "LEROBOT_INITIAL_OBJECT_POSES",
    "LEROBOT_TARGET_OBJECT_POSES",
    "LEROBOT_FIRST_FRAME_LABELS",
    "LEROBOT_POINT_LABELS",
    "LEROBOT_DEMOGEN_META",
    "control_frequency",
    "lerobot_aggregate_stats",
    "lerobot_feature_stats",
    "task_from_env_id",
    "DP3_KEYS",
    "export_dp3",
    "export_lerobot",
    "export_minari",
    "minari_dataset_path",
    "minari_requirements",
    "code_permalink",
    "MINARI_INITIAL_OBJECT_POSES",
    "MINARI_TARGET_OBJECT_POSES",
    "MINARI_DEFAULT_AUTHOR",
    "export_robomimic",
    "robomimic_split",
    "ROBOMIMIC_VALID_RATIO",
    "export",
    "main",
]

FORMATS = ("lerobot", "minari", "robomimic", "dp3")
LEROBOT_VERSION = "v3.0"
LEROBOT_STATE = "observation.state"
LEROBOT_POINT_CLOUD = "observation.point_cloud"
"""The 2-D point cloud option, ``(N, C)`` per frame (x, y, z, then r, g, b in [0, 1] where present).

lerobot 0.4.4's ``LeRobotDataset`` reads it, but ``dataset_tools.delete_episodes`` stops on it
with pyarrow's ``ArrowInvalid`` (as on any 2-D feature, its own writer's too): see
:func:`export_lerobot`.
"""
LEROBOT_ENV_STATE = "observation.environment_state"
"""The point cloud flattened to ``(N * C,)``, point-major (:func:`lerobot_flat_cloud_names`): the default.

LeRobot's loader and editing tools take it, and ACT and Diffusion Policy take it as their
environment state (``FeatureType.ENV``).
"""
LEROBOT_DEFAULT_POINT_CLOUD_FEATURE = LEROBOT_ENV_STATE
"""The point cloud feature :func:`export_lerobot` and ``scripts/export.py`` write unless told otherwise."""
LEROBOT_POINT_CLOUD_FEATURES = (LEROBOT_ENV_STATE, LEROBOT_POINT_CLOUD)
"""The point cloud features :func:`export_lerobot` can write (the default first)."""
LEROBOT_CLOUD_CHANNELS = ("x", "y", "z", "r", "g", "b")
"""A cloud's channel names, in order: position, then colour where the cloud has it (``C`` 3 or 6)."""
LEROBOT_REWARD = "next.reward"
LEROBOT_DONE = "next.done"
LEROBOT_SUCCESS = "next.success"
LEROBOT_INITIAL_OBJECT_POSES = "demogen.initial_object_poses"
"""``(K * 7,)`` float64 per frame: the episode's object poses at reset, names ``<object>.<x|y|z|qw|qx|qy|qz>``."""
LEROBOT_TARGET_OBJECT_POSES = "demogen.target_object_poses"
"""``(K * 7,)`` float64 per frame, generated demos only: the poses the objects were moved to."""
LEROBOT_FIRST_FRAME_LABELS = "demogen.first_frame_labels"
"""``(N,)`` int32 per frame: the episode's first cloud's point labels (k = object k, 0 = none)."""
LEROBOT_POINT_LABELS = "demogen.point_labels"
"""``(N,)`` int32: the frame's point labels, where the dataset recorded them."""
LEROBOT_DEMOGEN_META = "demogen.json"
"""``meta/demogen.json``: env kwargs, camera, layouts and seeds, which LeRobot's layout has no place for."""
_POSE_NAMES = ("x", "y", "z", "qw", "qx", "qy", "qz")
_REBUILT_ATTRS = frozenset(
    {
        keys.ATTR_FORMAT_VERSION,
        keys.ATTR_ENV_ID,
        keys.ATTR_ENV_KWARGS,
        keys.ATTR_OBJECT_NAMES,
        keys.ATTR_CAMERA_RESOLUTION,
        keys.ATTR_ACTION_LAYOUT,
        keys.ATTR_AGENT_POS_LAYOUT,
        keys.ATTR_COMMITTED_EPISODES,
    }
)
"""Root attributes a dataset's writer sets itself (the others travel in ``meta/demogen.json``)."""
_LEROBOT_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
_LEROBOT_VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
_ROBOMIMIC_GYM_TYPE = 2  # robomimic's EnvType.GYM_TYPE
ROBOMIMIC_VALID_RATIO = 0.1
"""Share of demos in robomimic's ``mask/valid`` (robomimic's ``split_train_val_from_hdf5`` default)."""
DP3_KEYS = {"state": keys.DATA_AGENT_POS, "action": keys.DATA_ACTION, "point_cloud": keys.DATA_POINT_CLOUD}
"""DP3's ``data/<key>`` names (what its dataset classes pass to ``copy_from_path``) and this package's keys."""
DP3_IMAGE = "img"
"""DP3's image key: ``(T, H, W, C)`` per-step images."""
_IMAGE_KEYS = ("img", "image", "rgb")
"""Per-step arrays of a dataset that hold images (the first present, if ``(T, H, W, C)``, becomes ``data/img``)."""
_DP3_CHUNK_BYTES = 2_000_000  # DP3's own target chunk size (get_optimal_chunks)


def _dataset(dataset: str | Path | DemoDataset) -> DemoDataset:
    ds = dataset if isinstance(dataset, DemoDataset) else load_dataset(dataset)
    if ds.num_episodes == 0:
        raise DatasetError(f"{ds.path}: the dataset has no episodes to export")
    return ds


def _rewards(length: int) -> NDArray[np.float32]:
    r = np.zeros(length, np.float32)
    r[-1] = 1.0
    return r


def _require_new(out: Path, kind: str) -> None:
    """Exports never write over anything: ``out`` must not exist yet."""
    if out.exists():
        raise DatasetError(f"{out}: already exists (choose a new {kind})")


STAGING = ".partial-"
"""An export is written at ``.<name>.partial-<pid>`` beside its destination and renamed into place when complete."""


def _staging_path(final: Path) -> Path:
    """Where ``final`` is written before it is published; stale stagings of dead processes are removed."""
    import shutil

    for stale in final.parent.glob(f".{final.name}{STAGING}*"):
        pid = stale.name.rsplit(STAGING, 1)[-1]
        if pid.isdigit() and not _pid_alive(int(pid)):  # a killed export's leftovers: never a reader's input
            shutil.rmtree(stale) if stale.is_dir() else stale.unlink()
    tmp = final.parent / f".{final.name}{STAGING}{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
    return tmp


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _publish(tmp: Path, final: Path, overwrite: bool = False) -> Path:
    """Move a complete staging into place (one rename: a reader sees all of it or nothing).

    With ``overwrite`` an existing export there is moved aside first and removed once the new
    one is in place (between the two renames, for an instant, there is none).
    """
    if final.exists() and not overwrite:  # made meanwhile by someone else: theirs stays
        raise DatasetError(f"{final}: appeared while this export was written; the export is left at {tmp}")
    old = None
    if final.exists():
        old = final.parent / f".{final.name}.replaced-{os.getpid()}"
        _discard(old)
        os.rename(final, old)
    os.rename(tmp, final)
    if old is not None:
        _discard(old)
    return final


def _discard(tmp: Path) -> None:
    import shutil

    if tmp.is_dir():
        shutil.rmtree(tmp, ignore_errors=True)
    elif tmp.exists():
        tmp.unlink()


def _atomic(kind: str):  # noqa: ANN202  (a decorator factory)
    """Make ``export_x(dataset, out, ...)`` write ``out`` whole or not at all (``overwrite=True``: replace it).

    The export is written at a staging path beside ``out`` (:data:`STAGING`) and renamed into place
    when it is complete; an error or a Ctrl-C removes the staging, and a kill leaves it hidden under
    its staging name (removed by the next export to the same place). No reader ever takes a half
    export for a whole one, and a rerun never finds ``out`` half made.
    """

    def wrap(write):  # noqa: ANN001, ANN202
        @functools.wraps(write)
        def export_atomically(
            dataset: Any, out: str | Path, *args: Any, overwrite: bool = False, **kwargs: Any
        ) -> Path:
            final = Path(out)
            if not overwrite:
                _require_new(final, kind)
            final.parent.mkdir(parents=True, exist_ok=True)
            tmp = _staging_path(final)
            try:
                write(dataset, tmp, *args, **kwargs)
            except BaseException:
                _discard(tmp)
                raise
            return _publish(tmp, final, overwrite)

        return export_atomically

    return wrap


_LEROBOT_QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
"""LeRobot's ``DEFAULT_QUANTILES`` (``lerobot/datasets/compute_stats.py``): stats ``q01 q10 q50 q90 q99``."""
_LEROBOT_QUANTILE_BINS = 5000  # RunningQuantileStats' num_quantile_bins


def _quantile_from_histogram(hist: NDArray[np.float64], edges: NDArray[np.float64], target: float) -> float:
    """LeRobot's ``RunningQuantileStats._compute_single_quantile``."""
    cumsum = np.cumsum(hist)
    idx = int(np.searchsorted(cumsum, target))
    if idx == 0:
        return float(edges[0])
    if idx >= len(cumsum):
        return float(edges[-1])
    before = cumsum[idx - 1]
    in_bin = cumsum[idx] - before
    if in_bin == 0:
        return float(edges[idx])
    return float(edges[idx] + (target - before) / in_bin * (edges[idx + 1] - edges[idx]))


def lerobot_feature_stats(values: NDArray[Any]) -> dict[str, NDArray[Any]]:
    """One episode's stats of one non-image feature, as LeRobot's writer computes them.

    LeRobot's ``compute_episode_stats`` → ``get_feature_stats(axis=0, keepdims=ndim == 1)``:
    the rows are flattened to ``(-1, last dim)`` and fed once to ``RunningQuantileStats``
    (5000-bin histograms between the min and max, quantiles interpolated within a bin);
    ``count`` is the number of frames. Fewer than two frames: min, max, mean, std of the
    frames and every quantile equal to the mean. A ``(T,)`` feature gives ``(1,)`` stats,
    ``(T, D)`` gives ``(D,)``, ``(T, N, C)`` gives ``(C,)`` (per channel over every point).

    Args:
        values: ``(T, ...)`` the feature's frames of one episode.

    Returns:
        ``min max mean std count q01 q10 q50 q90 q99``.
    """
    x = np.asarray(values)
    keys_q = [f"q{int(q * 100):02d}" for q in _LEROBOT_QUANTILES]
    rows = x.reshape(-1, 1) if x.ndim == 1 else x
    if rows.shape[0] < 2:
        stats = {
            "min": np.min(rows, axis=0),
            "max": np.max(rows, axis=0),
            "mean": np.mean(rows, axis=0),
            "std": np.std(rows, axis=0),
            "count": np.array([rows.shape[0]]),
        }
        stats.update({k: stats["mean"].copy() for k in keys_q})
    else:
        batch = rows.reshape(-1, rows.shape[-1])
        batch = batch.astype(np.result_type(batch.dtype, np.float32), copy=False)
        mean = np.mean(batch, axis=0)
        mean_sq = np.mean(batch**2, axis=0)
        lo, hi = np.min(batch, axis=0), np.max(batch, axis=0)
        # RunningQuantileStats' first (and only) batch: histograms over lo - 1e-10 .. hi + 1e-10.
        stats = {
            "min": lo.copy(),
            "max": hi.copy(),
            "mean": mean.copy(),
            "std": np.sqrt(np.maximum(0, mean_sq - mean**2)),
            "count": np.array([x.shape[0]]),
        }
        edges = [np.linspace(lo[i] - 1e-10, hi[i] + 1e-10, _LEROBOT_QUANTILE_BINS + 1) for i in range(batch.shape[1])]
        hists = [np.histogram(batch[:, i], bins=edges[i])[0].astype(np.float64) for i in range(batch.shape[1])]
        for key, q in zip(keys_q, _LEROBOT_QUANTILES, strict=True):
            target = q * len(batch)
            stats[key] = np.array([_quantile_from_histogram(h, e, target) for h, e in zip(hists, edges, strict=True)])
    if x.ndim == 1:  # keepdims: (1,) stats
        stats = {k: v if k == "count" else np.asarray(v).reshape(1) for k, v in stats.items()}
    return stats


def lerobot_aggregate_stats(a: dict[str, NDArray[Any]], b: dict[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
    """LeRobot's ``aggregate_feature_stats([a, b])`` (v0.4.4 to v0.6.1): the dataset's stats so far and one episode's.

    Min and max of both, the count-weighted mean, the pooled variance, and each quantile
    the count-weighted mean of the two (the writer folds ``stats.json`` one episode at a time).
    """
    means = np.stack([a["mean"], b["mean"]])
    variances = np.stack([a["std"] ** 2, b["std"] ** 2])
    counts = np.stack([a["count"], b["count"]])
    total = counts.sum(axis=0)
    while counts.ndim < means.ndim:
        counts = np.expand_dims(counts, axis=-1)
    mean = (means * counts).sum(axis=0) / total
    variance = ((variances + (means - mean) ** 2) * counts).sum(axis=0) / total
    out = {
        "min": np.min(np.stack([a["min"], b["min"]]), axis=0),
        "max": np.max(np.stack([a["max"], b["max"]]), axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": total,
    }
    for key in a:
        if key.startswith("q") and key[1:].isdigit() and key in b:
            out[key] = (np.stack([a[key], b[key]]) * counts).sum(axis=0) / total
    return out


def task_from_env_id(env_id: str) -> str:
    """The default LeRobot task text of an env id: ``"DemoGen/PickCube-v0"`` → ``"Pick cube."``.

    Example:
        >>> task_from_env_id("DemoGen/RobosuiteNutAssembly-v0")
        'Robosuite nut assembly.'
    """
    name = env_id.rsplit("/", 1)[-1]
    name = re.sub(r"-v\d+$", "", name)
    words = re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+", name) or [name]
    sentence = " ".join(w if w.isupper() and len(w) > 1 else w.lower() for w in words)
    return sentence[:1].upper() + sentence[1:] + "."


@functools.lru_cache(maxsize=32)
def _control_frequency(env_id: str, env_kwargs_json: str) -> float:
    import gymnasium as gym

    import demogen_gym  # noqa: F401  (registers the DemoGen ids)

    try:
        env = gym.make(env_id, **json.loads(env_kwargs_json))
    except Exception as err:  # noqa: BLE001  (any failure to build the env: a driver, a missing backend)
        raise DatasetError(
            f"cannot read the control frequency of {env_id!r}: its env does not build here "
            f"({type(err).__name__}: {err}); give the frame rate (--fps)"
        ) from None
    try:
        fps = env.unwrapped.metadata.get("render_fps")
    finally:
        env.close()
    if not fps or fps <= 0:
        raise DatasetError(f"{env_id!r} declares no control frequency (metadata['render_fps']); give --fps")
    return float(fps)


def control_frequency(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> float:
    """The env's control steps per second: ``env.unwrapped.metadata["render_fps"]`` of ``gym.make``.

    Every DemoGen env declares its control frequency there (MetaWorld tasks 80 Hz: a 2.5 ms
    timestep, 5 frames a step; robosuite ones their ``control_freq``; the real robot 10 Hz).

    Raises:
        DatasetError: if the env does not build here (give the frame rate explicitly).
    """
    return _control_frequency(env_id, json.dumps(dict(env_kwargs or {}), sort_keys=True))


def _tasks_table(tasks: Sequence[str]) -> Any:
    """``meta/tasks.parquet`` as LeRobot writes it: a ``task_index`` column, the task text as the index.

    LeRobot writes ``pandas.DataFrame({"task_index": ...}, index=pandas.Index(tasks, name="task"))``.

    Written with pyarrow and the pandas metadata ``DataFrame.to_parquet`` stores, so that
    ``pandas.read_parquet`` (LeRobot's ``load_tasks``) gives back the task text as the index.
    """
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = pa.table(
        {"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(list(tasks), pa.string())}
    )
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _episode_constant(per_episode: NDArray[Any], lengths: NDArray[np.int64]) -> NDArray[Any]:
    """Per-episode values repeated on each of the episode's frames."""
    return np.repeat(np.asarray(per_episode), lengths, axis=0)


def lerobot_flat_cloud_names(num_points: int, num_channels: int) -> list[str]:
    """The ``names`` of the flat point cloud feature (:data:`LEROBOT_ENV_STATE`), point-major.

    Entry ``k`` of the ``(N * C,)`` vector is channel ``k % C`` of point ``k // C``:
    ``names[i * C + j] == f"point_{i}.{LEROBOT_CLOUD_CHANNELS[j]}"``, so a C-order
    ``reshape(N, C)`` gives back the cloud (:func:`lerobot_flat_cloud_shape` reads ``N`` and ``C``
    back from the names).

    Args:
        num_points: ``N``.
        num_channels: ``C``, 3 (x, y, z) or 6 (and r, g, b).

    Returns:
        ``N * C`` names, ``point_0.x, point_0.y, ..., point_<N-1>.<last channel>``.

    Raises:
        ValueError: if ``num_channels`` is not 3 or 6.
    """
    if num_channels not in (3, 6):
        raise ValueError(f"a point cloud has 3 or 6 channels, got {num_channels}")
    channels = LEROBOT_CLOUD_CHANNELS[:num_channels]
    return [f"point_{i}.{ch}" for i in range(num_points) for ch in channels]


def lerobot_flat_cloud_shape(names: Sequence[Any] | None) -> tuple[int, int] | None:
    """``(N, C)`` of a flat point cloud feature whose ``names`` are :func:`lerobot_flat_cloud_names`'.

    The names alone decide the shape, since LeRobot's editing tools keep ``info.json``'s
    features but drop ``meta/demogen.json``; names in any other order or form give None rather
    than a guess, as a wrong ``(N, C)`` would reshape every cloud into garbage silently.

    Args:
        names: the feature's ``names`` in ``info.json`` (None or an empty list: unknown).

    Returns:
        ``(N, C)``, or None if the names are not exactly those of some ``N`` and ``C``.
    """
    if not names or not all(isinstance(v, str) for v in names):
        return None
    channels = 0
    while channels < len(names) and names[channels].startswith("point_0."):
        channels += 1
    if channels not in (3, 6) or len(names) % channels:
        return None
    shape = (len(names) // channels, channels)
    return shape if list(names) == lerobot_flat_cloud_names(*shape) else None


@_atomic("directory")
def export_lerobot(
    dataset: str | Path | DemoDataset,
    out: str | Path,
    fps: float | None = None,
    task: str | None = None,
    point_cloud_feature: str = LEROBOT_DEFAULT_POINT_CLOUD_FEATURE,
) -> Path:
    """Write a LeRobot v3 dataset directory.

    The frames carry ``observation.state`` (= ``agent_pos``), ``action``, the point cloud
    (``point_cloud_feature``, see below), ``next.reward`` / ``next.done`` /
    ``next.success`` (the stored demos are successful: 1 / True on each episode's last
    frame), the episode's initial (and, for generated demos, target) object poses
    flattened to ``(K * 7,)`` on every frame, its first-frame point labels ``(N,)``, the per-frame point
    labels where recorded, and LeRobot's index columns. ``meta/tasks.parquet`` has the task
    text as its index; ``stats.json`` and the per-episode stats are LeRobot's writer's
    (:func:`lerobot_feature_stats`, quantiles included); ``meta/demogen.json`` keeps what
    the LeRobot layout has no place for (env kwargs, camera, layouts, seeds) for
    :func:`~demogen_gym.interop.lerobot_import.import_lerobot`.

    The point cloud, by default, is :data:`LEROBOT_ENV_STATE` ``observation.environment_state``,
    the ``(N, C)`` cloud flattened point-major to ``(N * C,)``: the layout that LeRobot's
    loader (``LeRobotDataset``) and editing tools (``dataset_tools.delete_episodes``) take
    (lerobot 0.4.4 runs on it in the tests), that its five normalisation modes take (reproduced
    from its source in the tests), and the environment state ACT and Diffusion Policy read.
    Entry ``i * C + j`` is channel ``j`` of point ``i``, and the feature's ``names`` in
    ``meta/info.json`` say so: ``point_0.x, point_0.y, point_0.z[, point_0.r, point_0.g,
    point_0.b], point_1.x, ...`` (:func:`lerobot_flat_cloud_names`). A policy recovers the cloud
    with a C-order reshape, ``x.reshape(*batch, N, C)``: ``C`` is the number of names that
    start with ``point_0.`` (3, or 6 with colour) and ``N`` is ``shape[0] // C``
    (:func:`lerobot_flat_cloud_shape`). ``meta/demogen.json`` also stores ``point_cloud_shape:
    [N, C]``, but LeRobot's editing tools drop that file and keep the names. The feature's stats
    are per flat entry (``(N * C,)``), not per channel.

    :data:`LEROBOT_POINT_CLOUD` ``observation.point_cloud`` ``(N, C)`` (per-channel stats) is
    the option. ``LeRobotDataset`` reads it, but lerobot 0.4.4's ``dataset_tools.delete_episodes``
    stops on it with pyarrow's ``ArrowInvalid`` ("tried to convert to float32"): it rewrites the
    data files through pandas and ``datasets.Dataset.from_dict`` with the feature's ``Array2D``
    type, which cannot convert the per-point arrays pandas holds a 2-D cell as. That is LeRobot's
    limitation, not this file's: a 2-D feature its own writer made (datasets' ``Array2D``
    extension type) stops ``delete_episodes`` too, earlier, in pandas (``AttributeError`` when it
    filters the rows); and ``split_dataset``, ``add_features`` and ``remove_feature`` rewrite
    the data files through the same ``_write_parquet``.

    Args:
        dataset: the dataset (or its path).
        out: the directory to create (must not exist).
        fps: frames per second stored in ``info.json`` (timestamps are ``frame_index / fps``);
            by default the env's control frequency (:func:`control_frequency`).
        task: the task text of every frame; by default :func:`task_from_env_id`.
        point_cloud_feature: :data:`LEROBOT_ENV_STATE` (the default: ``(N * C,)``, which
            LeRobot's editing tools take) or :data:`LEROBOT_POINT_CLOUD` (``(N, C)``, which
            lerobot 0.4.4's ``delete_episodes`` stops on with ``ArrowInvalid``).

    Returns:
        ``out``.

    Raises:
        DatasetError: if ``out`` exists, the dataset is empty, or ``fps`` is not given and
            the env's control frequency cannot be read.
        ValueError: for an unknown ``point_cloud_feature`` or a non-positive ``fps``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if point_cloud_feature not in LEROBOT_POINT_CLOUD_FEATURES:
        raise ValueError(
            f"point_cloud_feature must be one of {LEROBOT_POINT_CLOUD_FEATURES}, got {point_cloud_feature!r}"
        )
    ds = _dataset(dataset)
    out = Path(out)
    _require_new(out, "directory")
    if fps is None:
        fps = control_frequency(ds.info.env_id, ds.info.env_kwargs)
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    fps = int(fps) if float(fps).is_integer() else float(fps)
    task = task or task_from_env_id(ds.info.env_id)
    cloud = ds.data[keys.DATA_POINT_CLOUD].astype(np.float32)
    t, n, c = cloud.shape
    ends = np.asarray(ds.episode_ends, np.int64)
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    lengths = ends - starts
    episode = np.repeat(np.arange(ds.num_episodes), lengths)
    frame = np.arange(t) - starts[episode]
    last = frame == (lengths[episode] - 1)
    channels = list(LEROBOT_CLOUD_CHANNELS[:c])
    poses_names = [f"{name}.{entry}" for name in ds.info.object_names for entry in _POSE_NAMES]

    # name -> (frames (T, ...), LeRobot feature description)
    columns: dict[str, tuple[NDArray[Any], dict[str, Any]]] = {
        LEROBOT_STATE: (
            ds.data[keys.DATA_AGENT_POS].astype(np.float32),
            {
                "dtype": "float32",
                "shape": [ds.info.agent_pos_layout.dim],
                "names": ds.info.agent_pos_layout.entry_names(),
            },
        ),
        "action": (
            ds.data[keys.DATA_ACTION].astype(np.float32),
            {"dtype": "float32", "shape": [ds.info.action_layout.dim], "names": ds.info.action_layout.entry_names()},
        ),
    }
    if point_cloud_feature == LEROBOT_POINT_CLOUD:
        columns[LEROBOT_POINT_CLOUD] = (cloud, {"dtype": "float32", "shape": [n, c], "names": ["points", channels]})
    else:
        # C order: entry i * C + j is channel j of point i, as the names say.
        columns[LEROBOT_ENV_STATE] = (
            cloud.reshape(t, n * c),
            {"dtype": "float32", "shape": [n * c], "names": lerobot_flat_cloud_names(n, c)},
        )
    columns[LEROBOT_REWARD] = (last.astype(np.float32), {"dtype": "float32", "shape": [1], "names": None})
    columns[LEROBOT_DONE] = (last.copy(), {"dtype": "bool", "shape": [1], "names": None})
    columns[LEROBOT_SUCCESS] = (last.copy(), {"dtype": "bool", "shape": [1], "names": None})
    k = len(ds.info.object_names)
    per_episode = {
        LEROBOT_INITIAL_OBJECT_POSES: ds.meta.get(keys.META_INITIAL_OBJECT_POSES),
        LEROBOT_TARGET_OBJECT_POSES: ds.meta.get(keys.META_TARGET_OBJECT_POSES),
    }
    for name, poses in per_episode.items():
        if poses is not None and np.shape(poses)[1:] == (k, POSE_DIM):
            columns[name] = (
                _episode_constant(np.asarray(poses, np.float64).reshape(-1, k * POSE_DIM), lengths),
                {"dtype": "float64", "shape": [k * POSE_DIM], "names": poses_names},
            )
    first_labels = np.asarray(ds.meta[keys.META_FIRST_FRAME_LABELS], np.int32)
    columns[LEROBOT_FIRST_FRAME_LABELS] = (
        _episode_constant(first_labels, lengths),
        {"dtype": "int32", "shape": [n], "names": None},
    )
    point_labels = ds.data.get(f"{keys.DATA_GROUP}/{keys.POINT_LABELS}")
    if point_labels is not None:
        columns[LEROBOT_POINT_LABELS] = (
            np.asarray(point_labels, np.int32),
            {"dtype": "int32", "shape": [n], "names": None},
        )
    index_columns = {
        "timestamp": ((frame / fps).astype(np.float32), "float32"),
        "frame_index": (frame.astype(np.int64), "int64"),
        "episode_index": (episode.astype(np.int64), "int64"),
        "index": (np.arange(t, dtype=np.int64), "int64"),
        "task_index": (np.zeros(t, np.int64), "int64"),
    }
    for name, (values, dtype) in index_columns.items():
        columns[name] = (values, {"dtype": dtype, "shape": [1], "names": None})

    def arrow(values: NDArray[Any]) -> pa.Array:
        flat = pa.array(values.reshape(-1))
        for size in reversed(values.shape[1:]):
            flat = pa.FixedSizeListArray.from_arrays(flat, size)
        return flat

    table = pa.table({name: arrow(values) for name, (values, _) in columns.items()})
    data_file = out / _LEROBOT_DATA.format(chunk_index=0, file_index=0)
    data_file.parent.mkdir(parents=True)
    pq.write_table(table, data_file)

    episode_stats = [
        {name: lerobot_feature_stats(values[s:e]) for name, (values, _) in columns.items()}
        for s, e in zip(starts, ends, strict=True)
    ]
    stats = episode_stats[0]
    for ep in episode_stats[1:]:
        stats = {name: lerobot_aggregate_stats(stats[name], ep[name]) for name in stats}
    meta = out / "meta"
    (meta / "episodes" / "chunk-000").mkdir(parents=True)
    (meta / "stats.json").write_text(json.dumps(_jsonable(stats), indent=4))
    pq.write_table(_tasks_table([task]), meta / "tasks.parquet")

    rows: dict[str, list[Any]] = {
        "episode_index": list(range(ds.num_episodes)),
        "tasks": [[task]] * ds.num_episodes,
        "length": lengths.astype(int).tolist(),
        "data/chunk_index": [0] * ds.num_episodes,
        "data/file_index": [0] * ds.num_episodes,
        "dataset_from_index": starts.astype(int).tolist(),
        "dataset_to_index": ends.astype(int).tolist(),
        "meta/episodes/chunk_index": [0] * ds.num_episodes,
        "meta/episodes/file_index": [0] * ds.num_episodes,
    }
    for name in columns:
        for stat in episode_stats[0][name]:
            rows[f"stats/{name}/{stat}"] = [_jsonable(ep[name][stat]) for ep in episode_stats]
    pq.write_table(pa.table(rows), meta / "episodes" / "chunk-000" / "file-000.parquet")

    info = {
        "codebase_version": LEROBOT_VERSION,
        "robot_type": ds.info.env_id,
        "total_episodes": ds.num_episodes,
        "total_frames": t,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": fps,
        "splits": {"train": f"0:{ds.num_episodes}"},
        "data_path": _LEROBOT_DATA,
        "video_path": _LEROBOT_VIDEO,
        "features": {name: feature for name, (_, feature) in columns.items()},
    }
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    demogen = {
        "format": "demogen-gym LeRobot export",
        keys.ATTR_ENV_ID: ds.info.env_id,
        keys.ATTR_ENV_KWARGS: dict(ds.info.env_kwargs),
        keys.ATTR_OBJECT_NAMES: list(ds.info.object_names),
        "camera_intrinsics": np.asarray(ds.info.camera_intrinsics, float).tolist(),
        "camera_extrinsics": np.asarray(ds.info.camera_extrinsics, float).tolist(),
        keys.ATTR_CAMERA_RESOLUTION: list(ds.info.camera_resolution),
        keys.ATTR_ACTION_LAYOUT: ds.info.action_layout.to_dict(),
        keys.ATTR_AGENT_POS_LAYOUT: ds.info.agent_pos_layout.to_dict(),
        "point_cloud_feature": point_cloud_feature,
        "point_cloud_shape": [n, c],
        "episode_seeds": np.asarray(ds.meta[keys.META_EPISODE_SEEDS]).astype(int).tolist(),
        "exported_from": str(ds.path),
        "attrs": {name: value for name, value in ds.attrs.items() if name not in _REBUILT_ATTRS},
    }
    (meta / LEROBOT_DEMOGEN_META).write_text(json.dumps(demogen, indent=1))
    return out


def _jsonable(value: Any) -> Any:
    """Numpy arrays (and dicts of them) as JSON lists, LeRobot's ``serialize_dict``."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return value


MINARI_INITIAL_OBJECT_POSES = "initial_object_poses"
"""Minari step-info key: ``{object: (T + 1, 7)}``, the episode's object poses at reset (on every step)."""
MINARI_TARGET_OBJECT_POSES = "target_object_poses"
"""Minari step-info key, generated demos only: ``{object: (T + 1, 7)}``, the poses the objects were moved to."""
MINARI_DEFAULT_AUTHOR = "demogen-gym"
"""The ``author`` of a Minari export when none is given (the tool that wrote it)."""
_MINARI_POSE_ATOL = 1e-6
"""Object poses (m, quaternion units) within this of the stored ones count as the same start."""
_MINARI_AGENT_ATOL = 1e-5
"""``agent_pos`` entries within this of the stored first one count as the same robot start."""
_MINARI_KEY_PACKAGES = ("demogen-gym", "gymnasium", "numpy")
"""The distributions every Minari export names in ``requirements`` (plus the env's backend's)."""


def minari_dataset_path(dataset_id: str) -> Path:
    """The directory of Minari dataset ``dataset_id``, refusing an id that would leave ``MINARI_DATASETS_PATH``.

    The id must be Minari's ``(namespace/)name-vN`` (``minari.dataset.minari_dataset.parse_dataset_id``,
    with the version), with no empty, ``.`` or ``..`` part, and its directory must lie inside
    Minari's datasets root (``MINARI_DATASETS_PATH``, default ``~/.minari/datasets``).

    Raises:
        DatasetError: one line, if the id is malformed or points outside the root.
    """
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.storage.datasets_root_dir import get_dataset_path

    form = "expected (namespace/)name-vN, e.g. demogen/pick_cube/source-v0"
    parts = dataset_id.split("/")
    if any(part in ("", ".", "..") for part in parts):
        raise DatasetError(f"Minari dataset id {dataset_id!r} has an empty, '.' or '..' part: {form}")
    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # TypeError: no version (parse_dataset_id's int(None))
        raise DatasetError(f"Minari dataset id {dataset_id!r} is malformed: {form}") from None
    root = Path(get_dataset_path()).resolve()
    path = (root / dataset_id).resolve()
    if not path.is_relative_to(root) or path == root:
        raise DatasetError(f"Minari dataset id {dataset_id!r} leads outside MINARI_DATASETS_PATH ({root})")
    return path


def _minari_spec(ds: DemoDataset) -> tuple[Any, dict[str, Any]]:
    """The env spec stored with a Minari export and the kwargs it changed from the dataset's.

    The task's registered spec with the dataset's ``gym.make`` kwargs; for the ids made by
    :func:`~demogen_gym.envs.factory.make_env`, ``num_points``, ``rgb`` and ``point_labels`` are
    set to what the dataset's clouds have, so that the env made from the spec observes exactly
    the dataset's keys and shapes. None for an id of someone else's registry.
    """
    import gymnasium as gym

    from demogen_gym.envs.factory import make_env

    try:
        spec = gym.spec(ds.info.env_id)
    except gym.error.Error:
        return None, {}
    kwargs = {**spec.kwargs, **ds.info.env_kwargs}
    changed: dict[str, Any] = {}
    if spec.entry_point == f"{make_env.__module__}:{make_env.__name__}":
        n, c = ds.data[keys.DATA_POINT_CLOUD].shape[1:]
        defaults = inspect.signature(make_env).parameters
        wanted = {
            "num_points": int(n),
            "rgb": c == 6,
            "point_labels": f"{keys.DATA_GROUP}/{keys.POINT_LABELS}" in ds.data,
        }
        for name, value in wanted.items():
            if kwargs.get(name, defaults[name].default) != value:
                changed[name] = value
        kwargs.update(changed)
    return dataclasses.replace(spec, kwargs=kwargs), changed


def _minari_spaces(ds: DemoDataset) -> tuple[Any, Any]:
    """Spaces for a dataset whose env cannot be made here: its keys and shapes, bounds from its layouts."""
    from gymnasium import spaces

    n, c = ds.data[keys.DATA_POINT_CLOUD].shape[1:]
    low, high = ds.info.agent_pos_layout.bounds()
    obs = {
        keys.POINT_CLOUD: spaces.Box(-np.inf, np.inf, (n, c), np.float32),
        keys.AGENT_POS: spaces.Box(low, high, dtype=np.float32),
    }
    if f"{keys.DATA_GROUP}/{keys.POINT_LABELS}" in ds.data:
        obs[keys.POINT_LABELS] = spaces.Box(0, len(ds.info.object_names), (n,), np.int32)
    # Actions: quaternion and gripper entries in [-1, 1]; positions and joints unbounded
    # (their limits are the task env's, which is not made here).
    layout = ds.info.action_layout
    high = np.full(layout.dim, np.inf, np.float32)
    high[layout.quaternion_columns] = high[layout.columns(("gripper",))] = 1.0
    return spaces.Dict(obs), spaces.Box(-high, high, dtype=np.float32)


def _same_layout(space: Any, ds: DemoDataset) -> bool:
    """Whether an env's observation space has exactly the dataset's keys, shapes and (cast) dtypes."""
    from gymnasium import spaces

    if not isinstance(space, spaces.Dict):
        return False
    arrays = {
        keys.POINT_CLOUD: ds.data[keys.DATA_POINT_CLOUD],
        keys.AGENT_POS: ds.data[keys.DATA_AGENT_POS],
        keys.POINT_LABELS: ds.data.get(f"{keys.DATA_GROUP}/{keys.POINT_LABELS}"),
    }
    present = {k: v for k, v in arrays.items() if v is not None}
    return set(space.spaces) == set(present) and all(space[k].shape == v.shape[1:] for k, v in present.items())


def _pose_options(names: Sequence[str], poses: NDArray[np.float64]) -> dict[str, Any]:
    """The reset options that put every object at ``poses`` (``(K, 7)``), held only to being physical."""
    return {
        keys.OPT_OBJECT_POSES: {name: np.asarray(p, np.float64).tolist() for name, p in zip(names, poses, strict=True)},
        keys.OPT_CHECK_RANGE: False,
    }


def _starts_at(env: Any, names: Sequence[str], ep: Any, seed: int | None, options: dict[str, Any] | None) -> bool:
    """Whether ``env.reset(seed=seed, options=options)`` puts the objects and the robot where ``ep`` starts.

    The task env itself is reset (without rendering): the starts are its object poses and
    ``agent_pos``, which the point cloud wrappers do not change.
    """
    try:
        obs, info = env.unwrapped.reset(seed=seed, options=options)
    except (DemoGenError, ValueError):  # poses the env refuses
        return False
    poses = np.stack([np.asarray(info[keys.OBJECT_POSES][n], np.float64) for n in names])
    return bool(
        np.allclose(poses, ep.initial_object_poses, rtol=0, atol=_MINARI_POSE_ATOL)
        and np.allclose(obs[keys.AGENT_POS], ep.agent_pos[0], rtol=0, atol=_MINARI_AGENT_ATOL)
    )


def _episode_start(ds: DemoDataset, ep: Any, env: Any) -> tuple[int | None, dict[str, Any] | None, bool | None]:
    """An episode's Minari ``seed`` and ``options``, and whether the env (where made) reproduced its start.

    A collected episode keeps its reset seed where ``env.reset(seed=...)`` gives its start; a
    generated one (its objects at target poses no seed draws), one whose seed does not
    reproduce it, and one without a seed get no seed and the options that place the objects.
    """
    names = ds.info.object_names
    generated = keys.META_TARGET_OBJECT_POSES.split("/", 1)[1] in ep.extras
    seed = None if generated or ep.seed < 0 else int(ep.seed)
    if seed is not None:
        if env is None:
            return seed, None, None
        if _starts_at(env, names, ep, seed, None):
            return seed, None, True
    options = _pose_options(names, ep.initial_object_poses)
    return None, options, None if env is None else _starts_at(env, names, ep, None, options)


def _minari_infos(ds: DemoDataset, ep: Any) -> dict[str, Any]:
    """Step infos of an episode (``T + 1`` rows): its object poses at reset (and targets), ``is_success``."""
    rows = ep.length + 1
    names = ds.info.object_names

    def per_step(poses: NDArray[Any]) -> dict[str, NDArray[np.float64]]:
        return {n: np.repeat(np.asarray(p, np.float64)[None], rows, 0) for n, p in zip(names, poses, strict=True)}

    success = [False] * (rows - 1) + [True]  # a list: Minari 0.5.4 cannot read back a 1-D array's empty shape
    infos: dict[str, Any] = {MINARI_INITIAL_OBJECT_POSES: per_step(ep.initial_object_poses), keys.IS_SUCCESS: success}
    target = ep.extras.get(keys.META_TARGET_OBJECT_POSES.split("/", 1)[1])
    if target is not None:
        infos[MINARI_TARGET_OBJECT_POSES] = per_step(target)
    return infos


def minari_requirements(env_id: str) -> list[str]:
    """``name==version`` of the installed distributions an export's env needs (Minari's ``requirements``).

    demogen-gym, gymnasium and numpy, then the modules of ``env_id``'s simulator backend
    (:data:`~demogen_gym.envs.registry.BACKENDS`); those not installed are left out.
    """
    import importlib.metadata as md

    from demogen_gym.envs.registry import BACKENDS, ENVS

    entry = ENVS.get(env_id)
    modules = BACKENDS[entry.backend].modules if entry is not None and entry.backend is not None else ()
    dists = md.packages_distributions()
    names = list(_MINARI_KEY_PACKAGES)
    for module in modules:
        for name in dists.get(module, [module]):
            if name not in names:
                names.append(name)
    found = []
    for name in names:
        try:
            found.append(f"{name}=={md.version(name)}")
        except md.PackageNotFoundError:
            pass
    return found


def _git(*args: str) -> str | None:
    """``git args`` in this package's directory (its checkout), or None where that fails."""
    import subprocess

    try:
        out = subprocess.run(
            ["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def code_permalink() -> tuple[str, bool]:
    """This code's permalink and whether its checkout has uncommitted changes.

    The project's URL (``[project.urls]`` of pyproject.toml, as installed) with ``/tree/<commit>``
    where the package runs from a git checkout; without a URL, ``demogen-gym <version>, git
    commit <commit>``; outside a checkout, ``demogen-gym <version>``.
    """
    import importlib.metadata as md

    from demogen_gym import __version__

    urls = {}
    try:
        for entry in md.metadata("demogen-gym").get_all("Project-URL") or []:
            label, _, url = entry.partition(",")
            urls[label.strip().lower()] = url.strip()
    except md.PackageNotFoundError:
        pass
    url = next((urls[k] for k in ("repository", "source", "homepage") if k in urls), None)
    commit = _git("rev-parse", "HEAD")
    dirty = bool(commit) and bool(_git("status", "--porcelain", "--untracked-files=no"))
    if not commit:
        return url or f"demogen-gym {__version__}", False
    if url:
        return f"{url.rstrip('/')}/tree/{commit}", dirty
    return f"demogen-gym {__version__}, git commit {commit}", dirty


def export_minari(
    dataset: str | Path | DemoDataset,
    dataset_id: str,
    author: str | None = None,
    author_email: str | None = None,
    permalink: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Write a Minari dataset ``dataset_id`` under ``MINARI_DATASETS_PATH`` (``~/.minari/datasets``).

    * **Env spec and spaces**: the task's registered spec with the dataset's ``gym.make``
      kwargs (``num_points``, ``rgb`` and ``point_labels`` set to the dataset's clouds). Where
      that env can be made here, the dataset's spaces are the made env's, so
      ``recover_environment()``'s spaces equal the dataset's; where it cannot (its backend is
      missing, the real robot), the spaces are built from the dataset's shapes and layouts and a
      warning says so.
    * **Episode starts**: ``env.reset(seed=m.get("seed"), options=m.get("options"))`` with
      ``m = dataset.storage.get_episode_metadata([i])`` reproduces episode ``i``'s start (object
      poses and ``agent_pos``). A collected episode keeps its reset seed where the made env
      confirms it; a generated one (objects at target poses that no seed draws), or one whose
      seed does not reproduce it, has no seed and ``options = {"object_poses": {name: [x, y, z,
      qw, qx, qy, qz]}, "check_range": False}``. A warning counts episodes the made env could
      not put at their start.
    * **Step infos** (``T + 1`` rows): ``initial_object_poses`` ``{name: (7,)}`` per step (and
      ``target_object_poses`` for generated demos), ``is_success`` (True on the last row). The
      dataset records no object poses after reset, so none are given for later steps.
    * **Metadata**: ``author`` (default :data:`MINARI_DEFAULT_AUTHOR`), ``author_email``,
      ``code_permalink`` (default :func:`code_permalink`), ``requirements``
      (:func:`minari_requirements`), ``algorithm_name`` and a description of the above.

    Args:
        dataset: the dataset (or its path).
        dataset_id: Minari's ``(namespace/)name-vN`` (:func:`minari_dataset_path`).
        author: Minari's ``author``.
        author_email: Minari's ``author_email`` (left out when None).
        permalink: Minari's ``code_permalink``.
        overwrite: replace an earlier dataset of this id (once the new one is complete).

    Returns:
        The dataset's directory.

    Raises:
        DatasetError: if the id is malformed, leads outside the datasets root or is taken, or
            the dataset is empty.
    """
    import warnings

    import gymnasium as gym
    from minari import __version__ as minari_version
    from minari.data_collector.episode_buffer import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage

    import demogen_gym  # noqa: F401  (registers the DemoGen ids, whose specs are stored)

    path = minari_dataset_path(dataset_id)
    ds = _dataset(dataset)
    if path.exists() and not overwrite:
        raise DatasetError(f"{path}: Minari dataset {dataset_id!r} already exists (choose another id or version)")
    # Written beside its place and renamed into it when complete (as the other exports: _atomic).
    final = path
    final.parent.mkdir(parents=True, exist_ok=True)
    path = _staging_path(final)
    try:
        spec, changed = _minari_spec(ds)
        env = None
        if spec is not None:
            try:
                env = gym.make(spec)
            except Exception as err:  # noqa: BLE001  (any failure to make it here: the export goes on without it)
                warnings.warn(
                    f"{spec.id} cannot be made here ({type(err).__name__}: {err}); the Minari spaces are built "
                    "from the dataset and episode seeds are not checked",
                    stacklevel=2,
                )
        if env is not None and not _same_layout(env.observation_space, ds):
            warnings.warn(
                f"{spec.id} made from the stored spec observes {env.observation_space}, not the dataset's "
                "keys and shapes; the Minari spaces are built from the dataset",
                stacklevel=2,
            )
            env.close()
            env = None
        try:
            if env is not None:
                obs_space, action_space = env.observation_space, env.action_space
                env.unwrapped.render_observations = False  # the starts are checked on poses, not on clouds
            else:
                obs_space, action_space = _minari_spaces(ds)
            buffers, unreproduced = [], []
            for i in range(ds.num_episodes):
                ep = ds.episode(i)
                seed, options, reproduced = _episode_start(ds, ep, env)
                if reproduced is False:
                    unreproduced.append(i)
                observations = {
                    keys.POINT_CLOUD: ep.point_cloud,
                    keys.AGENT_POS: ep.agent_pos,
                    keys.POINT_LABELS: ep.point_labels,
                }
                buffers.append(
                    EpisodeBuffer(
                        id=i,
                        seed=seed,
                        options=options,
                        observations={
                            k: np.concatenate([v, v[-1:]]).astype(obs_space[k].dtype)
                            for k, v in observations.items()
                            if k in obs_space.spaces
                        },
                        actions=ep.action.astype(action_space.dtype),
                        rewards=_rewards(ep.length).tolist(),
                        terminations=[False] * (ep.length - 1) + [True],
                        truncations=[False] * ep.length,
                        infos=_minari_infos(ds, ep),
                    )
                )
        finally:
            if env is not None:
                env.close()
        if unreproduced:
            warnings.warn(
                f"{len(unreproduced)} of {ds.num_episodes} episodes (first: {unreproduced[:5]}) do not start where "
                f"{spec.id} puts them with their seed or object-pose options",
                stacklevel=2,
            )
        (path / "data").mkdir(parents=True)
        storage = MinariStorage.new(
            path / "data", observation_space=obs_space, action_space=action_space, env_spec=spec, data_format="hdf5"
        )
        storage.update_episodes(buffers)
        default_link, dirty = code_permalink()
        description = (
            f"Exported by demogen-gym from {ds.path}. An episode's start: env = dataset.recover_environment(); "
            "m = next(iter(dataset.storage.get_episode_metadata([i]))); "
            "env.reset(seed=m.get('seed'), options=m.get('options')). Step infos: initial_object_poses "
            "(and target_object_poses for generated demos) per object, is_success; no object poses after reset."
        )
        if changed:
            description += f" gym.make kwargs set to the dataset's clouds: {changed}."
        if dirty and permalink is None:
            description += " The code had uncommitted changes at export."
        metadata: dict[str, Any] = {
            "dataset_id": dataset_id,
            "algorithm_name": "DemoGen" if keys.ATTR_GENERATION in ds.attrs else "source demonstrations",
            "author": {author or MINARI_DEFAULT_AUTHOR},
            "code_permalink": permalink or default_link,
            "requirements": minari_requirements(ds.info.env_id),
            "description": description,
            "minari_version": minari_version,
        }
        if author_email:
            metadata["author_email"] = {author_email}
        storage.update_metadata(metadata)
    except BaseException:
        _discard(path)
        raise
    return _publish(path, final, overwrite)


def robomimic_split(n: int, valid_ratio: float = ROBOMIMIC_VALID_RATIO) -> tuple[list[int], list[int]]:
    """Train and validation demos: the last ``int(valid_ratio * n)`` (at least 1 when ``n >= 2``) validate.

    robomimic's ``split_train_val_from_hdf5`` takes ``int(val_ratio * n)`` demos at random;
    here the split is deterministic (the last ones), so that the same dataset always splits
    the same way.
    """
    if not 0.0 <= valid_ratio < 1.0:
        raise ValueError(f"valid_ratio must be in [0, 1), got {valid_ratio}")
    n_valid = int(valid_ratio * n)
    if valid_ratio > 0 and n >= 2:
        n_valid = max(1, n_valid)
    return list(range(n - n_valid)), list(range(n - n_valid, n))


@_atomic("file")
def export_robomimic(
    dataset: str | Path | DemoDataset, out: str | Path, valid_ratio: float = ROBOMIMIC_VALID_RATIO
) -> Path:
    """Write a robomimic hdf5 file that robomimic's ``SequenceDataset`` and BC ``train.py`` read.

    Per demo ``data/demo_i``: ``actions``, ``rewards`` (1 on the last step), ``dones`` (1 on
    the last step), ``obs/{agent_pos, point_cloud[, point_labels]}``, ``next_obs/`` with the
    same keys (the observation after each step; the last step's is its own, as the dataset
    has none after the last action) and ``num_samples``. ``data.attrs``: ``total`` and
    ``env_args`` (``{"env_name", "type": 2 (robomimic's EnvType.GYM_TYPE), "env_kwargs"}``,
    what robomimic's ``get_env_metadata_from_dataset`` returns). ``mask/train`` and
    ``mask/valid`` (disjoint, :func:`robomimic_split`) as robomimic's filter keys.

    Args:
        dataset: the dataset (or its path).
        out: the file to create (must not exist).
        valid_ratio: share of demos in ``mask/valid``.

    Returns:
        ``out``.

    Raises:
        DatasetError: if ``out`` exists or the dataset is empty.
    """
    import h5py

    ds = _dataset(dataset)
    train, valid = robomimic_split(ds.num_episodes, valid_ratio)
    out = Path(out)
    _require_new(out, "file")
    out.parent.mkdir(parents=True, exist_ok=True)
    env_args = {"env_name": ds.info.env_id, "type": _ROBOMIMIC_GYM_TYPE, "env_kwargs": dict(ds.info.env_kwargs)}
    with h5py.File(out, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = ds.num_steps
        data.attrs["env_args"] = json.dumps(env_args)
        for i in range(ds.num_episodes):
            ep = ds.episode(i)
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = ep.length
            g.create_dataset("actions", data=ep.action.astype(np.float32))
            g.create_dataset("rewards", data=_rewards(ep.length))
            dones = np.zeros(ep.length, np.int64)
            dones[-1] = 1
            g.create_dataset("dones", data=dones)
            obs = {
                keys.AGENT_POS: (ep.agent_pos.astype(np.float32), {}),
                keys.POINT_CLOUD: (ep.point_cloud.astype(np.float32), {"compression": "gzip"}),
            }
            if ep.point_labels is not None:
                obs[keys.POINT_LABELS] = (ep.point_labels.astype(np.int16), {})
            for name, (values, options) in obs.items():
                g.create_dataset(f"obs/{name}", data=values, **options)
                following = np.concatenate([values[1:], values[-1:]])
                g.create_dataset(f"next_obs/{name}", data=following, **options)
        masks = f.create_group("mask")
        for name, demos in (("train", train), ("valid", valid)):
            masks.create_dataset(name, data=np.array([f"demo_{i}" for i in demos], dtype="S"))
    return out


def _dp3_compressor() -> Any:
    """DP3's default compressor (``ReplayBuffer.resolve_compressor("default")``): blosc-lz4, no filters."""
    import numcodecs

    return numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)


def _images(ds: DemoDataset) -> NDArray[Any] | None:
    """The dataset's per-step images ``(T, H, W, C)``, or None."""
    for name in _IMAGE_KEYS:
        arr = ds.data.get(f"{keys.DATA_GROUP}/{name}")
        if arr is not None and np.ndim(arr) == 4:
            return np.asarray(arr)
    return None


@_atomic("directory")
def export_dp3(dataset: str | Path | DemoDataset, out: str | Path) -> Path:
    """Write a zarr that DP3's training code reads as it is.

    DP3's dataset classes call ``ReplayBuffer.copy_from_path(path, keys=["state", "action",
    "point_cloud"])``, which opens the zarr with ``zarr.open``, reads every ``meta/`` array
    and the named ``data/`` arrays, and checks that each has ``meta/episode_ends[-1]`` rows.
    The export has exactly those (:data:`DP3_KEYS`), plus ``data/img`` where the dataset has
    images; the arrays are the dataset's, unchanged (point colours stay in [0, 1]). Zarr
    format 2, blosc-lz4 compression, no filters: DP3 pins zarr 2.12 and numcodecs 0.11.

    Args:
        dataset: the dataset (or its path).
        out: the ``.zarr`` directory to create (must not exist).

    Returns:
        ``out``.

    Raises:
        DatasetError: if ``out`` exists or the dataset is empty.
    """
    import zarr

    ds = _dataset(dataset)
    out = Path(out)
    _require_new(out, "directory")
    arrays = {name: np.asarray(ds.data[key]) for name, key in DP3_KEYS.items()}
    images = _images(ds)
    if images is not None:
        arrays[DP3_IMAGE] = images
    root = zarr.open_group(str(out), mode="w-", zarr_format=2)
    root.attrs.update({keys.ATTR_ENV_ID: ds.info.env_id, "exported_from": str(ds.path)})
    data = root.create_group(keys.DATA_GROUP)
    for name, arr in arrays.items():
        # Chunked along time only, about DP3's 2 MB per chunk.
        rows = max(1, min(len(arr), _DP3_CHUNK_BYTES // max(1, arr[:1].nbytes)))
        data.create_array(name, data=arr, chunks=(rows, *arr.shape[1:]), compressors=_dp3_compressor(), filters=None)
    ends = np.asarray(ds.episode_ends, np.int64)
    meta = root.create_group(keys.META_GROUP)  # only arrays: DP3 reads every member of meta/
    meta.create_array("episode_ends", data=ends, chunks=ends.shape, compressors=None, filters=None)
    return out


def export(
    dataset: str | Path,
    fmt: str,
    out: str,
    fps: float | None = None,
    task: str | None = None,
    point_cloud_feature: str = LEROBOT_DEFAULT_POINT_CLOUD_FEATURE,
    author: str | None = None,
    author_email: str | None = None,
    permalink: str | None = None,
    overwrite: bool = False,
) -> Path:
    """Export ``dataset`` to ``fmt`` (one of :data:`FORMATS`); ``out`` is a directory, a dataset id or a file.

    Every format is written whole or not at all; ``overwrite`` replaces an earlier export there.

    ``fps``, ``task`` and ``point_cloud_feature`` are LeRobot's (:func:`export_lerobot`);
    ``author``, ``author_email`` and ``permalink`` are Minari's (:func:`export_minari`).
    """
    if fmt == "lerobot":
        return export_lerobot(dataset, out, fps, task, point_cloud_feature, overwrite=overwrite)
    if fmt == "minari":
        return export_minari(dataset, out, author, author_email, permalink, overwrite=overwrite)
    if fmt == "robomimic":
        return export_robomimic(dataset, out, overwrite=overwrite)
    if fmt == "dp3":
        return export_dp3(dataset, out, overwrite=overwrite)
    raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")


def main(argv: list[str] | None = None) -> int:
    """Command line of ``scripts/export.py``."""
    import argparse
    import sys

    from demogen_gym.exceptions import DemoGenError

    parser = argparse.ArgumentParser(
        description="Export a demogen-gym dataset to LeRobot v3, Minari, robomimic or DP3's zarr."
    )
    parser.add_argument("--dataset", required=True, help="a .zarr of this package")
    parser.add_argument("--format", required=True, choices=FORMATS)
    parser.add_argument(
        "--out",
        required=True,
        help="lerobot: a new directory; minari: a dataset id (e.g. demogen/pick_cube/source-v0); "
        "robomimic: a new .hdf5; dp3: a new .zarr directory",
    )
    parser.add_argument(
        "--fps", type=float, default=None, help="lerobot: frames per second (default: the env's control frequency)"
    )
    parser.add_argument(
        "--task", default=None, help="lerobot: the task text of every frame (default: a sentence from the env id)"
    )
    parser.add_argument(
        "--point-cloud-feature",
        choices=LEROBOT_POINT_CLOUD_FEATURES,
        default=LEROBOT_DEFAULT_POINT_CLOUD_FEATURE,
        help=f"lerobot: the point cloud's feature: {LEROBOT_ENV_STATE} (default), the (N, C) cloud "
        "flattened point-major to N*C, names point_<i>.<x|y|z|r|g|b> (LeRobot's loader, editing tools "
        f"and normalisers take it; ACT and Diffusion Policy read it as environment state), or "
        f"{LEROBOT_POINT_CLOUD} (N, C), which LeRobotDataset reads but lerobot 0.4.4's delete_episodes "
        "stops on with pyarrow's ArrowInvalid: it rewrites the data files through datasets' Array2D, "
        "which cannot take the per-point arrays pandas holds a 2-D cell as (LeRobot's limitation: "
        "it stops on its own writer's 2-D features too)",
    )
    parser.add_argument(
        "--author", default=None, help=f"minari: the dataset's author (default: {MINARI_DEFAULT_AUTHOR!r})"
    )
    parser.add_argument("--author-email", default=None, help="minari: the author's email (default: none)")
    parser.add_argument(
        "--code-permalink",
        default=None,
        help="minari: link to the code that made the data (default: this checkout's commit, with the "
        "project URL where pyproject.toml has one)",
    )
    if "--overwrite" not in parser._option_string_actions:  # the scripts' entry adds it to every command
        parser.add_argument("--overwrite", action="store_true", help="replace an earlier export at --out")
    a = parser.parse_args(argv)
    if a.fps is not None and not (0 < a.fps < float("inf")):
        parser.error(f"--fps must be a positive number of frames per second, got {a.fps}")
    try:
        path = export(
            a.dataset,
            a.format,
            a.out,
            a.fps,
            a.task,
            a.point_cloud_feature,
            a.author,
            a.author_email,
            a.code_permalink,
            overwrite=a.overwrite,
        )
    except DemoGenError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"{a.format} -> {path}")
    return 0
