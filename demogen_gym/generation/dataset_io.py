"""Between datasets on disk and the generation core's records (no simulator needed)."""

from __future__ import annotations

import numpy as np

from demogen_gym import keys
from demogen_gym.dataset import DemoDataset, Episode
from demogen_gym.exceptions import MissingKeyError
from demogen_gym.generation.source import GeneratedDemo, GenerationError, SourceDemo
from demogen_gym.generation.visibility import PinholeCamera
from demogen_gym.workspace import Workspace

__all__ = ["source_from_dataset", "sources_from_dataset", "episode_from_generated", "workspace_from_dataset"]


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
    """A generated demo as an :class:`~demogen_gym.dataset.Episode` for writing.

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
