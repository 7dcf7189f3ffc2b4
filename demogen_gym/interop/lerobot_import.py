"""Importing a LeRobot v3 dataset with a point cloud into this package's layout (a generation source).

:func:`import_lerobot` reads a LeRobot v3 directory (``meta/info.json``, the data parquet
files) whose frames have ``observation.state`` (the ``agent_pos``), ``action`` (absolute
EE-pose targets) and a point cloud, either ``observation.environment_state`` ``(N * C,)``
(the default of :func:`~demogen_gym.interop.export.export_lerobot`; ``(N, C)`` read from the
feature's names, :func:`~demogen_gym.interop.export.lerobot_flat_cloud_shape`, else from
``meta/demogen.json``'s ``point_cloud_shape``) or ``observation.point_cloud`` ``(N, C)`` (its
option), and writes a dataset that
:func:`~demogen_gym.generation.dataset_io.sources_from_dataset` reads. The generator also
needs each episode's initial object poses and first-frame point labels: the
``demogen.initial_object_poses`` (``(K * 7,)``) and ``demogen.first_frame_labels`` features (or frame 0 of
``demogen.point_labels``). What LeRobot's layout has no place for (env kwargs, camera,
layouts, seeds, workspaces) is read from ``meta/demogen.json`` when it is there; LeRobot's
editing tools (``delete_episodes``, ``split_dataset``, ...) do not copy that file, so after
them the env id comes from ``robot_type``, the object names from the pose feature's names,
the cloud's shape from its feature's names, the layouts from the vector widths, and the camera
is unknown (identity, 0 x 0).

Example:
    >>> import_lerobot("exports/pick_cube_lerobot", "data/source/pick_cube_from_lerobot.zarr")  # doctest: +SKIP
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode
from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, MissingKeyError
from demogen_gym.geometry.pose import POSE_DIM
from demogen_gym.interop.export import (
    LEROBOT_DEMOGEN_META,
    LEROBOT_ENV_STATE,
    LEROBOT_FIRST_FRAME_LABELS,
    LEROBOT_INITIAL_OBJECT_POSES,
    LEROBOT_POINT_CLOUD,
    LEROBOT_POINT_LABELS,
    LEROBOT_STATE,
    LEROBOT_TARGET_OBJECT_POSES,
    lerobot_flat_cloud_shape,
)

__all__ = ["read_lerobot_frames", "import_lerobot", "main"]


def _columns(table: Any, name: str, shape: tuple[int, ...], dtype: Any) -> NDArray[Any]:
    """A fixed-size-list column as a ``(T, *shape)`` array (scalar columns: ``(T,)``)."""
    import pyarrow as pa

    col = table[name].combine_chunks()
    while pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        col = col.flatten()
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype).reshape(len(table), *shape)


def read_lerobot_frames(root: str | Path) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """``info.json`` and every frame of a LeRobot v3 dataset, ordered by their ``index``.

    Returns:
        ``(info, columns)``: each feature's frames as ``(T, *shape)`` arrays (scalar
        features ``(T,)``; string features are skipped).

    Raises:
        DatasetError: if ``root`` is not a LeRobot v3 dataset.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    info_file = root / "meta" / "info.json"
    if not info_file.is_file():
        raise DatasetError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    try:
        info = json.loads(info_file.read_text())
    except json.JSONDecodeError as err:
        raise MalformedDatasetError(f"{info_file}: not JSON ({err})") from None
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DatasetError(f"{root}: LeRobot codebase_version {version!r}; only v3.x datasets are read")
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise MissingKeyError(f"{root}: no data/*/*.parquet files")
    table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    table = table.sort_by("index") if "index" in table.column_names else table
    columns = {}
    for name, feature in info.get("features", {}).items():
        if name not in table.column_names or feature.get("dtype") in ("string", "language", "image", "video"):
            continue
        shape = tuple(int(v) for v in feature.get("shape", [1]))
        dtype = np.bool_ if feature["dtype"] == "bool" else np.dtype(feature["dtype"])
        columns[name] = _columns(table, name, () if shape == (1,) else shape, dtype)
    return info, columns


