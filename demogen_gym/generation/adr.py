"""Disturbance resistance (ADR): generated demos in which the object is displaced mid-approach.

The paper's strategy: at chosen time steps the object of the first skill is displaced to a
nearby spot; the EE first holds still, then re-approaches the displaced object and
continues the skill adapted to the new pose. A policy trained on such demos has seen how to
recover, and resists repeated disturbances.

A disturbed demo is built from the undisturbed ones of the generation core, one per
configuration the object passes through:

1. the demo for the episode's target configuration, up to the disturbance frame ``f``
   (the object is still where it was);
2. ``hold_steps`` repetitions of the command before ``f`` (the EE holds still);
3. a motion interpolated (lerp + slerp) from that pose to the pose at which the demo for the
   *displaced* configuration ends its approach (the pose it settles at before the skill's
   lead-in), at the source approach's speed — rising straight up first when the EE is below
   that pose (displaced during the skill's descent, or out of the closed gripper), the
   gripper commanded as that demo's approach has it (open: a grasp the object was taken out
   of is released as the EE rises);
4. the rest of that demo: its settle hold, the skill's lead-in, the skill adapted to the new
   pose, and everything after it.

Where a disturbance may fall is ``span``: ``"reach"`` (the default) from the approach's start
up to the grasp (the frame the gripper closes); ``"skill"`` on through the first skill, so the
object may also be taken out of the closed gripper, on the table or lifted, and put down on the
table nearby: the demo then shows the EE let go, rise and grasp again. Evaluation's
``--disturb`` moves the object at any moment, held or not, which a ``"reach"``-only policy
has never seen. Measured on PickCube (DP3, quick budget, one seed; benchmarks/RESULTS.md), the
protocol still found the cube on the table at 50 of 50 disturbances, and ``"skill"`` data
scored below ``"reach"`` data under it (20 % vs 37 %): ``"reach"`` stays the default.

Repeated disturbances (``disturbances > 1``) are drawn inside the re-approach of the
previous one (step 3) and, with ``span = "skill"``, the skill after it, so each finds the EE
moving towards the object or holding it. Observations are
synthesised for the whole composed action sequence (the arm's tracking response sees the
hold and the re-approach as the sim will) once per object configuration, and each frame
takes the cloud of the configuration in force at it: from frame ``f`` on, the object's
points are at its new pose.

A disturbance is stored as ``(frame, object index, new pose)``: observation ``frame`` is
the first to show the object at its new pose. To re-create it in a simulator, move the
object (``env.unwrapped.move_object``) after observation ``frame - 1`` is taken and before
action ``frame - 1`` is executed (``validate.py`` does).

Example:
    >>> cfg = AdrConfig(disturbances=2, radius=0.05, hold_steps=5)
    >>> cfg.window
    (0.2, 0.8)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from demogen_gym.exceptions import ConfigError, GenerationError, WorkspaceError
from demogen_gym.generation.action_adaptation import object_transforms
from demogen_gym.generation.motion_planning import interpolate_pose_vectors
from demogen_gym.generation.observation_synthesis import SourceAnalysis, synthesize_observations
from demogen_gym.generation.source import GeneratedDemo, Segment, SourceDemo
from demogen_gym.geometry.workspace import Workspace

__all__ = ["AdrConfig", "adr_config_from_table", "disturb_demo", "disturbance_rows", "ADR_KEYS", "DISTURBANCE_DIM"]

ADR_KEYS = ("disturbances", "radius", "times", "window", "hold_steps", "span")
"""The keys of the generation config's ``[adr]`` table."""
SPANS = ("reach", "skill")
"""Where disturbances may fall: up to the grasp, or on through the first skill (see the module docstring)."""
DISTURBANCE_DIM = 9
"""A disturbance of one demo: ``[frame, object index, x, y, z, qw, qx, qy, qz]``."""
_POSE = slice(0, 7)
_MAX_TRIES = 200
_MIN_REAPPROACH = 3
"""Fewest frames of a re-approach: even a tiny displacement is reached by a motion, not a jump."""
_FINGER_CLEARANCE = 0.015
"""Gap (m) beyond the object's footprint radius between the EE and an object taken out of the
closed gripper: measured on PickCube, a cube put down 3 cm from the closed fingers (its radius
0.03 m) caught on one and was dragged up as the EE rose, in 1 of 4 demos."""


