"""Observation synthesis: proprio and point clouds of a generated demo, without a simulator.

Proprio follows the EE's change: with source target ``A_t`` and adapted target ``Â_t``,
the observed EE pose ``o_t`` becomes ``Â_t · A_t^-1 · o_t``; the gripper opening is kept.

Point clouds are segment-and-transform, using the first frame's labels only (what a real
robot has). At each source frame every object is

* *to-do* (its skill has not begun): its points move by its configuration change;
* *doing* (from its skill's start until it is released, or its skill ends if it is never
  grasped): its points are merged with the robot's and move with the EE's change;
* *done*: its points stay where they were left — frozen at the EE change of that moment.

Which points are object k at source frame t is decided by the box around its first-frame
points, carried along by the EE's source motion while it is held. Everything else is the
robot, which moves with the EE. The number of points never changes.

The per-source work (point membership per frame) is done once in :func:`analyse_source`;
:func:`synthesize_observations` then costs a few batched matrix products per demo.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from demogen_gym.generation.source import Segment, SourceDemo
from demogen_gym.pose import GRIPPER, invert, matrix_to_pose, pose_to_matrix

__all__ = ["TODO", "DOING", "DONE", "SourceAnalysis", "analyse_source", "synthesize_observations"]

TODO, DOING, DONE = 0, 1, 2
_BOX_MARGIN = 0.01


@dataclass(frozen=True)
class SourceAnalysis:
    """What synthesis needs to know about a source, computed once.

    Attributes:
        stage: ``(T, K)`` stage of each object at each source frame.
        group: ``(T, N)`` per point and frame: k (1..K) for a to-do/done object's point,
            0 for robot and held-object points.
        freeze_frame: ``(K,)`` source frame from which each object is done (T if never).
        ee_source: ``(T, 4, 4)`` source EE targets ``A_t``.
        obs_source: ``(T, 4, 4)`` observed source EE poses ``o_t``.
    """

    stage: NDArray[np.int8]
    group: NDArray[np.int8]
    freeze_frame: NDArray[np.int64]
    ee_source: NDArray[np.float64]
    obs_source: NDArray[np.float64]


def _skill_of(segments: Sequence[Segment], k: int) -> Segment:
    return next(s for s in segments if s.kind == "skill" and s.obj == k)


def analyse_source(source: SourceDemo, segments: Sequence[Segment]) -> SourceAnalysis:
    """Stages, point membership and freeze frames of a parsed source demo."""
    t_len, k_len = source.length, len(source.object_names)
    grip = source.actions[:, GRIPPER] > 0
    A = pose_to_matrix(source.actions[:, :7])
    O = pose_to_matrix(source.agent_pos[:, :7])
    first = source.point_clouds[0][:, :3]
    stage = np.zeros((t_len, k_len), np.int8)
    group = np.zeros((t_len, source.point_clouds.shape[1]), np.int8)
    freeze = np.full(k_len, t_len, np.int64)
    pts = source.point_clouds[:, :, :3].astype(np.float64)
    for k in range(k_len):
        skill = _skill_of(segments, k)
        closes = np.flatnonzero(grip[skill.start : skill.end])
        if len(closes) and not grip[skill.start]:  # the gripper closes on this object
            g = skill.start + int(closes[0])
            opens = np.flatnonzero(~grip[g:])
            freeze[k] = g + int(opens[0]) if len(opens) else t_len
        else:
            g = None
            freeze[k] = skill.end
        t = np.arange(t_len)
        stage[:, k] = np.where(t < skill.start, TODO, np.where(t < freeze[k], DOING, DONE))
        # Where object k is in the source at each frame: still, or carried by the hand.
        carry = np.tile(np.eye(4), (t_len, 1, 1))
        if g is not None:
            held = O[np.clip(np.arange(t_len), g, max(freeze[k] - 1, g))] @ invert(O[g])
            carry[g:] = held[g:]
        mine = first[source.first_frame_labels == k + 1]
        lo, hi = mine.min(0) - _BOX_MARGIN, mine.max(0) + _BOX_MARGIN
        local = np.einsum("tji,tnj->tni", carry[:, :3, :3], pts - carry[:, None, :3, 3])
        inside = np.all((local >= lo) & (local <= hi), axis=2)
        visible = (stage[:, k] != DOING)[:, None] & inside & (group == 0)
        group[visible] = k + 1
    return SourceAnalysis(stage, group, freeze, A, O)


def synthesize_observations(
    source: SourceDemo,
    analysis: SourceAnalysis,
    actions: NDArray[np.float64],
    source_frame: NDArray[np.int64],
    transforms: NDArray[np.float64],
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int8]]:
    """Proprio, point clouds and object stages of a generated demo.

    Args:
        source: the source demo.
        analysis: :func:`analyse_source` of it.
        actions: ``(T', 8)`` adapted actions.
        source_frame: ``(T',)`` source frame of each output frame.
        transforms: ``(K, 4, 4)`` per-object configuration changes.

    Returns:
        ``agent_pos`` ``(T', 8)``, ``point_cloud`` ``(T', N, D)`` and stages ``(T', K)``.
    """
    s = source_frame
    change = pose_to_matrix(actions[:, :7]) @ invert(analysis.ee_source[s])  # C_t = Â_t A_t^-1
    agent = np.concatenate([matrix_to_pose(change @ analysis.obs_source[s]), source.agent_pos[s, GRIPPER:]], 1)
    clouds = source.point_clouds[s].copy()
    xyz = clouds[..., :3].astype(np.float64)
    group = analysis.group[s]
    out = xyz @ np.swapaxes(change[:, :3, :3], 1, 2) + change[:, None, :3, 3]
    k_len = transforms.shape[0]
    for k in range(k_len):
        sel = group == k + 1
        if not sel.any():
            continue
        # To-do points move with the object; done points stay as the hand left them.
        released = np.flatnonzero(s >= analysis.freeze_frame[k])
        frozen = change[released[0]] if len(released) else transforms[k]
        per_frame = np.where((analysis.stage[s, k] == DONE)[:, None, None], frozen, transforms[k])
        moved = xyz @ np.swapaxes(per_frame[:, :3, :3], 1, 2) + per_frame[:, None, :3, 3]
        out[sel] = moved[sel]
    clouds[..., :3] = out
    return agent.astype(np.float32), clouds.astype(np.float32), analysis.stage[s]
