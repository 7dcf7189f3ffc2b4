"""Action adaptation (the paper's TAMP step).

Skill segments move rigidly with their object: with object poses ``T0`` (source) and
``T0'`` (target), every EE target of the segment becomes ``T0' · T0^-1 · A`` — the EE
keeps its pose relative to the object exactly. Motion segments are re-planned between the
last pose of the previous skill (or the start pose) and the first pose of the next, by
SE(3) interpolation or RRT-Connect when obstacles are given. Gripper commands are kept.

Which entries are the EE pose and which are copied is the action's
:class:`~demogen_gym.data.layout.Layout`: its ``ee_pose`` part is adapted, every other part
(a gripper, a hand's finger joints) is copied from the source frame each output frame
comes from, as the gripper always was. Layouts of one arm are supported here (a two-arm
source is adapted arm by arm, each arm's single-arm view through this module: :mod:`~.bimanual`).

Two timing rules make the re-planned motions executable by an arm that trails its targets
(both off in :func:`adapt_actions` by default, on in :class:`~.pipeline.GenerationConfig`):

* lead-in (``lead``): the parse follows the *observed* EE, so the commands that bring the
  arm into a skill come a tracking lag before the skill's first frame. Those commands move
  with the skill's object too, and the motion is re-planned to the first of them — the arm
  then enters the skill along the source's approach (e.g. straight down onto a cube, not
  diagonally from the start pose to a point already below the cube's top).
* settle (``settle``): each re-planned motion into a skill holds its end pose for a few
  frames, so that the arm, which trails a moving target, has arrived before the skill's
  contact starts (the expert's source waits at its waypoints; a re-planned motion does not).

:func:`follow_source_motions` keeps every frame of the source instead: its motions are not
re-planned but follow the source's own, moved by a change blended from one skill's to the
next. The timeline stays the source's, waits included, which is what keeps two arms adapted
one by one in step with each other (:mod:`~.bimanual`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data.layout import SINGLE_ARM, Layout, Part
from demogen_gym.exceptions import GenerationError
from demogen_gym.generation.motion_planning import (
    Obstacles,
    interpolate_pose_vectors,
    interpolate_pose_vectors_batch,
    interpolate_poses,
    plan_rrt_connect,
)
from demogen_gym.generation.source import Segment
from demogen_gym.geometry.pose import (
    canonical_quat,
    invert,
    matrix_to_pose,
    matrix_to_quat,
    pose_to_matrix,
    quat_multiply,
)

__all__ = [
    "AdaptedActions",
    "AdaptedBatch",
    "object_transforms",
    "adapt_actions",
    "adapt_actions_batch",
    "batchable",
    "arm_columns",
    "follow_source_motions",
]

_SAME = 1e-9


def arm_columns(layout: Layout, actions: NDArray[np.float64] | None = None) -> tuple[Part, NDArray[np.int64]]:
    """The pose part generation moves and the columns it copies, for a one-arm ``layout``.

    Raises:
        GenerationError: for a layout of several arms (not supported yet), or ``actions``
            whose width is not the layout's.
    """
    if actions is not None and np.shape(actions)[-1] != layout.dim:
        raise GenerationError(
            f"actions have {np.shape(actions)[-1]} entries per step, but their layout {layout.name!r} has {layout.dim}"
        )
    if len(layout.arms) != 1:
        raise GenerationError(
            f"generation adapts layouts of one arm; layout {layout.name!r} has arms {list(layout.arms)} "
            "(per-arm generation is not implemented yet)"
        )
    return layout.pose_part(layout.arms[0]), layout.copied_columns


def _join(
    pose: NDArray[np.float64], copied: NDArray[np.float64], part: Part, columns: NDArray[np.int64], dim: int
) -> NDArray[np.float64]:
    """Rows of the layout from their pose ``(..., 7)`` and copied entries ``(..., C)`` (values unchanged)."""
    out = np.empty((*pose.shape[:-1], dim))
    out[..., part.slice] = pose
    out[..., columns] = copied
    return out


@dataclass(frozen=True)
class AdaptedActions:
    """Actions of a generated demo and where each source segment went.

    Attributes:
        actions: ``(T', 8)`` float64 actions.
        source_frame: ``(T',)`` the source frame each output frame comes from (for
            motion frames: the source frame at the same fraction of the segment).
        segments: the output frame range of each source segment.
        matrices: ``(T', 4, 4)`` the actions' poses as matrices (synthesis needs them).
    """

    actions: NDArray[np.float64]
    source_frame: NDArray[np.int64]
    segments: tuple[Segment, ...]
    matrices: NDArray[np.float64] | None = None


def object_transforms(source_poses: NDArray[np.float64], target_poses: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(K, 4, 4)`` world-frame changes ``T0' · T0^-1`` of each object."""
    return pose_to_matrix(target_poses) @ invert(pose_to_matrix(source_poses))


def _is_identity(T: NDArray[np.float64]) -> bool:
    return float(np.abs(T - np.eye(4)).max()) <= _SAME


def _motion_length(
    seg: Segment,
    start: NDArray[np.float64],
    end: NDArray[np.float64],
    actions: NDArray[np.float64],
    mode: str,
    position: slice = slice(0, 3),
) -> int:
    if mode == "source":
        return seg.length
    # Keep the source's speed: frames = new distance / source distance per frame.
    src = actions[max(seg.start - 1, 0) : seg.end + 1, position]
    per_step = np.linalg.norm(np.diff(src, axis=0), axis=1).mean() if len(src) > 1 else 0.0
    dist = np.linalg.norm(end[:3, 3] - start[:3, 3])
    return max(1, int(np.ceil(dist / per_step))) if per_step > 1e-6 else seg.length


def adapt_actions(
    actions: NDArray[np.float64],
    segments: Sequence[Segment],
    transforms: NDArray[np.float64],
    motion_length: Literal["source", "speed"] = "source",
    obstacles: Obstacles | None = None,
    planning_bounds: tuple[Sequence[float], Sequence[float]] = ((-0.6, 0.3, 0.0), (0.6, 1.1, 0.6)),
    seed: int = 0,
    source_matrices: NDArray[np.float64] | None = None,
    transform_quats: NDArray[np.float64] | None = None,
    settle: int = 0,
    lead: int = 0,
    layout: Layout = SINGLE_ARM,
) -> AdaptedActions:
    """Adapt a source action sequence to new object poses.

    Args:
        actions: ``(T, D)`` source actions of ``layout``.
        segments: the parse of the source.
        transforms: ``(K, 4, 4)`` per-object world-frame changes (:func:`object_transforms`).
        motion_length: ``"source"`` keeps each motion's frame count, ``"speed"`` derives it
            from the new distance at the source's speed.
        obstacles: plan motions with RRT-Connect around these (interpolation otherwise).
        planning_bounds: position search box for RRT-Connect.
        seed: planner seed.
        source_matrices: ``(T, 4, 4)`` of ``actions`` if already computed (saves time).
        transform_quats: ``(K, 4)`` quaternions of ``transforms`` if already known.
        settle: frames that each re-planned motion leading into a skill holds its end pose
            before going on.
        lead: source commands before each skill that move rigidly with its object (the
            commands that bring the trailing arm into the skill); the motion is re-planned
            to the first of them.
        layout: the actions' layout: its pose part is adapted, its other parts copied.

    Returns:
        The adapted actions, with per-frame provenance and the output segments.

    Raises:
        GenerationError: for a layout of several arms.
    """
    actions = np.asarray(actions, float)
    pose, copied = arm_columns(layout, actions)
    POS, QUAT, dim = pose.position, pose.quaternion, layout.dim  # noqa: N806 -- the pose module's names
    T_src = pose_to_matrix(actions[:, pose.slice]) if source_matrices is None else source_matrices
    # Quaternions of the object changes, composed directly (cheaper than matrix -> quat).
    q_delta = matrix_to_quat(transforms[:, :3, :3]) if transform_quats is None else transform_quats
    out: list[NDArray[np.float64]] = [None] * len(segments)  # type: ignore[list-item]
    mats: list[NDArray[np.float64]] = [None] * len(segments)  # type: ignore[list-item]
    provenance: list[NDArray[np.int64]] = [None] * len(segments)  # type: ignore[list-item]
    for i, seg in enumerate(segments):
        if seg.kind == "skill":
            mats[i] = transforms[seg.obj] @ T_src[seg.start : seg.end]
            if _is_identity(transforms[seg.obj]):
                out[i] = actions[seg.start : seg.end].copy()  # bit-exact when nothing moved
                mats[i] = T_src[seg.start : seg.end]
            else:
                quat = canonical_quat(quat_multiply(q_delta[seg.obj], actions[seg.start : seg.end, QUAT]))
                grip = actions[seg.start : seg.end][:, copied]
                out[i] = _join(np.concatenate([mats[i][:, :3, 3], quat], 1), grip, pose, copied, dim)
            provenance[i] = np.arange(seg.start, seg.end)
    for i, seg in enumerate(segments):
        if seg.kind != "motion":
            continue
        first, has_next = i == 0, i + 1 < len(segments)
        prev_delta = np.eye(4) if first else transforms[segments[i - 1].obj]
        next_delta = transforms[segments[i + 1].obj] if has_next else prev_delta
        if _is_identity(prev_delta) and _is_identity(next_delta):  # nothing moved: the source motion is the answer
            out[i] = actions[seg.start : seg.end].copy()
            mats[i] = T_src[seg.start : seg.end]
            provenance[i] = np.arange(seg.start, seg.end)
            continue
        # The parse follows the observed EE, which trails its commands: the last ``lead``
        # commands before a skill already aim into it, so they move with its object and only
        # the rest of the motion (``body``) is re-planned.
        k = min(lead, seg.length - 1) if has_next else 0
        body = Segment("motion", seg.start, seg.end - k)
        start = T_src[seg.start] if first else prev_delta @ T_src[seg.start - 1]
        end = next_delta @ T_src[body.end] if has_next else T_src[seg.end - 1]
        # The same two poses as 7-vectors, composed with quaternions (no matrix -> quat).
        q_prev = np.array([1.0, 0, 0, 0]) if first else q_delta[segments[i - 1].obj]
        q_next = q_delta[segments[i + 1].obj] if has_next else q_prev
        start_vec = np.concatenate(
            [start[:3, 3], actions[seg.start, QUAT] if first else quat_multiply(q_prev, actions[seg.start - 1, QUAT])]
        )
        end_vec = np.concatenate(
            [end[:3, 3], quat_multiply(q_next, actions[body.end, QUAT]) if has_next else actions[seg.end - 1, QUAT]]
        )
        n = _motion_length(body, start, end, actions, motion_length, POS)
        # The first motion starts at the robot's start pose (alpha 0); inner motions step
        # evenly strictly between their neighbouring skills.
        alphas = np.arange(n) / n if first else (np.arange(n) + 1) / (n + 1)
        src_idx = body.start + np.minimum((alphas * body.length).astype(int), body.length - 1)
        grip = actions[src_idx][:, copied]
        if obstacles is not None:
            poses = plan_rrt_connect(start, end, alphas, obstacles, planning_bounds, seed=seed + i)
            parts = [(_join(matrix_to_pose(poses), grip, pose, copied, dim), poses, src_idx)]
        else:
            vectors = interpolate_pose_vectors(start_vec, end_vec, alphas)
            parts = [(_join(vectors, grip, pose, copied, dim), pose_to_matrix(vectors), src_idx)]
        if has_next and settle:
            # Hold the end pose so the trailing arm arrives before the skill's contact
            # starts; the gripper stays as it was. The hold is the motion's: its source
            # frame is the held command's, or the motion's last when that is the skill's.
            hold = np.tile(_join(end_vec, grip[-1], pose, copied, dim), (settle, 1))
            parts.append((hold, np.broadcast_to(end, (settle, 4, 4)), np.full(settle, min(body.end, seg.end - 1))))
        if k:
            lead_mats = next_delta @ T_src[body.end : seg.end]
            quat = canonical_quat(quat_multiply(q_next, actions[body.end : seg.end, QUAT]))
            lead_vec = _join(
                np.concatenate([lead_mats[:, :3, 3], quat], 1),
                actions[body.end : seg.end][:, copied],
                pose,
                copied,
                dim,
            )
            parts.append((lead_vec, lead_mats, np.arange(body.end, seg.end)))
        out[i] = np.concatenate([p[0] for p in parts])
        mats[i] = np.concatenate([p[1] for p in parts])
        provenance[i] = np.concatenate([p[2] for p in parts])
    cursor, new_segments = 0, []
    for seg, a in zip(segments, out, strict=True):
        new_segments.append(Segment(seg.kind, cursor, cursor + len(a), seg.obj))
        cursor += len(a)
    return AdaptedActions(
        np.concatenate(out), np.concatenate(provenance).astype(np.int64), tuple(new_segments), np.concatenate(mats)
    )


def follow_source_motions(
    actions: NDArray[np.float64],
    segments: Sequence[Segment],
    transforms: NDArray[np.float64],
    layout: Layout = SINGLE_ARM,
) -> AdaptedActions:
    """Adapted actions frame for frame with the source: its motions moved, not re-planned.

    Skill frames move with their object's change (``T0' · T0^-1 · A``, as in
    :func:`adapt_actions`); motion frames follow the source motion under a change interpolated
    (:func:`~.motion_planning.interpolate_poses`) from the previous skill's (the identity before
    the first skill) to the next one's, so each motion keeps its timing and its shape.

    Args:
        actions: ``(T, D)`` source actions of ``layout``.
        segments: the parse of the source.
        transforms: ``(K, 4, 4)`` per-object world-frame changes (:func:`object_transforms`).
        layout: the actions' layout: its pose part is moved, its other parts copied.

    Returns:
        The adapted actions, each frame from the source frame of the same index, with the
        source's segments. No matrices: synthesis takes the actions' own poses, which the
        products ``C · A`` they come from differ from by the quaternion's rounding.

    Raises:
        GenerationError: for a layout of several arms.
    """
    pose, _ = arm_columns(layout, actions)
    A = pose_to_matrix(actions[:, pose.slice])
    per_frame = np.tile(np.eye(4), (len(actions), 1, 1))
    previous = np.eye(4)
    for i, seg in enumerate(segments):
        if seg.kind == "skill":
            per_frame[seg.start : seg.end] = transforms[seg.obj]
            previous = transforms[seg.obj]
            continue
        following = next((s for s in segments[i + 1 :] if s.kind == "skill"), None)
        nxt = previous if following is None else transforms[following.obj]
        # Strictly between the two changes: the neighbouring skills' own frames hold the ends.
        alphas = np.arange(1, seg.length + 1) / (seg.length + 1)
        per_frame[seg.start : seg.end] = interpolate_poses(previous, nxt, alphas)
    moved = per_frame @ A
    out = np.array(actions)  # the copied parts (gripper, joints) are the source frame's
    out[:, pose.position] = moved[:, :3, 3]
    out[:, pose.quaternion] = canonical_quat(matrix_to_quat(moved[:, :3, :3]))
    return AdaptedActions(out, np.arange(len(actions), dtype=np.int64), tuple(segments))


@dataclass(frozen=True)
class AdaptedBatch:
    """:class:`AdaptedActions` of ``M`` targets that share one frame layout.

    Attributes:
        actions: ``(M, T', 8)`` float64 actions.
        source_frame: ``(T',)`` source frame of each output frame (the same for every target).
        segments: the output frame range of each source segment (the same for every target).
        matrices: ``(M, T', 4, 4)`` the actions' poses as matrices.
    """

    actions: NDArray[np.float64]
    source_frame: NDArray[np.int64]
    segments: tuple[Segment, ...]
    matrices: NDArray[np.float64]


def _is_identity_batch(T: NDArray[np.float64]) -> NDArray[np.bool_]:
    return np.abs(T - np.eye(4)).max(axis=(-2, -1)) <= _SAME


def batchable(segments: Sequence[Segment], transforms: NDArray[np.float64]) -> NDArray[np.bool_]:
    """``(M,)`` which targets of ``transforms`` ``(M, K, 4, 4)`` :func:`adapt_actions_batch` can take.

    A motion between two objects that did not move keeps the source motion (its own frame
    count, no hold): such a target's frame layout differs from the others', so it takes the
    per-target path.
    """
    ok = np.ones(len(transforms), bool)
    for i, seg in enumerate(segments):
        if seg.kind != "motion":
            continue
        prev = np.ones(len(transforms), bool) if i == 0 else _is_identity_batch(transforms[:, segments[i - 1].obj])
        nxt = _is_identity_batch(transforms[:, segments[i + 1].obj]) if i + 1 < len(segments) else prev
        ok &= ~(prev & nxt)
    return ok


def adapt_actions_batch(
    actions: NDArray[np.float64],
    segments: Sequence[Segment],
    transforms: NDArray[np.float64],
    source_matrices: NDArray[np.float64],
    transform_quats: NDArray[np.float64],
    settle: int = 0,
    lead: int = 0,
    layout: Layout = SINGLE_ARM,
) -> AdaptedBatch:
    """:func:`adapt_actions` for ``M`` targets at once (interpolated motions of the source's length).

    The same operations as the per-target path on stacked arrays (one matrix product per
    skill, one interpolation call per motion), so each target's result equals
    ``adapt_actions(..., motion_length="source", obstacles=None)`` bit for bit (tested).

    Args:
        actions: ``(T, D)`` source actions of ``layout``.
        segments: the parse of the source.
        transforms: ``(M, K, 4, 4)`` per-target object changes, all :func:`batchable`.
        source_matrices: ``(T, 4, 4)`` of ``actions``.
        transform_quats: ``(M, K, 4)`` quaternions of ``transforms``.
        settle: as in :func:`adapt_actions`.
        lead: as in :func:`adapt_actions`.
        layout: as in :func:`adapt_actions`.

    Raises:
        ValueError: if a target is not :func:`batchable`.
        GenerationError: for a layout of several arms.
    """
    actions = np.asarray(actions, float)
    pose, copied = arm_columns(layout, actions)
    QUAT, dim = pose.quaternion, layout.dim  # noqa: N806 -- the pose module's name
    m_len = len(transforms)
    if not batchable(segments, transforms).all():
        raise ValueError("adapt_actions_batch: a target leaves a motion between two unmoved objects (not batchable)")
    T_src, q_delta = source_matrices, transform_quats
    out: list[NDArray[np.float64]] = [None] * len(segments)  # type: ignore[list-item]
    mats: list[NDArray[np.float64]] = [None] * len(segments)  # type: ignore[list-item]
    provenance: list[NDArray[np.int64]] = [None] * len(segments)  # type: ignore[list-item]
    for i, seg in enumerate(segments):
        if seg.kind != "skill":
            continue
        delta = transforms[:, seg.obj]
        still = _is_identity_batch(delta)
        m = delta[:, None] @ T_src[None, seg.start : seg.end]
        quat = canonical_quat(quat_multiply(q_delta[:, seg.obj, None], actions[None, seg.start : seg.end, QUAT]))
        grip = np.broadcast_to(actions[seg.start : seg.end][:, copied], (*quat.shape[:2], len(copied)))
        a = _join(np.concatenate([m[..., :3, 3], quat], -1), grip, pose, copied, dim)
        # An unmoved object keeps the source rows bit for bit, as in the per-target path.
        a[still] = actions[seg.start : seg.end]
        m[still] = T_src[seg.start : seg.end]
        out[i], mats[i], provenance[i] = a, m, np.arange(seg.start, seg.end)
    eye = np.broadcast_to(np.eye(4), (m_len, 4, 4))
    unit = np.broadcast_to(np.array([1.0, 0, 0, 0]), (m_len, 4))
    for i, seg in enumerate(segments):
        if seg.kind != "motion":
            continue
        first, has_next = i == 0, i + 1 < len(segments)
        prev_delta = eye if first else transforms[:, segments[i - 1].obj]
        next_delta = transforms[:, segments[i + 1].obj] if has_next else prev_delta
        k = min(lead, seg.length - 1) if has_next else 0
        body = Segment("motion", seg.start, seg.end - k)
        start = np.broadcast_to(T_src[seg.start], (m_len, 4, 4)) if first else prev_delta @ T_src[seg.start - 1]
        end = next_delta @ T_src[body.end] if has_next else np.broadcast_to(T_src[seg.end - 1], (m_len, 4, 4))
        q_prev = unit if first else q_delta[:, segments[i - 1].obj]
        q_next = q_delta[:, segments[i + 1].obj] if has_next else q_prev
        start_q = (
            np.broadcast_to(actions[seg.start, QUAT], (m_len, 4))
            if first
            else quat_multiply(q_prev, actions[seg.start - 1, QUAT])
        )
        end_q = (
            quat_multiply(q_next, actions[body.end, QUAT])
            if has_next
            else np.broadcast_to(actions[seg.end - 1, QUAT], (m_len, 4))
        )
        start_vec = np.concatenate([start[:, :3, 3], start_q], 1)
        end_vec = np.concatenate([end[:, :3, 3], end_q], 1)
        n = body.length  # motion_length="source"
        alphas = np.arange(n) / n if first else (np.arange(n) + 1) / (n + 1)
        src_idx = body.start + np.minimum((alphas * body.length).astype(int), body.length - 1)
        grip = actions[src_idx][:, copied]
        vectors = interpolate_pose_vectors_batch(start_vec, end_vec, alphas)
        parts = [
            (
                _join(vectors, np.broadcast_to(grip, (m_len, n, len(copied))), pose, copied, dim),
                pose_to_matrix(vectors),
                src_idx,
            )
        ]
        if has_next and settle:
            hold_vec = _join(end_vec, np.broadcast_to(grip[-1], (m_len, len(copied))), pose, copied, dim)
            parts.append(
                (
                    np.repeat(hold_vec[:, None], settle, axis=1),
                    np.repeat(end[:, None], settle, axis=1),
                    np.full(settle, min(body.end, seg.end - 1)),
                )
            )
        if k:
            lead_mats = next_delta[:, None] @ T_src[None, body.end : seg.end]
            quat = canonical_quat(quat_multiply(q_next[:, None], actions[None, body.end : seg.end, QUAT]))
            lead_grip = np.broadcast_to(actions[body.end : seg.end][:, copied], (m_len, k, len(copied)))
            lead_vec = _join(np.concatenate([lead_mats[..., :3, 3], quat], -1), lead_grip, pose, copied, dim)
            parts.append((lead_vec, lead_mats, np.arange(body.end, seg.end)))
        out[i] = np.concatenate([p[0] for p in parts], 1)
        mats[i] = np.concatenate([p[1] for p in parts], 1)
        provenance[i] = np.concatenate([p[2] for p in parts])
    cursor, new_segments = 0, []
    for seg, a in zip(segments, out, strict=True):
        new_segments.append(Segment(seg.kind, cursor, cursor + a.shape[1], seg.obj))
        cursor += a.shape[1]
    return AdaptedBatch(
        np.concatenate(out, 1),
        np.concatenate(provenance).astype(np.int64),
        tuple(new_segments),
        np.concatenate(mats, 1),
    )
