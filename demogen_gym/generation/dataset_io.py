"""Between datasets on disk and the generation core's records (no simulator needed)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoDataset, DemoWriter, Episode, load_dataset
from demogen_gym.exceptions import DatasetError, MissingKeyError
from demogen_gym.generation.source import GeneratedDemo, GenerationError, SourceDemo
from demogen_gym.generation.visibility import PinholeCamera
from demogen_gym.geometry.workspace import Workspace

__all__ = [
    "source_from_dataset",
    "sources_from_dataset",
    "episode_from_generated",
    "workspace_from_dataset",
    "generated_info",
    "generated_attrs",
    "save_demos",
]


def source_from_dataset(ds: DemoDataset, i: int) -> SourceDemo:
    """Episode ``i`` of a source dataset as a :class:`SourceDemo`.

    Raises:
        GenerationError: if the dataset has no first-frame labels for it.
    """
    if keys.META_FIRST_FRAME_LABELS not in ds.meta:
        raise GenerationError(
            f"{ds.path}: source has no first-frame point labels ({keys.META_FIRST_FRAME_LABELS!r}); "
            "record it with point_labels=True (scripts/collect.py does)"
        )
    ep = ds.episode(i)
    labels = ep.first_frame_labels
    width, height = (int(v) for v in ds.info.camera_resolution)
    camera = None
    if width > 0 and height > 0 and ds.info.camera_intrinsics is not None and ds.info.camera_extrinsics is not None:
        try:
            camera = PinholeCamera(
                np.asarray(ds.info.camera_intrinsics, float),
                np.asarray(ds.info.camera_extrinsics, float),
                width,
                height,
            )
        except GenerationError:  # plain synthesis needs no camera; camera-aware says it has none
            camera = None
    if not np.any(labels > 0):
        raise GenerationError(f"{ds.path}: episode {i} has first-frame labels but no point is labelled as an object")
    try:
        return SourceDemo(
            actions=ep.action.astype(np.float64),
            agent_pos=ep.agent_pos.astype(np.float64),
            point_clouds=ep.point_cloud,
            first_frame_labels=labels,
            object_poses=ep.initial_object_poses,
            object_names=ds.info.object_names,
            index=i,
            camera=camera,
            action_layout=ds.info.action_layout,
            agent_pos_layout=ds.info.agent_pos_layout,
        )
    except GenerationError as err:
        raise GenerationError(f"{ds.path}: episode {i}: {err}") from None


def sources_from_dataset(ds: DemoDataset) -> list[SourceDemo]:
    """Every episode of a source dataset.

    Raises:
        GenerationError: if the dataset is empty.
    """
    if ds.num_episodes == 0:
        raise GenerationError(f"{ds.path}: the source dataset has no episodes")
    return [source_from_dataset(ds, i) for i in range(ds.num_episodes)]


def workspace_from_dataset(ds: DemoDataset, which: str = "generation") -> Workspace:
    """The task workspace stored with a dataset by the collector.

    Raises:
        MissingKeyError: if the dataset does not carry it.
    """
    spaces = ds.attrs.get(keys.ATTR_WORKSPACES)
    if not spaces or which not in spaces:
        raise MissingKeyError(
            f"{ds.path}: missing root attribute {keys.ATTR_WORKSPACES!r}[{which!r}] "
            "(collect it with scripts/collect.py)"
        )
    return Workspace.from_list(spaces[which])


def episode_from_generated(demo: GeneratedDemo, first_frame_labels: np.ndarray, seed: int = -1) -> Episode:
    """A generated demo as an :class:`~demogen_gym.data.dataset.Episode` for writing.

    An ADR demo's disturbances go to ``meta/disturbances`` as ``(n, 10)`` rows per episode,
    ``[episode, frame, object, pose]`` with ``seed`` as the episode (generate.py's index).
    """
    extras = {}
    if demo.disturbances is not None:
        rows = np.asarray(demo.disturbances, np.float64)
        extras[keys.META_DISTURBANCES.split("/", 1)[1]] = np.concatenate([np.full((len(rows), 1), seed), rows], 1)
    return Episode(
        point_cloud=demo.point_clouds,
        agent_pos=demo.agent_pos,
        action=demo.actions,
        initial_object_poses=demo.target_poses,
        first_frame_labels=first_frame_labels,
        seed=seed,
        extras={
            keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]: demo.target_poses,
            keys.META_SOURCE_INDEX.split("/", 1)[1]: np.int64(demo.source_index),
            **extras,
        },
        step_extras={} if demo.stages is None else {keys.DATA_OBJECT_STAGES.split("/", 1)[1]: demo.stages},
    )


def generated_info(ds: DemoDataset) -> DatasetInfo:
    """The :class:`~demogen_gym.data.dataset.DatasetInfo` of demos generated from ``ds``: its env, objects, camera."""
    return DatasetInfo(
        env_id=ds.info.env_id,
        env_kwargs=dict(ds.info.env_kwargs),
        object_names=ds.info.object_names,
        camera_intrinsics=ds.info.camera_intrinsics,
        camera_extrinsics=ds.info.camera_extrinsics,
        camera_resolution=ds.info.camera_resolution,
        action_layout=ds.info.action_layout,
        agent_pos_layout=ds.info.agent_pos_layout,
    )


def generated_attrs(ds: DemoDataset, workspace: Workspace, obstacle_boxes: Sequence[Any] = ()) -> dict[str, Any]:
    """The attributes of demos generated from ``ds`` whose targets were drawn from ``workspace``.

    The source's workspaces and parse distance, the generation range (what validation holds the
    targets to when it resets the simulator to them) and the obstacle shapes a replay needs.
    """
    attrs = {name: ds.attrs[name] for name in (keys.ATTR_WORKSPACES, keys.ATTR_PARSE_DISTANCE) if name in ds.attrs}
    attrs[keys.ATTR_WORKSPACES] = {**ds.attrs.get(keys.ATTR_WORKSPACES, {}), "generation": workspace.to_list()}
    if obstacle_boxes:  # validation replays with them in the sim
        attrs[keys.ATTR_OBSTACLES] = [s.to_dict() for s in obstacle_boxes]
    return attrs


def save_demos(
    demos: Iterable[GeneratedDemo],
    out: str | Path,
    like: DemoDataset | str | Path,
    *,
    workspace: Workspace | None = None,
    obstacle_boxes: Sequence[Any] = (),
    attrs: Mapping[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Write generated demos as ``scripts/generate.py`` writes them.

    The same info, attributes and episodes (demo ``i`` with seed ``i``, its source's first-frame
    labels, its target poses and source index), through the same writer (staged commits,
    checksums, the lock): what ``generate()`` returned for a run's targets is then the dataset
    that run writes, but for the run's identity (``attrs`` may add one).

    Args:
        demos: the demos, in order (e.g. what :func:`~.pipeline.generate` returned).
        out: the ``.zarr`` to write.
        like: the source dataset the demos were generated from (or its path).
        workspace: the range the targets were drawn from (default: the source's generation range).
        obstacle_boxes: the obstacle shapes the demos were planned around.
        attrs: more dataset attributes.
        overwrite: replace an existing ``out``.

    Returns:
        ``out``.

    Raises:
        DatasetError: ``out`` exists (without ``overwrite``), or a demo names a source episode
            ``like`` does not have.
    """
    ds = like if isinstance(like, DemoDataset) else load_dataset(like)
    workspace = workspace if workspace is not None else workspace_from_dataset(ds, "generation")
    labels = {i: ds.episode(i).first_frame_labels for i in range(ds.num_episodes)}
    episodes = []
    for i, demo in enumerate(demos):
        if demo.source_index not in labels:
            raise DatasetError(
                f"{ds.path}: demo {i} was generated from source episode {demo.source_index}, "
                f"which the dataset does not have ({ds.num_episodes} episodes)"
            )
        episodes.append(episode_from_generated(demo, labels[demo.source_index], seed=i))
    all_attrs = {**generated_attrs(ds, workspace, obstacle_boxes), **dict(attrs or {})}
    with DemoWriter.create(out, generated_info(ds), overwrite=overwrite, attrs=all_attrs) as writer:
        writer.append_many(episodes)
    return Path(out)
