"""Parsing a source demo into alternating motion and skill segments.

A frame belongs to the skill segment of object k while the EE is within a threshold of
the centre of object k's first-frame points (the only object information a real robot
has) — or, with ``metric="nearest"``, of the nearest of those points, which suits objects
touched far from their centre. Frames before the first skill are a motion from the start
pose; frames between two skills are a motion; frames after the last skill (a lift or
retreat that carries on from it) are kept with the last skill. A manual list of frame
ranges overrides the automatic parse.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from demogen_gym.data.keys import PARSE_METRICS
from demogen_gym.generation.source import GenerationError, Segment, SourceDemo

__all__ = ["object_centres", "ee_object_distances", "parse_segments", "describe_segments"]


def object_centres(source: SourceDemo) -> NDArray[np.float64]:
    """``(K, 3)`` centre of each object's first-frame points."""
    pts = source.point_clouds[0][:, :3]
    return np.stack([pts[source.first_frame_labels == k].mean(0) for k in range(1, len(source.object_names) + 1)])


def _first_run(mask: NDArray[np.bool_], max_gap: int) -> tuple[int, int] | None:
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return None
    breaks = np.flatnonzero(np.diff(idx) > max_gap + 1)
    end = idx[breaks[0]] if len(breaks) else idx[-1]
    return int(idx[0]), int(end) + 1


def ee_object_distances(source: SourceDemo, metric: str = "centre") -> NDArray[np.float64]:
    """``(T, K)`` distance from the EE to each object: its first-frame centre or nearest point."""
    ee = source.agent_pos[:, :3]
    if metric == "centre":
        return np.linalg.norm(ee[:, None] - object_centres(source)[None], axis=2)
    if metric == "nearest":
        from scipy.spatial import cKDTree

        pts = source.point_clouds[0][:, :3]
        return np.stack(
            [cKDTree(pts[source.first_frame_labels == k]).query(ee)[0] for k in range(1, len(source.object_names) + 1)],
            axis=1,
        )
    raise GenerationError(f"parse metric must be {' or '.join(map(repr, PARSE_METRICS))}, got {metric!r}")


def parse_segments(
    source: SourceDemo,
    threshold: float | Sequence[float] = 0.05,
    manual: Sequence[tuple[int, int]] | None = None,
    max_gap: int = 3,
    metric: str = "centre",
) -> tuple[Segment, ...]:
    """Split ``source`` into motion and skill segments covering all its frames.

    Args:
        source: the source demo.
        threshold: EE-to-object-centre distance (m) under which a frame is in contact;
            one value, or one per object.
        manual: per object, in object order, its skill's ``(start, end)`` frames — skips
            the automatic parse.
        max_gap: frames out of range inside a skill that do not end it (noise).
        metric: ``"centre"`` (distance to the object's first-frame centre, the paper's) or
            ``"nearest"`` (to its nearest first-frame point).

    Returns:
        Segments in time order, alternating, covering ``[0, T)``.

    Raises:
        GenerationError: if an object has no skill frames (naming it and the closest
            the EE came), or the manual ranges are invalid.
    """
    t_len, k_len = source.length, len(source.object_names)
    if manual is not None:
        if len(manual) != k_len:
            raise GenerationError(
                f"manual parse needs one (start, end) per object {list(source.object_names)}, got {list(manual)}"
            )
        runs = [(int(s), int(e)) for s, e in manual]
        for (s, e), name in zip(runs, source.object_names, strict=True):
            if not 0 <= s < e <= t_len:
                raise GenerationError(
                    f"manual skill range ({s}, {e}) of {name!r} is not inside [0, {t_len}] or is empty"
                )
        ordered = sorted(zip(runs, source.object_names, strict=True))
        for ((_, e1), n1), ((s2, _), n2) in zip(ordered[:-1], ordered[1:], strict=True):
            if s2 < e1:
                raise GenerationError(f"manual skill ranges overlap: {n1!r} ends at {e1} after {n2!r} starts at {s2}")
    else:
        if np.ndim(threshold) == 1 and len(threshold) != k_len:
            raise GenerationError(
                f"parse_threshold: {len(threshold)} values {list(threshold)} for {k_len} object(s) "
                f"{list(source.object_names)}: give one distance (m) or one per object"
            )
        thr = np.broadcast_to(np.asarray(threshold, float), (k_len,))
        if np.any(thr <= 0):
            raise GenerationError(f"parse thresholds must be positive, got {thr.tolist()}")
        dist = ee_object_distances(source, metric)
        runs = []
        for k, name in enumerate(source.object_names):
            run = _first_run(dist[:, k] < thr[k], max_gap)
            if run is None:
                raise GenerationError(
                    f"the parse finds no skill segment for object {name!r}: the EE comes no closer than "
                    f"{dist[:, k].min():.3f} m to its {'centre' if metric == 'centre' else 'points'} "
                    f"(threshold {thr[k]:.3f} m)"
                )
            runs.append(run)
    order = sorted(range(k_len), key=lambda k: runs[k][0])
    segments: list[Segment] = []
    cursor = 0
    for j, k in enumerate(order):
        start, end = runs[k]
        if start < cursor:  # two objects' contacts start together: the later one's skill starts after
            start = cursor
        if start >= t_len:
            raise GenerationError(f"no frames left for the skill of {source.object_names[k]!r}")
        if j + 1 < len(order):
            end = min(end, runs[order[j + 1]][0])
        else:
            end = t_len  # the tail after the last contact carries on with the last skill
        if start > cursor:
            segments.append(Segment("motion", cursor, start))
        segments.append(Segment("skill", start, end, obj=k))
        cursor = end
    return tuple(segments)


def describe_segments(segments: Sequence[Segment], object_names: Sequence[str]) -> str:
    """One line per segment, e.g. ``skill  [ 20,  44) cube`` — the printed parse."""
    lines = []
    for s in segments:
        what = object_names[s.obj] if s.obj is not None else ""
        lines.append(f"{s.kind:<6} [{s.start:4d}, {s.end:4d}) {what}".rstrip())
    return "\n".join(lines)