@dataclass(frozen=True)
class AdrConfig:
    """The ``[adr]`` table of the generation config.

    Attributes:
        disturbances: displacements per demo (>= 1).
        radius: largest displacement (m) in x-y; each is drawn with a length uniform in
            ``[radius / 2, radius]`` and a uniform direction, within the generation range
            and clear of the other objects.
        times: the disturbance frames, one per disturbance, increasing; frame ``times[0]``
            must fall in the undisturbed demo's span and ``times[d]`` in the span after
            disturbance ``d - 1`` (its re-approach, and the skill with ``span = "skill"``;
            frames of the composed demo). None draws them in ``window``.
        window: ``(lo, hi)`` fractions of the span (the approach, then each re-approach, up
            to the grasp or through the skill) within which a disturbance frame is drawn
            uniformly.
        hold_steps: frames the EE holds still after each disturbance before re-approaching.
        span: ``"reach"``: disturbances up to the grasp; ``"skill"``: on through the first
            skill, the object also taken out of the gripper (see the module docstring).
        workspace: the range displaced poses must stay in, clear of the other objects (the
            dataset's generation range; ``generate.py`` sets it); None accepts any spot.
    """

    disturbances: int = 1
    radius: float = 0.05
    times: tuple[int, ...] | None = None
    window: tuple[float, float] = (0.2, 0.8)
    hold_steps: int = 5
    span: str = "reach"
    workspace: Workspace | None = None

    def __post_init__(self) -> None:
        if isinstance(self.disturbances, bool) or not isinstance(self.disturbances, int) or self.disturbances < 1:
            raise ConfigError(f"adr.disturbances must be a positive integer, got {self.disturbances!r}")
        if isinstance(self.radius, bool) or not isinstance(self.radius, int | float) or not 0 < self.radius < 1:
            raise ConfigError(f"adr.radius must be a number of metres in (0, 1), got {self.radius!r}")
        if isinstance(self.hold_steps, bool) or not isinstance(self.hold_steps, int) or self.hold_steps < 0:
            raise ConfigError(f"adr.hold_steps must be a non-negative integer, got {self.hold_steps!r}")
        if self.span not in SPANS:
            raise ConfigError(f"adr.span must be one of {list(SPANS)}, got {self.span!r}")
        lo, hi = _pair(self.window)
        if not 0 <= lo < hi <= 1:
            raise ConfigError(f"adr.window must be [lo, hi] with 0 <= lo < hi <= 1, got {list(self.window)}")
        if self.times is not None:
            t = list(self.times)
            if (
                len(t) != self.disturbances
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in t)
                or any(b <= a for a, b in zip(t, t[1:], strict=False))
            ):
                raise ConfigError(
                    f"adr.times must be {self.disturbances} increasing frame numbers >= 1 "
                    f"(one per disturbance), got {t}"
                )


def _pair(v: Any) -> tuple[float, float]:
    if not isinstance(v, list | tuple) or len(v) != 2 or not all(isinstance(x, int | float) for x in v):
        raise ConfigError(f"adr.window must be [lo, hi] with 0 <= lo < hi <= 1, got {v!r}")
    return float(v[0]), float(v[1])