def _point_clouds(info: dict[str, Any], cols: dict[str, NDArray[Any]], demogen: dict[str, Any], root: Path) -> Any:
    if LEROBOT_POINT_CLOUD in cols:
        cloud = cols[LEROBOT_POINT_CLOUD]
        if cloud.ndim != 3 or cloud.shape[2] not in (3, 6):
            raise MalformedDatasetError(
                f"{root}: {LEROBOT_POINT_CLOUD!r} must be (N, 3|6) per frame, got {cloud.shape[1:]}"
            )
        return cloud.astype(np.float32)
    if LEROBOT_ENV_STATE in cols:
        flat = cols[LEROBOT_ENV_STATE]
        # The names decide (LeRobot's editing tools keep them and drop meta/demogen.json); the
        # side file's shape serves where the names were lost, and the two must not disagree.
        shape = lerobot_flat_cloud_shape(info["features"][LEROBOT_ENV_STATE].get("names"))
        stored = demogen.get("point_cloud_shape")
        stored = tuple(int(v) for v in stored) if isinstance(stored, list) and len(stored) == 2 else None
        if shape is not None and stored is not None and shape != stored:
            raise MalformedDatasetError(
                f"{root}: {LEROBOT_ENV_STATE!r}'s names give a {shape} cloud, meta/{LEROBOT_DEMOGEN_META}'s "
                f"point_cloud_shape {list(stored)}"
            )
        shape = shape or stored
        if not shape or shape[0] * shape[1] != flat.shape[1] or shape[1] not in (3, 6):
            raise MalformedDatasetError(
                f"{root}: {LEROBOT_ENV_STATE!r} ({flat.shape[1]} values a frame) is not a point cloud of this "
                "package's export (names point_<i>.<x|y|z[|r|g|b]>, point-major)"
            )
        return flat.reshape(len(flat), *shape).astype(np.float32)
    raise MissingKeyError(
        f"{root}: no point cloud feature ({LEROBOT_POINT_CLOUD!r} or {LEROBOT_ENV_STATE!r}); a generation "
        "source needs one"
    )


def _layout(demogen: dict[str, Any], attr: str, dim: int, root: Path, what: str) -> Layout:
    if attr in demogen:
        layout = Layout.from_dict(demogen[attr])
    elif dim == SINGLE_ARM.dim:
        layout = SINGLE_ARM
    else:
        raise MalformedDatasetError(
            f"{root}: {what} has {dim} entries and meta/{LEROBOT_DEMOGEN_META} (its layout) is missing"
        )
    if layout.dim != dim:
        raise MalformedDatasetError(f"{root}: {what} has {dim} entries, its layout {layout.dim}")
    return layout


