"""Typed records of the generation core: a source demo, its segments, a generated demo."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.exceptions import GenerationError
from demogen_gym.generation.visibility import PinholeCamera
from demogen_gym.geometry.pose import POSE_DIM

__all__ = ["SourceDemo", "Segment", "GeneratedDemo", "GenerationError"]


@dataclass(frozen=True)
class SourceDemo:
    """One source demonstration as the generation core sees it.

    Attributes:
        actions: ``(T, Da)`` absolute actions of ``action_layout`` (8-D: EE pose + gripper).
        agent_pos: ``(T, Dp)`` proprio of ``agent_pos_layout`` (8-D: EE pose + gripper opening).
        point_clouds: ``(T, N, 3|6)`` observation clouds (world frame).
        first_frame_labels: ``(N,)`` object labels of the first cloud (k for object k-1).
        object_poses: ``(K, 7)`` object poses at reset.
        object_names: the K object names.
        index: position of this source in its dataset.
        camera: the camera that recorded the clouds (camera-aware synthesis needs it).
        action_layout: the parts of each action (which generation moves, which it copies).
        agent_pos_layout: the parts of each ``agent_pos``.
    """

    actions: NDArray[np.float64]
    agent_pos: NDArray[np.float64]
    point_clouds: NDArray[np.float32]
    first_frame_labels: NDArray[np.int32]
    object_poses: NDArray[np.float64]
    object_names: tuple[str, ...]
    index: int = 0
    camera: PinholeCamera | None = None
    action_layout: Layout = SINGLE_ARM
    agent_pos_layout: Layout = SINGLE_ARM

    def __post_init__(self) -> None:
        t = len(self.actions)
        da, dp = self.action_layout.dim, self.agent_pos_layout.dim
        if np.shape(self.actions) != (t, da) or t < 2:
            raise GenerationError(
                f"source actions must be (T >= 2, {da}), got {np.shape(self.actions)} "
                f"(action layout {self.action_layout.name!r})"
            )
        if np.shape(self.agent_pos) != (t, dp):
            raise GenerationError(
                f"source agent_pos must be (T={t}, {dp}), got {np.shape(self.agent_pos)} "
                f"(agent_pos layout {self.agent_pos_layout.name!r})"
            )
        if np.ndim(self.point_clouds) != 3 or len(self.point_clouds) != t:
            raise GenerationError(f"source point clouds must be (T={t}, N, D), got {np.shape(self.point_clouds)}")
        if np.shape(self.first_frame_labels) != (np.shape(self.point_clouds)[1],):
            raise GenerationError(
                f"first-frame labels must be (N={np.shape(self.point_clouds)[1]},), "
                f"got {np.shape(self.first_frame_labels)}"
            )
        if np.shape(self.object_poses) != (len(self.object_names), POSE_DIM):
            raise GenerationError(
                f"object poses must be (K={len(self.object_names)}, 7), got {np.shape(self.object_poses)}"
            )
        missing = [n for k, n in enumerate(self.object_names, 1) if not np.any(self.first_frame_labels == k)]
        if missing:
            raise GenerationError(f"first-frame labels mark no point of object(s) {missing}: cannot segment them")

    @property
    def length(self) -> int:
        """Number of steps."""
        return len(self.actions)


@dataclass(frozen=True)
class Segment:
    """A contiguous run of source frames ``[start, end)``.

    Attributes:
        kind: ``"motion"`` (free space, re-planned) or ``"skill"`` (in contact with an
            object, transformed with it).
        start: first frame.
        end: one past the last frame.
        obj: index of the object of a skill segment (None for motion).
    """

    kind: Literal["motion", "skill"]
    start: int
    end: int
    obj: int | None = None

    def __post_init__(self) -> None:
        if self.end <= self.start:
            raise ValueError(f"segment [{self.start}, {self.end}) is empty")
        if (self.kind == "skill") != (self.obj is not None):
            raise ValueError("a skill segment needs an object and a motion segment has none")

    @property
    def length(self) -> int:
        """Number of frames."""
        return self.end - self.start


@dataclass(frozen=True)
class GeneratedDemo:
    """A generated demonstration and how it was made.

    Attributes:
        actions: ``(T', Da)`` absolute actions (the source's layout).
        agent_pos: ``(T', Dp)`` synthesised proprio.
        point_clouds: ``(T', N, D)`` synthesised clouds.
        target_poses: ``(K, 7)`` the object configuration it was made for.
        source_index: which source demo it was adapted from.
        segments: the output frame ranges of each segment (same kinds/objects as the parse).
        stages: ``(T', K)`` per frame and object: 0 to-do, 1 doing, 2 done.
        source_frame: ``(T',)`` the source frame each frame was made from.
        disturbances: ADR demos (:mod:`~.adr`): ``(D, 9)`` rows ``[frame, object index, x, y,
            z, qw, qx, qy, qz]``, the object's new pose from that frame on; None otherwise.
    """

    actions: NDArray[np.float32]
    agent_pos: NDArray[np.float32]
    point_clouds: NDArray[np.float32]
    target_poses: NDArray[np.float64]
    source_index: int
    segments: tuple[Segment, ...] = field(default=())
    stages: NDArray[np.int8] | None = None
    source_frame: NDArray[np.int64] | None = None
    disturbances: NDArray[np.float64] | None = None

    def owned(self) -> GeneratedDemo:
        """This demo with arrays of its own.

        A demo of :func:`~.pipeline.generate_batch` may be a view into the block of demos it was
        made with (:data:`~.pipeline.BATCH_TARGETS` of them): keeping one such demo keeps the
        whole block alive. :func:`~.pipeline.generate` returns owned demos.
        """
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray) and value.base is not None:
                value = value.copy()
            out[f.name] = value
        return replace(self, **out)

    @property
    def length(self) -> int:
        """Number of steps."""
        return len(self.actions)