def adr_config_from_table(table: Mapping[str, Any], workspace: Workspace | None = None) -> AdrConfig:
    """The :class:`AdrConfig` of a config file's ``[adr]`` table.

    Raises:
        ConfigError: for an unknown key or a bad value, naming it and what is allowed.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"adr must be a table with keys {list(ADR_KEYS)}, got {table!r}")
    unknown = sorted(set(table) - set(ADR_KEYS))
    if unknown:
        raise ConfigError(f"unknown adr keys {unknown}; allowed: {list(ADR_KEYS)}")
    if "times" in table and "window" in table:
        raise ConfigError("adr: give either times or window, not both")
    kwargs: dict[str, Any] = {k: table[k] for k in ("disturbances", "radius", "hold_steps", "span") if k in table}
    if "window" in table:
        kwargs["window"] = _pair(table["window"])
    if "times" in table:
        if not isinstance(table["times"], list | tuple):
            raise ConfigError(f"adr.times must be a list of frame numbers, got {table['times']!r}")
        kwargs["times"] = tuple(table["times"])
    return AdrConfig(**kwargs, workspace=workspace)


def _first_skill(segments: Sequence[Segment]) -> int:
    """Index of the first skill segment, which must follow one motion (the approach)."""
    skills = [i for i, s in enumerate(segments) if s.kind == "skill"]
    if not skills or skills[0] != 1 or segments[0].kind != "motion":
        raise GenerationError(
            "ADR needs a parse that starts with an approach motion followed by a skill, got "
            f"{[(s.kind, s.start, s.end) for s in segments]}"
        )
    return skills[0]


def _approach_end(demo: GeneratedDemo, source_segments: Sequence[Segment], settle: int, lead: int) -> int:
    """First frame of ``demo`` after its re-planned approach: where it holds, then leads into the skill.

    ``demo``'s object must have moved from the source's pose (a displaced one always has):
    otherwise the source's approach is copied, without a settle hold.
    """
    k = min(lead, source_segments[0].length - 1)
    return demo.segments[0].end - k - settle


def _reach_end(actions: NDArray[Any], skill: Segment) -> int:
    """The frame at which the gripper closes in ``skill`` (its start if it never does)."""
    closes = np.flatnonzero(np.asarray(actions[skill.start : skill.end, _POSE.stop]) > 0)
    return skill.start + int(closes[0]) if len(closes) else skill.start


def _span_end(actions: NDArray[Any], skill: Segment, span: str) -> int:
    """The last frame a disturbance may fall on: the grasp (``"reach"``) or the skill's last frame."""
    return _reach_end(actions, skill) if span == "reach" else max(skill.start, skill.end - 1)


def _reapproach(held: NDArray[np.float64], goal: NDArray[np.float64], speed: float) -> NDArray[np.float64]:
    """Commands strictly between ``held`` and ``goal``: lerp + slerp at ``speed`` m per command.

    From below the goal's height (a disturbance during the skill's descent) the EE first rises
    straight up to it: a diagonal from there sweeps the open fingers through where the object
    was and, measured on PickCube, pushed the displaced cube away in 3 of 300 demos.
    Everything but the pose (the gripper) is commanded as at ``goal`` from the first command
    on: a gripper closed on the object that was taken away opens as the EE rises.
    """
    waypoints = [held[_POSE]]
    if held[2] < goal[2] - 1e-3:
        waypoints.append(np.concatenate([held[:2], goal[2:3], held[3:7]]))
    waypoints.append(goal[_POSE])
    parts = []
    for i, (a, b) in enumerate(zip(waypoints, waypoints[1:], strict=False)):
        dist = float(np.linalg.norm(b[:3] - a[:3]))
        m = max(_MIN_REAPPROACH, int(np.ceil(dist / speed)) if speed > 1e-6 else _MIN_REAPPROACH)
        last = i == len(waypoints) - 2
        # Every piece but the last ends on its waypoint; the last stops short of the goal,
        # which the next demo's commands start with.
        alphas = (np.arange(m) + 1) / (m + 1) if last else (np.arange(m) + 1) / m
        parts.append(interpolate_pose_vectors(a, b, alphas))
    out = np.repeat(goal[None], sum(len(p) for p in parts), axis=0)
    out[:, _POSE] = np.concatenate(parts)
    return out


