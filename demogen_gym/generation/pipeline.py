"""The whole generation: parse each source once, then adapt and synthesise the targets in batches.

Target ``i`` of a run with seed ``S`` is planned with the seed :func:`target_seed` ``(S, i)``,
so a run resumed at target ``i`` (``generate_batch(..., start=i)``, what
``scripts/generate.py`` does) plans exactly what an uninterrupted run does. Where the config
allows it (interpolated motions of the source's length, no camera-aware visibility), the
targets of one source are adapted and synthesised together
(:func:`~.action_adaptation.adapt_actions_batch`,
:func:`~.observation_synthesis.synthesize_observations_batch`), with the same arrays as
:func:`generate_one`, bit for bit; other configs go target by target.

Example:
    >>> demos = generate([source], targets, GenerationConfig(parse_threshold=0.05))  # doctest: +SKIP
    >>> demos[0].actions.shape  # doctest: +SKIP
    (44, 8)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.data import keys
from demogen_gym.data.layout import Layout
from demogen_gym.exceptions import PlanningError
from demogen_gym.generation.action_adaptation import (
    AdaptedActions,
    adapt_actions,
    adapt_actions_batch,
    batchable,
    object_transforms,
)
from demogen_gym.generation.adr import AdrConfig, disturb_demo
from demogen_gym.generation.arm_identification import ArmPredictor
from demogen_gym.generation.motion_planning import Obstacles, source_body_points
from demogen_gym.generation.observation_synthesis import (
    EE_ORIENTATIONS,
    SourceAnalysis,
    analyse_source,
    synthesize_observations,
    synthesize_observations_batch,
    synthesize_proprio,
)
from demogen_gym.generation.obstacles import fuse_obstacle_points, visible_points
from demogen_gym.generation.parsing import describe_segments, parse_segments
from demogen_gym.generation.source import GeneratedDemo, GenerationError, Segment, SourceDemo
from demogen_gym.generation.target_configurations import nearest_source
from demogen_gym.generation.visibility import VISIBILITY_MODES
from demogen_gym.geometry.pose import pose_to_matrix, quat_conjugate, quat_multiply

__all__ = [
    "Adaptation",
    "DemoGenerator",
    "SingleArmGenerator",
    "GenerationConfig",
    "ParsedSource",
    "parse_source",
    "config_for_dataset",
    "generate",
    "generate_batch",
    "generate_one",
    "target_seed",
    "BATCH_TARGETS",
]

BATCH_TARGETS = 32
"""Targets synthesised together: large enough that the per-call numpy overheads vanish
(~2 ms per call at 1), small enough that a block of 1024-point clouds stays ~50 MB."""


@dataclass(frozen=True)
class GenerationConfig:
    """Every knob of the generation.

    Attributes:
        parse_threshold: EE-to-object distance (m) of a skill; one value or one per object.
        parse_metric: ``"centre"`` or ``"nearest"`` (see :func:`~.parsing.parse_segments`).
        manual_segments: per object ``(start, end)`` skill frames, overriding the parse.
        motion_length: ``"source"`` (keep frame counts) or ``"speed"`` (source speed).
        obstacles: plan motions with RRT-Connect around these.
        planning_bounds: RRT-Connect position search box.
        seed: planner seed.
        tracking_lag: steps the source arm trails its targets by, which observation
            synthesis compensates; None estimates it from the source, 0 is the paper's
            synthesis (an arm exactly at its targets).
        visibility: ``"none"`` keeps every moved point (the paper's segment-and-transform);
            ``"camera"`` removes the points the moved scene hides from the source's camera
            (:mod:`~.visibility`) and refills their slots from what stays visible.
        settle_steps: frames each re-planned motion into a skill holds its end pose, so that
            an arm trailing its targets arrives before the skill's contact starts (0: the
            paper, no hold).
        skill_lead: source commands before each skill that move rigidly with its object:
            the parse follows the observed EE, and the commands that bring the trailing arm
            into the skill come earlier. None takes the source's tracking lag, 0 starts at
            the parse's boundary (the paper).
        ee_orientation: ``"source"`` turns the source's observed EE orientation by the change
            (the paper); ``"response"`` observes the targets' orientation with the source's
            mean offset, leaving out the source's own wobble
            (:mod:`~.observation_synthesis`).
        adr: disturbance resistance (:mod:`~.adr`): every demo of :func:`generate_batch` is
            disturbed this way; None generates plain demos.
        arm: an arm model (:class:`~.arm_identification.ArmPredictor`): an identified arm
            (:mod:`~.arm_identification`, fitted by ``scripts/identify_arm.py``) or the
            robot's simulated arm (:class:`~demogen_gym.robots.arm_simulation.SimulatedArm`): the
            synthetic EE pose is its prediction from the new targets instead of the
            source-fitted response, and the robot's points follow it; None (the default)
            needs neither a calibration run nor a model of the robot.
    """

    parse_threshold: float | tuple[float, ...] = 0.05
    parse_metric: str = "centre"
    manual_segments: tuple[tuple[int, int], ...] | None = None
    motion_length: Literal["source", "speed"] = "source"
    obstacles: Obstacles | None = None
    planning_bounds: tuple[tuple[float, float, float], tuple[float, float, float]] = ((-0.6, 0.3, 0.0), (0.6, 1.1, 0.6))
    seed: int = 0
    tracking_lag: int | None = None
    visibility: str = "none"
    settle_steps: int = 10
    skill_lead: int | None = None
    adr: AdrConfig | None = None
    ee_orientation: str = "source"
    arm: ArmPredictor | None = None

    def __post_init__(self) -> None:
        if self.ee_orientation not in EE_ORIENTATIONS:
            raise ValueError(f"ee_orientation must be one of {list(EE_ORIENTATIONS)}, got {self.ee_orientation!r}")
        if self.arm is not None and self.ee_orientation != "source":
            raise ValueError(
                f"an arm model and ee_orientation={self.ee_orientation!r} both set the synthetic EE orientation"
            )
        if self.visibility not in VISIBILITY_MODES:
            raise ValueError(f"visibility must be one of {VISIBILITY_MODES}, got {self.visibility!r}")
        if self.motion_length not in ("source", "speed"):
            raise ValueError(f"motion_length must be 'source' or 'speed', got {self.motion_length!r}")
        if self.tracking_lag is not None and self.tracking_lag < 0:
            raise ValueError(f"tracking_lag must be None or a non-negative number of steps, got {self.tracking_lag}")
        if isinstance(self.settle_steps, bool) or not isinstance(self.settle_steps, int) or self.settle_steps < 0:
            raise ValueError(f"settle_steps must be a non-negative integer, got {self.settle_steps!r}")
        if self.skill_lead is not None and (
            isinstance(self.skill_lead, bool) or not isinstance(self.skill_lead, int) or self.skill_lead < 0
        ):
            raise ValueError(f"skill_lead must be None or a non-negative integer, got {self.skill_lead!r}")


@dataclass(frozen=True)
class ParsedSource:
    """A source with its parse and synthesis analysis (computed once, used per target)."""

    source: SourceDemo
    segments: tuple[Segment, ...]
    analysis: SourceAnalysis


def parse_source(source: SourceDemo, config: GenerationConfig) -> ParsedSource:
    """Parse a source and precompute what synthesis needs."""
    segments = parse_segments(source, config.parse_threshold, config.manual_segments, metric=config.parse_metric)
    if not any(s.kind == "skill" for s in segments):
        raise GenerationError("the parse finds no skill segment")
    return ParsedSource(
        source, segments, analyse_source(source, segments, config.tracking_lag, config.ee_orientation, config.arm)
    )


Adaptation = Callable[[NDArray[np.float64], Sequence[Segment], NDArray[np.float64], Layout], AdaptedActions]
"""An adaptation rule ``(actions, segments, object changes, layout) -> AdaptedActions`` in place of
re-planning, e.g. :func:`~.action_adaptation.follow_source_motions`."""


def generate_one(
    parsed: ParsedSource, target: ArrayLike, config: GenerationConfig, adapt: Adaptation | None = None
) -> GeneratedDemo:
    """One generated demo of ``parsed`` for the ``(K, 7)`` object configuration ``target``.

    Args:
        parsed: the parsed source.
        target: the object configuration.
        config: the generation config.
        adapt: how the actions follow the object changes; None re-plans the motions as ``config``
            says (the paper's, with its timing rules). Each arm of a bimanual source passes
            :func:`~.action_adaptation.follow_source_motions`, which keeps the source's timeline
            so that the two arms stay in step (:mod:`~.bimanual`); ``config``'s planning fields
            are then not read.

    Raises:
        GenerationError: for a target of the wrong shape, camera-aware visibility without the
            source's camera, or ``adapt`` with obstacles (a rule of its own plans around none).
    """
    source = parsed.source
    if config.visibility == "camera" and source.camera is None:
        raise GenerationError(
            f"visibility='camera' needs the source's camera, and source episode {source.index} has none "
            "(its dataset stores no valid camera intrinsics/extrinsics/resolution)"
        )
    target = np.asarray(target, float)
    if target.shape != source.object_poses.shape:
        raise GenerationError(f"target must be (K={len(source.object_names)}, 7), got {target.shape}")
    obstacles = config.obstacles
    if obstacles is not None and adapt is not None:
        raise GenerationError("an adaptation rule of its own plans no motion around obstacles: leave obstacles unset")
    if obstacles is not None and obstacles.body is None:
        # The planner keeps the hand and the grasped objects clear, not only the EE point.
        obstacles = replace(obstacles, body=source_body_points(source, parsed.segments, parsed.analysis.lag))
    transforms = object_transforms(source.object_poses, target)
    if adapt is None:
        # q' ⊗ q^-1: the object changes' rotations without a matrix -> quaternion conversion.
        transform_quats = quat_multiply(target[:, 3:], quat_conjugate(source.object_poses[:, 3:]))
        adapted = _plan(parsed, transforms, transform_quats, config, obstacles)
    else:
        adapted = adapt(source.actions, parsed.segments, transforms, source.action_layout)
    agent, clouds, stages = synthesize_observations(
        source,
        parsed.analysis,
        adapted.actions,
        adapted.source_frame,
        transforms,
        adapted.matrices,
        segments=adapted.segments,
        camera=source.camera if config.visibility == "camera" else None,
    )
    if obstacles is not None and obstacles.insert_points and obstacles.boxes:
        clouds = fuse_obstacle_points(clouds, _obstacle_view(source, obstacles), source.camera)
    return GeneratedDemo(
        actions=adapted.actions.astype(np.float32),
        agent_pos=agent,
        point_clouds=clouds,
        target_poses=target,
        source_index=source.index,
        segments=adapted.segments,
        stages=stages,
        source_frame=adapted.source_frame,
    )


def _plan(
    parsed: ParsedSource,
    transforms: NDArray[np.float64],
    transform_quats: NDArray[np.float64],
    config: GenerationConfig,
    obstacles: Obstacles | None,
) -> AdaptedActions:
    """The adapted actions of one target; around obstacles, the plan whose *tracked* hand keeps clearest.

    The arm trails its commands and cuts a plan's corners (measured on PickCube: a plan 20.8 mm
    clear left the tracked left finger touching the cylinder, in 1 of 300 demos). A grown
    clearance would swallow the motions' fixed start and end poses, so further RRT-Connect
    draws are tried (up to :data:`_CLEARANCE_TRIES`) until the EE the synthesis predicts keeps
    half the clearance; the clearest plan is kept. Only the proprio is predicted per plan.
    """
    source = parsed.source
    best: tuple[float, AdaptedActions] | None = None
    for attempt in range(_CLEARANCE_TRIES if obstacles is not None else 1):
        try:
            adapted = adapt_actions(
                source.actions,
                parsed.segments,
                transforms,
                config.motion_length,
                obstacles,
                config.planning_bounds,
                config.seed + _RETRY_SEED * attempt,
                source_matrices=parsed.analysis.ee_source,
                transform_quats=transform_quats,
                settle=config.settle_steps,
                lead=parsed.analysis.lag if config.skill_lead is None else config.skill_lead,
                layout=source.action_layout,
            )
        except PlanningError:
            if attempt == 0:
                raise
            continue
        if obstacles is None:
            return adapted
        agent = synthesize_proprio(source, parsed.analysis, adapted.actions, adapted.source_frame, adapted.matrices)
        gap = _tracked_gap(obstacles, agent, adapted.segments, source)
        if best is None or gap > best[0]:
            best = (gap, adapted)
        if gap >= obstacles.clearance / 2:
            break
    assert best is not None  # attempt 0 either planned or raised
    return best[1]


_CLEARANCE_TRIES = 4
"""Plans per demo at most (other planner seeds) until the tracked hand keeps half the clearance."""
_RETRY_SEED = 7919
"""Planner seed step between those tries (a prime: no overlap with the per-motion seed offsets)."""


def _tracked_gap(
    obstacles: Obstacles, agent: NDArray[np.floating], segments: Sequence[Segment], source: SourceDemo
) -> float:
    """Smallest distance of the hand body to the obstacles over the motions, along the *tracked* EE.

    ``agent`` is the synthesised proprio: the EE as the arm's tracking response predicts it
    from the commands (the sim's EE, not the planned one). Skills are not re-planned, only
    moved with their object, so only motion frames count.
    """
    motion = np.zeros(len(agent), bool)
    for sg in segments:
        motion[sg.start : sg.end] |= sg.kind == "motion"
    if not motion.any():
        return float("inf")
    poses = np.asarray(agent, float)[motion, source.agent_pos_layout.pose_parts[0].slice]
    return float(obstacles.pose_distance(pose_to_matrix(poses)).min())


def _obstacle_view(source: SourceDemo, obstacles: Obstacles) -> NDArray[np.float32]:
    """The obstacles' points as the source's camera sees them (what ``insert_points`` fuses)."""
    if source.camera is None:
        raise GenerationError(
            f"obstacles.insert_points needs the source's camera, and source episode {source.index} has none "
            "(its dataset stores no valid camera intrinsics/extrinsics/resolution)"
        )
    return visible_points(obstacles.boxes, source.camera, obstacles.crop)


def target_seed(seed: int, index: int) -> int:
    """The planner seed of target ``index`` of a run seeded ``seed`` (distinct per target and run)."""
    return seed * 100_003 + index


def batched_config(config: GenerationConfig) -> bool:
    """Whether ``config`` lets the targets of one source go through the batched path."""
    return config.obstacles is None and config.motion_length == "source" and config.visibility == "none"


def _check_target(parsed: ParsedSource, target: NDArray[np.float64]) -> None:
    source = parsed.source
    if target.shape != source.object_poses.shape:
        raise GenerationError(f"target must be (K={len(source.object_names)}, 7), got {target.shape}")


def _generate_together(
    parsed: ParsedSource, targets: NDArray[np.float64], config: GenerationConfig
) -> list[GeneratedDemo | None]:
    """The batched path for ``targets`` ``(M, K, 7)`` of one source; None where a target is not batchable."""
    source = parsed.source
    transforms = object_transforms(source.object_poses, targets)
    ok = batchable(parsed.segments, transforms)
    demos: list[GeneratedDemo | None] = [None] * len(targets)
    if not ok.any():
        return demos
    idx = np.flatnonzero(ok)
    targets, transforms = targets[idx], transforms[idx]
    quats = quat_multiply(targets[..., 3:], quat_conjugate(source.object_poses[:, 3:]))
    adapted = adapt_actions_batch(
        source.actions,
        parsed.segments,
        transforms,
        parsed.analysis.ee_source,
        quats,
        settle=config.settle_steps,
        lead=parsed.analysis.lag if config.skill_lead is None else config.skill_lead,
        layout=source.action_layout,
    )
    agent, clouds, stages = synthesize_observations_batch(
        source,
        parsed.analysis,
        adapted.actions,
        adapted.source_frame,
        transforms,
        adapted.matrices,
        segments=adapted.segments,
    )
    actions = adapted.actions.astype(np.float32)
    for j, m in enumerate(idx):
        demos[m] = GeneratedDemo(
            actions=actions[j],
            agent_pos=agent[j],
            point_clouds=clouds[j],
            target_poses=targets[j],
            source_index=source.index,
            segments=adapted.segments,
            stages=stages,
            source_frame=adapted.source_frame,
        )
    return demos


def generate_batch(
    parsed: Sequence[ParsedSource],
    targets: ArrayLike,
    config: GenerationConfig,
    start: int = 0,
    block: int = BATCH_TARGETS,
) -> Iterator[GeneratedDemo]:
    """The demos of targets ``start, start + 1, ...`` of ``targets`` ``(M, K, 7)``, in order.

    Each target is adapted from the parsed source nearest to it, with the planner seed
    :func:`target_seed` ``(config.seed, i)``: the demo of target ``i`` does not depend on
    ``start`` or ``block``. Targets are generated ``block`` at a time (batched where
    :func:`batched_config` allows) and yielded as they are ready.

    Raises:
        GenerationError: for no sources, or a target of the wrong shape.
    """
    if not parsed:
        raise GenerationError("no source demo given")
    if block <= 0:
        raise ValueError(f"block must be positive, got {block}")
    targets = np.asarray(targets, float)
    poses = [p.source.object_poses for p in parsed]
    together = batched_config(config)
    for lo in range(start, len(targets), block):
        hi = min(lo + block, len(targets))
        nearest = [nearest_source(t, poses) for t in targets[lo:hi]]
        demos: list[GeneratedDemo | None] = [None] * (hi - lo)
        if together:
            for j, p in enumerate(parsed):
                mine = [m for m, n in enumerate(nearest) if n == j]
                if not mine:
                    continue
                for t in targets[lo:hi][mine]:
                    _check_target(p, t)
                for m, demo in zip(mine, _generate_together(p, targets[lo:hi][mine], config), strict=True):
                    demos[m] = demo
        for m, demo in enumerate(demos):
            i = lo + m
            one = replace(config, seed=target_seed(config.seed, i), adr=None)
            demo = demo if demo is not None else generate_one(parsed[nearest[m]], targets[i], one)
            yield demo if config.adr is None else _disturbed(parsed[nearest[m]], demo, one, config.adr)


def _disturbed(parsed: ParsedSource, demo: GeneratedDemo, config: GenerationConfig, adr: AdrConfig) -> GeneratedDemo:
    """``demo`` disturbed by :func:`~.adr.disturb_demo`, its draws seeded by the target's planner seed."""
    source = parsed.source
    return disturb_demo(
        source,
        parsed.segments,
        parsed.analysis,
        demo,
        lambda target: generate_one(parsed, target, config),
        adr,
        np.random.default_rng([config.seed, 0xAD7]),
        settle=config.settle_steps,
        lead=parsed.analysis.lag if config.skill_lead is None else config.skill_lead,
        camera=source.camera if config.visibility == "camera" else None,
    )


class DemoGenerator(Protocol):
    """What a generation run needs of a layout's generator: ``generate.py`` drives every layout through it.

    :class:`SingleArmGenerator` is the single-arm core; the two-arm one
    (:class:`~.bimanual.BimanualGenerator`) runs each arm through the same core.
    """

    def describe(self) -> str:
        """The parse of each source, as the run prints it before generating."""
        ...

    def demos(self, targets: ArrayLike, start: int = 0) -> Iterator[GeneratedDemo]:
        """The demos of ``targets[start:]``, in order."""
        ...


@dataclass(frozen=True)
class SingleArmGenerator:
    """The single-arm core as a :class:`DemoGenerator`: parsed sources and the config, :func:`generate_batch` per call.

    Attributes:
        parsed: each source parsed and analysed (:func:`parse_source`).
        config: the generation config.
    """

    parsed: tuple[ParsedSource, ...]
    config: GenerationConfig

    def describe(self) -> str:
        """Each source's segments and tracking lag."""
        lines = []
        for p in self.parsed:
            names = p.source.object_names
            lines.append(f"parse of source episode {p.source.index}:\n{describe_segments(p.segments, names)}")
            lines.append(f"tracking lag of source episode {p.source.index}: {p.analysis.lag} steps")
        return "\n".join(lines)

    def demos(self, targets: ArrayLike, start: int = 0) -> Iterator[GeneratedDemo]:
        """The demos of ``targets[start:]`` (:func:`generate_batch`)."""
        return generate_batch(self.parsed, targets, self.config, start=start)


def config_for_dataset(ds: Any, **fields: Any) -> GenerationConfig:
    """A :class:`GenerationConfig` with the parse a source dataset states, other fields as given.

    The dataset's ``parse_distance`` and ``parse_metric`` attributes (what the collector or the
    driver recording stored, as ``scripts/generate.py`` reads them) unless ``fields`` sets them.
    """
    parse = {
        "parse_threshold": float(ds.attrs.get(keys.ATTR_PARSE_DISTANCE, GenerationConfig.parse_threshold)),
        "parse_metric": str(ds.attrs.get(keys.ATTR_PARSE_METRIC, GenerationConfig.parse_metric)),
    }
    return GenerationConfig(**{**parse, **fields})


def generate(
    sources: SourceDemo | Sequence[SourceDemo] | Any, targets: ArrayLike, config: GenerationConfig | None = None
) -> list[GeneratedDemo]:
    """Generated demos for each ``(K, 7)`` target of ``targets`` ``(M, K, 7)``.

    With several sources, each target is adapted from the source whose initial object
    configuration is nearest. Target ``i`` is planned with the seed
    :func:`target_seed` ``(config.seed, i)``, as ``scripts/generate.py --seed`` does.

    Args:
        sources: source demos, or a source dataset (a loaded
            :class:`~demogen_gym.data.dataset.DemoDataset`): its every episode.
        targets: the object configurations.
        config: the generation config; None: the defaults, with a dataset's stated parse
            (:func:`config_for_dataset`).

    Returns:
        The demos, each owning its arrays (:meth:`~.source.GeneratedDemo.owned`); write them
        as ``scripts/generate.py`` does with :func:`~.dataset_io.save_demos`.
    """
    if hasattr(sources, "attrs") and hasattr(sources, "episode"):  # a dataset
        from demogen_gym.generation.dataset_io import sources_from_dataset  # it imports this module

        config = config or config_for_dataset(sources)
        sources = sources_from_dataset(sources)
    config = config or GenerationConfig()
    sources = [sources] if isinstance(sources, SourceDemo) else list(sources)
    if not sources:
        raise GenerationError("no source demo given")
    parsed = [parse_source(s, config) for s in sources]
    return [demo.owned() for demo in generate_batch(parsed, targets, config)]