def import_lerobot(root: str | Path, out: str | Path, env_id: str | None = None, overwrite: bool = False) -> Path:
    """Convert a LeRobot v3 dataset with a point cloud into a generation source.

    Args:
        root: the LeRobot dataset directory.
        out: the ``.zarr`` to write.
        env_id: the env id to store (default: ``meta/demogen.json``'s, else ``robot_type``).
        overwrite: replace an existing ``out``.

    Returns:
        ``out``.

    Raises:
        DatasetError: if a feature the generator needs is missing or malformed.
    """
    root, out = Path(root), Path(out)
    info, cols = read_lerobot_frames(root)
    meta_file = root / "meta" / LEROBOT_DEMOGEN_META
    demogen = json.loads(meta_file.read_text()) if meta_file.is_file() else {}
    for name in (LEROBOT_STATE, "action", "episode_index"):
        if name not in cols:
            raise MissingKeyError(f"{root}: missing feature {name!r}")
    cloud = _point_clouds(info, cols, demogen, root)
    t = len(cloud)
    if LEROBOT_INITIAL_OBJECT_POSES not in cols:
        raise MissingKeyError(
            f"{root}: missing feature {LEROBOT_INITIAL_OBJECT_POSES!r} ((K, 7) object poses at reset), which the "
            "generator needs"
        )
    poses = cols[LEROBOT_INITIAL_OBJECT_POSES].astype(np.float64)
    if poses.ndim != 2 or poses.shape[1] % POSE_DIM:
        raise MalformedDatasetError(f"{root}: {LEROBOT_INITIAL_OBJECT_POSES!r} must be (K * 7,), got {poses.shape[1:]}")
    poses = poses.reshape(len(poses), -1, POSE_DIM)
    if LEROBOT_FIRST_FRAME_LABELS in cols:
        first_labels = cols[LEROBOT_FIRST_FRAME_LABELS]
    elif LEROBOT_POINT_LABELS in cols:
        first_labels = None  # frame 0 of each episode's per-frame labels
    else:
        raise MissingKeyError(
            f"{root}: missing feature {LEROBOT_FIRST_FRAME_LABELS!r} (or {LEROBOT_POINT_LABELS!r}): the generator "
            "needs each episode's first-frame point labels"
        )
    entry_names = info["features"][LEROBOT_INITIAL_OBJECT_POSES].get("names") or []
    names = demogen.get(keys.ATTR_OBJECT_NAMES) or [str(v).rsplit(".", 1)[0] for v in entry_names[::POSE_DIM]]
    if len(names) != poses.shape[1]:
        names = [f"object_{k}" for k in range(1, poses.shape[1] + 1)]
    env_id = env_id or demogen.get(keys.ATTR_ENV_ID) or info.get("robot_type")
    if not env_id:
        raise MissingKeyError(f"{root}: no env id (no meta/{LEROBOT_DEMOGEN_META}, no robot_type): pass env_id")
    state, action = cols[LEROBOT_STATE].astype(np.float32), cols["action"].astype(np.float32)
    episode = cols["episode_index"].astype(np.int64)
    # Episodes in frame order; each must be one contiguous run of frames.
    change = np.flatnonzero(np.diff(episode)) + 1
    starts = np.concatenate([[0], change]).astype(np.int64)
    ends = np.concatenate([change, [t]]).astype(np.int64)
    if len(set(episode[starts].tolist())) != len(starts):
        raise MalformedDatasetError(f"{root}: an episode's frames are not contiguous in index order")
    seeds = demogen.get("episode_seeds")
    if not isinstance(seeds, list) or len(seeds) != len(starts):
        seeds = [-1] * len(starts)
    resolution = demogen.get(keys.ATTR_CAMERA_RESOLUTION) or [0, 0]
    dinfo = DatasetInfo(
        env_id=str(env_id),
        env_kwargs=dict(demogen.get(keys.ATTR_ENV_KWARGS) or {}),
        object_names=tuple(str(v) for v in names),
        camera_intrinsics=np.asarray(demogen.get("camera_intrinsics", np.eye(3)), float),
        camera_extrinsics=np.asarray(demogen.get("camera_extrinsics", np.eye(4)), float),
        camera_resolution=(int(resolution[0]), int(resolution[1])),
        action_layout=_layout(demogen, keys.ATTR_ACTION_LAYOUT, action.shape[1], root, "action"),
        agent_pos_layout=_layout(demogen, keys.ATTR_AGENT_POS_LAYOUT, state.shape[1], root, LEROBOT_STATE),
    )
    attrs = dict(demogen.get("attrs") or {})
    attrs[keys.ATTR_IMPORTED_FROM] = {"source": str(root.resolve()), "format": f"LeRobot {info['codebase_version']}"}
    episodes = []
    for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
        labels = cols.get(LEROBOT_POINT_LABELS)
        extras = {}
        if LEROBOT_TARGET_OBJECT_POSES in cols:
            target = cols[LEROBOT_TARGET_OBJECT_POSES][s].astype(np.float64).reshape(-1, POSE_DIM)
            extras[keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]] = target
        episodes.append(
            Episode(
                point_cloud=cloud[s:e],
                agent_pos=state[s:e],
                action=action[s:e],
                initial_object_poses=poses[s],
                first_frame_labels=(labels[s] if first_labels is None else first_labels[s]).astype(np.int32),
                seed=int(seeds[i]),
                point_labels=None if labels is None else labels[s:e].astype(np.int32),
                extras=extras,
            )
        )
    writer = DemoWriter.create(out, dinfo, overwrite=overwrite, attrs=attrs)
    writer.append_many(episodes)
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m demogen_gym.interop.lerobot_import --lerobot DIR --out X.zarr``."""
    import argparse
    import sys

    from demogen_gym.exceptions import DemoGenError

    parser = argparse.ArgumentParser(description="Import a LeRobot v3 dataset with a point cloud as a source.")
    parser.add_argument("--lerobot", required=True, help="the LeRobot v3 dataset directory")
    parser.add_argument("--out", required=True, help="the .zarr to write")
    parser.add_argument("--env-id", default=None, help="the env id (default: the export's, else robot_type)")
    parser.add_argument("--overwrite", action="store_true")
    a = parser.parse_args(argv)
    try:
        path = import_lerobot(a.lerobot, a.out, a.env_id, a.overwrite)
    except DemoGenError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"lerobot {a.lerobot} -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