def _displace(
    target: NDArray[np.float64],
    obj: int,
    names: Sequence[str],
    cfg: AdrConfig,
    rng: np.random.Generator,
    clear_of: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """``target`` with object ``obj`` moved by a random x-y displacement of ``[r/2, r]``.

    With ``clear_of`` (the x-y of a closed gripper the object is taken out of) and a known
    range, the new spot also keeps the object's footprint and :data:`_FINGER_CLEARANCE` away
    from it.
    """
    for _ in range(_MAX_TRIES):
        angle = rng.uniform(0.0, 2 * np.pi)
        dist = rng.uniform(cfg.radius / 2, cfg.radius)
        new = target.copy()
        new[obj, :2] += dist * np.array([np.cos(angle), np.sin(angle)])
        poses = dict(zip(names, new, strict=True))
        if cfg.workspace is None:  # no range known (library use without a dataset): any spot
            return new
        if clear_of is not None:
            gap = cfg.workspace.range_of(names[obj]).radius + _FINGER_CLEARANCE
            if np.linalg.norm(new[obj, :2] - clear_of[:2]) < gap:
                continue
        try:
            cfg.workspace.validate(poses)
        except WorkspaceError:
            continue
        return new
    raise GenerationError(
        f"ADR: found no displacement of object {names[obj]!r} from {np.round(target[obj, :2], 4).tolist()} "
        f"within radius {cfg.radius} m that stays in the generation range"
        + ("" if clear_of is None else " and clear of the closed gripper")
        + f", in {_MAX_TRIES} tries"
    )


def disturb_demo(
    source: SourceDemo,
    segments: Sequence[Segment],
    analysis: SourceAnalysis,
    demo: GeneratedDemo,
    make_demo: Callable[[NDArray[np.float64]], GeneratedDemo],
    cfg: AdrConfig,
    rng: np.random.Generator,
    settle: int,
    lead: int,
    camera: Any = None,
) -> GeneratedDemo:
    """The disturbed version of ``demo`` (see the module docstring).

    Args:
        source: the source demo ``demo`` was adapted from.
        segments: the source's parse.
        analysis: the source's synthesis analysis.
        demo: the undisturbed demo of the episode's target configuration.
        make_demo: the generation core for one ``(K, 7)`` configuration (same config as ``demo``).
        cfg: the ADR settings.
        rng: draws the frames (without ``cfg.times``) and displacements.
        settle: the generation config's settle steps (``demo``'s hold before the lead-in).
        lead: the skill lead-in used for ``demo`` (in source commands).
        camera: camera-aware synthesis's camera, or None.

    Returns:
        The composed demo, with ``disturbances`` ``(D, 9)`` rows ``[frame, object, pose]`` and
        ``target_poses`` the configuration it starts from.

    Raises:
        GenerationError: for a parse without an approach before the first skill, a frame of
            ``cfg.times`` outside the approach it must fall in, or no valid displacement.
    """
    layout = getattr(source, "action_layout", None)
    poses = [] if layout is None else [part for part in layout.parts if part.kind == "ee_pose"]
    if layout is not None and (len(poses) != 1 or poses[0].start != 0):
        raise GenerationError(f"ADR supports one-arm action layouts (EE pose first), got {layout.name!r}")
    si = _first_skill(segments)
    obj = int(segments[si].obj)
    target = np.asarray(demo.target_poses, float)
    approach_src = segments[0]
    # Source speed of the approach (m per command): the re-approach moves as fast.
    src_motion = source.actions[approach_src.start : approach_src.end + 1, :3]
    speed = float(np.linalg.norm(np.diff(src_motion, axis=0), axis=1).mean()) if len(src_motion) > 1 else 0.0
    actions = np.asarray(demo.actions, np.float64)
    frames = np.asarray(demo.source_frame, np.int64)
    segs = list(demo.segments)
    # A disturbance may come anywhere in the span: from the approach's start up to the grasp,
    # or through the first skill.
    lo, hi = segs[0].start, _span_end(demo.actions, segs[si], cfg.span)
    phases: list[tuple[int, NDArray[np.float64]]] = [(0, target)]
    rows = []
    current = target
    for d in range(cfg.disturbances):
        if cfg.times is not None:
            f = int(cfg.times[d])
            if not lo < f <= hi:
                raise GenerationError(
                    f"adr.times[{d}] = {f} is outside the {'reach' if d == 0 else 're-approach'} "
                    f"frames ({lo}, {hi}] of this demo (the approach up to "
                    f"{'the grasp' if cfg.span == 'reach' else 'the end of the first skill'})"
                )
        else:
            a = lo + int(np.floor(cfg.window[0] * (hi - lo)))
            b = lo + int(np.ceil(cfg.window[1] * (hi - lo)))
            f = min(int(rng.integers(max(a, lo + 1), max(b, lo + 1) + 1)), hi)
        held = actions[f - 1]
        closed = held[_POSE.stop] > 0  # taken out of the closed gripper (span "skill")
        current = _displace(current, obj, source.object_names, cfg, rng, clear_of=held[:2] if closed else None)
        nxt = make_demo(current)
        nxt_entry = _approach_end(nxt, segments, settle, lead)
        goal = np.asarray(nxt.actions[nxt_entry], np.float64)
        reapproach = _reapproach(held, goal, speed)
        m = len(reapproach)
        hold = np.repeat(held[None], cfg.hold_steps, axis=0)
        # The robot's points come from source approach frames (object at rest, gripper open,
        # to-do: the object's points follow its new pose): the held frame, or the approach's
        # last when the hold is inside the skill, then on towards where the next demo's
        # approach ends. A skill frame would not do: its object points sit in the gripper,
        # where the object no longer is. So a hold with the gripper closed (span "skill")
        # shows it open, for those hold_steps frames.
        src_held = min(int(frames[f - 1]), approach_src.end - 1)
        src_hold = np.full(cfg.hold_steps, src_held)
        src_re = np.round(np.linspace(src_held, nxt.source_frame[nxt_entry], m + 2)[1:-1]).astype(np.int64)
        start_tail = f + cfg.hold_steps + m
        shift = start_tail - nxt_entry
        actions = np.concatenate([actions[:f], hold, reapproach, np.asarray(nxt.actions[nxt_entry:], np.float64)])
        frames = np.concatenate([frames[:f], src_hold, src_re, np.asarray(nxt.source_frame[nxt_entry:], np.int64)])
        # What ran before f keeps its segments (cut at f); the hold, re-approach and the next
        # demo's settle and lead-in are one motion; then the next demo's segments.
        segs = [replace(sg, end=min(sg.end, f)) for sg in segs if sg.start < f]
        segs.append(Segment("motion", f, nxt.segments[0].end + shift))
        segs += [Segment(sg.kind, sg.start + shift, sg.end + shift, sg.obj) for sg in nxt.segments[1:]]
        rows.append(np.concatenate([[f, obj], current[obj]]))
        phases.append((f, current))
        lo, hi = f + cfg.hold_steps, _span_end(nxt.actions, nxt.segments[si], cfg.span) + shift
    out_segments = segs
    agent = clouds = stages = None
    for p, (start, config) in enumerate(phases):
        end = phases[p + 1][0] if p + 1 < len(phases) else len(actions)
        a_p, c_p, s_p = synthesize_observations(
            source,
            analysis,
            actions,
            frames,
            object_transforms(source.object_poses, config),
            segments=out_segments,
            camera=camera,
        )
        if clouds is None:
            agent, clouds, stages = a_p, c_p.copy(), s_p
        clouds[start:end] = c_p[start:end]
    return replace(
        demo,
        actions=actions.astype(np.float32),
        agent_pos=agent,
        point_clouds=clouds,
        segments=tuple(out_segments),
        stages=stages,
        source_frame=frames,
        disturbances=np.asarray(rows, np.float64).reshape(-1, DISTURBANCE_DIM),
    )


def disturbance_rows(meta: Mapping[str, NDArray[Any]], key: str) -> NDArray[np.float64]:
    """The ``(D, 10)`` rows ``[episode, frame, object, pose]`` of a dataset's per-episode disturbances.

    Args:
        meta: the dataset's ``meta`` arrays.
        key: the disturbances key (``keys.META_DISTURBANCES``); stored ``(E, n, 10)``.

    Returns:
        Every disturbance, ``(0, 10)`` when the dataset has none.
    """
    if key not in meta:
        return np.zeros((0, DISTURBANCE_DIM + 1))
    arr = np.asarray(meta[key], np.float64)
    return arr.reshape(-1, DISTURBANCE_DIM + 1)
