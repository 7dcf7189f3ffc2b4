"""Bimanual generation: each arm parsed, adapted and synthesised against its own objects.

A two-arm source demo (a layout with a ``left`` and a ``right`` arm, e.g.
:data:`~demogen_gym.data.layout.BIMANUAL`) is split into one single-arm **view** per arm, and the
single-arm core runs on each view unchanged:
:data:`~demogen_gym.data.layout.BIMANUAL`) is split into one single-arm **view** per arm, and the
single-arm pipeline runs on each view unchanged — :func:`~.pipeline.parse_source` once per
arm, :func:`~.pipeline.generate_one` per arm and target — and the arms' demos are merged:

* **Which arm works on what.** Each object belongs to the arm whose EE comes nearest to
  its first-frame points. The robot's points of every frame are split between the arms by
  the nearer EE (the two hands are far apart compared with their size), and every object
  point goes with its arm, so the two views partition each source cloud.
* **Where an arm lets go.** Where an arm opens its gripper on the object it carried, the
  EE's position there becomes a *release spot*, a second object of the view: the arm's
  placing is parsed as a skill against it. The release spot is world-fixed (its
  configuration change is the identity): the right arm's basket goes to a goal that does
  not move, and the left arm drops the item into the basket once the basket is there, so
  the item's release follows the basket's final pose, which is that goal.
* **Per-arm adaptation.** Each view is adapted by the single-arm core's
  :func:`~.action_adaptation.follow_source_motions` (``generate_one``'s ``adapt``, in place
  of re-planning): its skill frames move with their object's change (``T0' · T0^-1 · A``);
  its motion frames follow the source motion under a change blended from the preceding
  skill's (the identity before the first) to the next one's, a geodesic in SE(3). This
  keeps each motion's timing and shape — the left arm's wait beside the goal while the
  right arm is still there — so both arms stay synchronised frame for frame, which
  re-planning each motion on its own would not give.
* **Per-arm synthesis.** ``generate_one``'s synthesis runs on each view (its robot points
  move with its own EE through the fitted tracking response; its objects go through to-do,
  doing and done).
* **Merging.** Each arm's actions and proprio go back to its columns, its objects' stages to
  their objects, and the two views' points to their source slots, so a synthetic cloud has
  the source's N points in the source's order; both arms keep the source's timeline, so
  their frames merge one to one.

Example:
    >>> parsed = parse_bimanual(source, point_labels)  # doctest: +SKIP
    >>> demo = generate_bimanual_one(parsed, targets[0])  # doctest: +SKIP
    >>> demo.actions.shape  # doctest: +SKIP
    (151, 16)
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.generation.action_adaptation import follow_source_motions
from demogen_gym.generation.observation_synthesis import SourceAnalysis
from demogen_gym.generation.parsing import describe_segments
from demogen_gym.generation.pipeline import GenerationConfig, ParsedSource, generate_one, parse_source
from demogen_gym.generation.source import GeneratedDemo, GenerationError, Segment, SourceDemo
from demogen_gym.generation.target_configurations import nearest_source

if TYPE_CHECKING:
    from demogen_gym.data.dataset import DemoDataset

__all__ = [
    "ARM_NAMES",
    "ArmParse",
    "BimanualGenerator",
    "BimanualParse",
    "generate_bimanual",
    "generate_bimanual_one",
    "parse_bimanual",
]

ARM_NAMES = ("left", "right")
"""The arms a bimanual layout must have."""
RELEASE_THRESHOLD = 0.05
"""How far (m) from where it let go the EE is still in the placing skill."""
_ARM_CONFIG = GenerationConfig()
"""What each arm's :func:`~.pipeline.generate_one` reads beside its adaptation rule: no camera-aware
visibility (a view has no camera), no obstacles. Its planning fields do not apply (the rule re-plans nothing)."""


@dataclass(frozen=True)
class ArmParse:
    """One arm's single-arm view of a bimanual source and its parse.

    Attributes:
        arm: ``"left"`` or ``"right"``.
        parsed: the single-arm core's parse of the arm's view (:func:`~.pipeline.parse_source`):
            the view is a single-arm :class:`SourceDemo` (8-D) whose objects are the arm's
            objects, then its release spots (named ``<object>@release``).
        objects: per view object, the index of the real object, or -1 for a release spot.
        slots: ``(T, M)`` per view frame, the source-cloud slot of each view point (the
            first ``counts[t]`` are the frame's own; the rest repeat them to a fixed M).
        counts: ``(T,)`` how many view points of each frame are the source's.
        extra: release-spot points appended after the ``M`` points of every view frame.
    """

    arm: str
    parsed: ParsedSource
    objects: tuple[int, ...]
    slots: NDArray[np.int64]
    counts: NDArray[np.int64]
    extra: int

    @property
    def view(self) -> SourceDemo:
        """The arm's single-arm view of the source."""
        return self.parsed.source

    @property
    def segments(self) -> tuple[Segment, ...]:
        """The parse of the view."""
        return self.parsed.segments

    @property
    def analysis(self) -> SourceAnalysis:
        """The single-arm synthesis analysis of the view."""
        return self.parsed.analysis


@dataclass(frozen=True)
class BimanualParse:
    """A bimanual source and its per-arm views.

    Attributes:
        source: the source demo (two-arm layout).
        arms: one :class:`ArmParse` per arm, in layout order.
        owner: ``(K,)`` index into ``arms`` of the arm each object belongs to.
    """

    source: SourceDemo
    arms: tuple[ArmParse, ...]
    owner: NDArray[np.int64]


def _arm_columns(layout: Layout, arm: str) -> NDArray[np.int64]:
    """The 8 columns (pose, gripper) of ``arm`` in a two-arm layout."""
    hand = layout.hand_part(arm)
    if hand is None or hand.kind != "gripper":
        raise GenerationError(f"layout {layout.name!r}: the {arm} arm needs a gripper part for bimanual generation")
    pose = layout.pose_part(arm)
    return np.r_[np.arange(pose.start, pose.stop), np.arange(hand.start, hand.stop)]


def _check_layout(source: SourceDemo) -> None:
    for layout in (source.action_layout, source.agent_pos_layout):
        if tuple(sorted(layout.arms)) != ARM_NAMES:
            raise GenerationError(
                f"bimanual generation needs a layout with a left and a right arm, got {layout.name!r} "
                f"with arms {list(layout.arms)}"
            )


def parse_bimanual(
    source: SourceDemo,
    point_labels: ArrayLike,
    threshold: float = 0.06,
    release_threshold: float = RELEASE_THRESHOLD,
    lag: int | None = None,
) -> BimanualParse:
    """Split a bimanual source into per-arm views and parse each against its own objects.

    Args:
        source: a source demo of a two-arm layout.
        point_labels: ``(T, N)`` the source's per-frame point labels (k for object k-1, 0 robot).
        threshold: a grasping skill is the frames around the gripper's closing while the EE
            stays within this distance (m) of where it closed.
        release_threshold: the same around its opening, for the placing skill.
        lag: the arms' tracking lag for synthesis; None fits each arm's response.

    Raises:
        GenerationError: a layout without two gripper arms, labels of the wrong shape, an arm
            that touches no object, or a view the single-arm parse cannot split.
    """
    _check_layout(source)
    labels = np.asarray(point_labels)
    t_len, n = source.point_clouds.shape[:2]
    if labels.shape != (t_len, n):
        raise GenerationError(f"point labels must be (T={t_len}, N={n}) like the clouds, got {labels.shape}")
    pts = source.point_clouds[:, :, :3].astype(np.float64)
    arms = [a for a in source.action_layout.arms if a in ARM_NAMES]
    ee = np.stack([source.agent_pos[:, source.agent_pos_layout.pose_part(a).position] for a in arms])  # (2, T, 3)
    k_len = len(source.object_names)
    # Each object to the arm whose EE comes nearest to its first-frame points.
    nearest = np.zeros((len(arms), k_len))
    for k in range(k_len):
        from scipy.spatial import cKDTree  # on first use (start-up)

        tree = cKDTree(pts[0][source.first_frame_labels == k + 1])
        nearest[:, k] = [tree.query(ee[i])[0].min() for i in range(len(arms))]
    owner = np.argmin(nearest, axis=0)
    # Robot points to the nearer EE, object points to their object's arm.
    robot_arm = np.argmin(np.linalg.norm(pts[None] - ee[:, :, None], axis=3), axis=0)  # (T, N)
    point_arm = np.where(labels == 0, robot_arm, owner[np.clip(labels - 1, 0, k_len - 1)])
    parsed = []
    for i, arm in enumerate(arms):
        mine = [k for k in range(k_len) if owner[k] == i]
        if not mine:
            raise GenerationError(
                f"the {arm} arm touches no object: every object is nearer the other arm "
                f"(nearest approach per object {dict(zip(source.object_names, nearest[i].round(3), strict=True))})"
            )
        parsed.append(_arm_view(source, labels, pts, arm, i, mine, point_arm, threshold, release_threshold, lag))
    return BimanualParse(source, tuple(parsed), owner)


def _arm_view(
    source: SourceDemo,
    labels: NDArray,
    pts: NDArray[np.float64],
    arm: str,
    index: int,
    mine: list[int],
    point_arm: NDArray,
    threshold: float,
    release_threshold: float,
    lag: int | None,
) -> ArmParse:
    t_len = source.length
    cols_a = _arm_columns(source.action_layout, arm)
    cols_p = _arm_columns(source.agent_pos_layout, arm)
    actions, agent_pos = source.actions[:, cols_a], source.agent_pos[:, cols_p]
    closed = SINGLE_ARM.closed(actions)
    # The arm's slots per frame, padded to a fixed M by repeating them (synthesis moves copies alike).
    own = [np.flatnonzero(point_arm[t] == index) for t in range(t_len)]
    counts = np.array([len(o) for o in own])
    m = int(counts.max())
    slots = np.stack([np.resize(o, m) for o in own])
    # The release spot: where the EE is when this arm's gripper opens again after its grasp.
    # One point: the placing skill is the EE's approach to it (the carried object's own
    # points span the whole basket, which a carry towards it enters long before the placing).
    releases: list[tuple[int, NDArray[np.float64]]] = []
    grasp = np.flatnonzero(closed)
    if not len(grasp):
        raise GenerationError(f"the {arm} arm never closes its gripper: no grasp to parse")
    g = int(grasp[0])
    opens = np.flatnonzero(~closed[g:])
    if len(mine) != 1:
        raise GenerationError(
            f"the {arm} arm works on {[source.object_names[k] for k in mine]}: one object per arm is supported"
        )
    release = g + int(opens[0]) if len(opens) else None
    if release is not None:
        releases.append((mine[0], agent_pos[release, None, :3]))
    extra_pts = np.concatenate([s for _, s in releases]) if releases else np.zeros((0, 3))
    view_labels = np.zeros(m + len(extra_pts), np.int32)
    first = labels[0, slots[0]]
    for j, k in enumerate(mine):
        view_labels[:m][first == k + 1] = j + 1
    cursor = m
    for j, (_, spot) in enumerate(releases):
        view_labels[cursor : cursor + len(spot)] = len(mine) + j + 1
        cursor += len(spot)
    own_points = source.point_clouds[np.arange(t_len)[:, None], slots, :3]
    spots = np.broadcast_to(extra_pts, (t_len, *extra_pts.shape))
    clouds = np.concatenate([own_points, spots], axis=1).astype(np.float32)
    names = tuple(source.object_names[k] for k in mine)
    names += tuple(f"{source.object_names[k]}@release" for k, _ in releases)
    # A release spot's pose: its points' centre, world-aligned (only its change, the identity, is used).
    spot_poses = [np.r_[s.mean(0), 1.0, 0.0, 0.0, 0.0] for _, s in releases]
    view = SourceDemo(
        actions=actions,
        agent_pos=agent_pos,
        point_clouds=clouds,
        first_frame_labels=view_labels,
        object_poses=np.concatenate([source.object_poses[mine], np.reshape(spot_poses, (-1, 7))]),
        object_names=names,
        index=source.index,
        action_layout=SINGLE_ARM,
        agent_pos_layout=SINGLE_ARM,
    )
    # Each skill is the EE's stay near where it grasped (closing) and where it let go
    # (opening): the carry between them is a motion. The object's first-frame points would
    # not do: the basket's span 14 cm, and a carry across them stays "in contact" for most of it.
    runs = [_run_around(agent_pos[:, :3], g, threshold)]
    if release is not None:
        runs.append(_run_around(agent_pos[:, :3], release, release_threshold))
    # The runs are the view's parse by hand: the single-arm core parses and analyses the view with them.
    parsed = parse_source(view, GenerationConfig(manual_segments=tuple(runs), tracking_lag=lag))
    objects = tuple(mine) + (-1,) * len(releases)
    return ArmParse(arm, parsed, objects, slots, counts, len(extra_pts))


def _run_around(ee: NDArray[np.float64], frame: int, radius: float) -> tuple[int, int]:
    """The frames ``[start, end)`` around ``frame`` during which the EE stays within ``radius`` of its pose there."""
    near = np.linalg.norm(ee - ee[frame], axis=1) < radius
    start, end = frame, frame + 1
    while start > 0 and near[start - 1]:
        start -= 1
    while end < len(ee) and near[end]:
        end += 1
    return start, end


def generate_bimanual_one(parsed: BimanualParse, target: ArrayLike) -> GeneratedDemo:
    """One bimanual demo for the object configuration ``target`` ``(K, 7)``.

    Raises:
        GenerationError: ``target`` is not one pose per object.
    """
    source = parsed.source
    target = np.asarray(target, np.float64)
    if target.shape != source.object_poses.shape:
        raise GenerationError(f"target must be {source.object_poses.shape} (one pose per object), got {target.shape}")
    t_len, n = source.point_clouds.shape[:2]
    actions = np.zeros(source.actions.shape, np.float32)
    agent_pos = np.zeros(source.agent_pos.shape, np.float32)
    clouds = np.zeros((t_len, n, 3), np.float32)
    stages = np.zeros((t_len, len(source.object_names)), np.int8)
    timelines = []
    for arm in parsed.arms:
        # The arm's objects go to their targets; its release spots stay where they are (world-fixed:
        # with their unrotated poses the change comes out the identity exactly).
        view_target = np.stack([target[k] if k >= 0 else arm.view.object_poses[j] for j, k in enumerate(arm.objects)])
        demo = generate_one(arm.parsed, view_target, _ARM_CONFIG, adapt=follow_source_motions)
        actions[:, _arm_columns(source.action_layout, arm.arm)] = demo.actions
        agent_pos[:, _arm_columns(source.agent_pos_layout, arm.arm)] = demo.agent_pos
        for t in range(t_len):  # back to the source slots (the padding copies are dropped)
            c = arm.counts[t]
            clouds[t, arm.slots[t, :c]] = demo.point_clouds[t, :c, :3]
        real = [j for j, k in enumerate(arm.objects) if k >= 0]
        stages[:, [arm.objects[j] for j in real]] = demo.stages[:, real]
        timelines.append(demo.source_frame)
    # Each arm kept the source's timeline (follow_source_motions), so the two merge frame by frame.
    assert all(np.array_equal(f, timelines[0]) for f in timelines)
    return GeneratedDemo(
        actions=actions,
        agent_pos=agent_pos,
        point_clouds=clouds,
        target_poses=target,
        source_index=source.index,
        stages=stages,
        source_frame=timelines[0],
    )


def generate_bimanual(parsed: BimanualParse, targets: ArrayLike) -> list[GeneratedDemo]:
    """:func:`generate_bimanual_one` for each configuration of ``targets`` ``(M, K, 7)``."""
    return [generate_bimanual_one(parsed, t) for t in np.asarray(targets, np.float64)]


@dataclass(frozen=True)
class BimanualGenerator:
    """``generate.py``'s path for a two-arm source dataset: parses once, yields demos in target order.

    Attributes:
        parsed: one :class:`BimanualParse` per source episode.
    """

    parsed: tuple[BimanualParse, ...]

    CONFIG_KEYS = ("parse_threshold",)
    """The generation config keys this path reads (the others are the single-arm core's)."""

    @classmethod
    def from_dataset(cls, ds: DemoDataset, config: Mapping[str, Any] | None = None) -> BimanualGenerator:
        """Parse every episode of a two-arm source dataset (with its per-frame point labels).

        Raises:
            GenerationError: a config key this path does not read (named), a dataset without
                per-frame labels, or a source the parse cannot split.
        """
        from demogen_gym.data import keys
        from demogen_gym.generation.dataset_io import source_from_dataset

        config = dict(config or {})
        unsupported = sorted(set(config) - set(cls.CONFIG_KEYS))
        if unsupported:
            raise GenerationError(
                f"bimanual generation reads only {list(cls.CONFIG_KEYS)} of the config; "
                f"remove {unsupported} (single-arm options)"
            )
        threshold = config.get("parse_threshold", ds.attrs.get(keys.ATTR_PARSE_DISTANCE, 0.06))
        if isinstance(threshold, bool) or not isinstance(threshold, int | float) or not threshold > 0:
            raise GenerationError(
                f"bimanual generation: parse_threshold must be one positive distance (m), got {threshold!r}"
            )
        parsed = []
        for i in range(ds.num_episodes):
            labels = ds.episode(i).point_labels
            if labels is None:
                raise GenerationError(
                    f"{ds.path}: episode {i} has no per-frame point labels (data/{keys.POINT_LABELS}), "
                    "which bimanual generation needs to split the clouds between the arms"
                )
            parsed.append(parse_bimanual(source_from_dataset(ds, i), labels, float(threshold)))
        return cls(tuple(parsed))

    def describe(self) -> str:
        """The parse of each source, arm by arm."""
        lines = []
        for p in self.parsed:
            for arm in p.arms:
                lines.append(f"parse of source episode {p.source.index}, {arm.arm} arm:")
                lines.append(describe_segments(arm.segments, arm.view.object_names))
        return "\n".join(lines)

    def demos(self, targets: ArrayLike, start: int = 0) -> Iterator[GeneratedDemo]:
        """The demos of ``targets[start:]``, each from the source nearest its configuration."""
        targets = np.asarray(targets, np.float64)
        poses = [p.source.object_poses for p in self.parsed]
        for target in targets[start:]:
            yield generate_bimanual_one(self.parsed[nearest_source(target, poses)], target)
