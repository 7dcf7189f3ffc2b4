"""Episode protocols: hooks that change what an evaluation runs, for the paper's out-of-distribution tests.

:func:`~demogen_gym.learning.evaluation.evaluate` plans one :class:`EvalEpisode` per configuration
(random or grid) and runs them in the plain Gym loop. A protocol plugs into that loop at
five points — the ``gym.make`` keywords, the plan, the reset, every step and the end of
an episode — and adds its summary to the report. The base class :class:`EpisodeProtocol`
does nothing at each hook; the concrete protocols are the paper's:

* :class:`YawOffsets` (``evaluate.py --yaw-offsets 45 90 135``): the Fruit-Basket protocol,
  every configuration once per offset with every object turned by the offset about world z;
* :class:`Disturbances` (``--disturb K``): the ADR protocol, the object moved K times per
  episode to a neighbouring spot at moments fixed by the episode seed;
* :class:`ObstacleCourse` (``--obstacles FILE``): obstacles added to the simulation, the
  robot's contacts with them counted.

and one that changes nothing but measures: :class:`ObjectStages` (``--stages``), how far
each episode got towards its objects (closest approach, displacement, lift), so that a
failure rate comes with where the failures stop.

Everything a protocol decides is a function of the plan and the episode seed, never of
which worker runs the episode, so a report is the same for any number of workers: per-episode
state is cleared in :meth:`EpisodeProtocol.on_reset`, and :meth:`EpisodeProtocol.summary`
reads only the episode results.

Example:
    >>> from demogen_gym.learning.evaluation import evaluate  # doctest: +SKIP
    >>> report = evaluate("DemoGen/PickCube-v0", "expert", 5, protocols=[YawOffsets([45, 90])])  # doctest: +SKIP
    >>> report.success_by_tag["yaw_offset"]  # doctest: +SKIP
    {'45.0': 1.0, '90.0': 0.8}
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.exceptions import DemoGenError, ProtocolError, WorkspaceError
from demogen_gym.geometry.pose import canonical_quat, quat_multiply, yaw_quat

__all__ = [
    "EvalEpisode",
    "EpisodeProtocol",
    "YawOffsets",
    "Disturbances",
    "ObstacleCourse",
    "ObjectStages",
    "TAG_YAW_OFFSET",
]

TAG_YAW_OFFSET = "yaw_offset"
"""Tag of :class:`YawOffsets` episodes: the offset in degrees."""


@dataclass(frozen=True)
class EvalEpisode:
    """One planned evaluation episode.

    Attributes:
        index: position in the run (results come in this order).
        seed: the ``env.reset`` seed.
        object_poses: the configuration, ``{name: [x, y, z, qw, qx, qy, qz]}``.
        options: merged into the ``env.reset`` options (e.g. ``{keys.OPT_CHECK_RANGE: False}``).
        tags: JSON-able labels (e.g. ``{"yaw_offset": 45.0}``); the report gives the success
            rate per value of each tag.
        cell: ``(i, j)`` grid cell in grid mode, else None.
    """

    index: int
    seed: int
    object_poses: dict[str, NDArray[np.float64]]
    options: Mapping[str, Any] = field(default_factory=dict)
    tags: Mapping[str, Any] = field(default_factory=dict)
    cell: tuple[int, int] | None = None


class EpisodeProtocol:
    """Base of the evaluation protocols: every hook is a no-op.

    A protocol object is shipped to every evaluation worker (it must pickle); the driver
    calls :meth:`env_kwargs`, :meth:`plan` and :meth:`summary`, the workers the per-episode
    hooks. ``name`` keys the protocol's entries in the report.
    """

    name: ClassVar[str] = "protocol"

    def env_kwargs(self) -> dict[str, Any]:
        """Extra ``gym.make`` keywords (e.g. ``{"obstacles": PATH}``)."""
        return {}

    def plan(self, env: gym.Env, episodes: list[EvalEpisode]) -> list[EvalEpisode]:
        """Rewrite or expand the planned episodes (indices are renumbered by the caller)."""
        return episodes

    def on_reset(self, env: gym.Env, episode: EvalEpisode, obs: Any) -> None:
        """Called after ``env.reset`` of ``episode``: clear the per-episode state here."""

    def on_step(self, env: gym.Env, episode: EvalEpisode, step: int, obs: Any, info: Mapping[str, Any]) -> None:
        """Called after ``env.step`` returned; ``step`` is 1-based."""

    def episode_record(self) -> dict[str, Any]:
        """What this episode left to report (JSON-able), stored in ``EpisodeResult.extra[name]``."""
        return {}

    def summary(self, results: Sequence[Any]) -> dict[str, Any]:
        """The run's summary from its :class:`~.evaluation.EpisodeResult` list (``EvalReport.protocols``)."""
        return {}


def _rate(flags: Sequence[bool]) -> float | None:
    return float(np.mean(flags)) if len(flags) else None


# --- orientation --------------------------------------------------------------------
class YawOffsets(EpisodeProtocol):
    """The Fruit-Basket protocol: every configuration once per yaw offset.

    Each planned episode becomes ``len(offsets)`` episodes (in that order, with the same
    reset seed) whose objects are all turned by the offset about world z through their own
    position (``q' = yaw(offset) ⊗ q``). Such poses are mostly outside a task's yaw range,
    so the reset is asked with ``{keys.OPT_CHECK_RANGE: False}``: the env checks them only
    for being physical. Episodes are tagged ``yaw_offset``; the record is each object's
    yaw as the simulator placed it (degrees, from ``env.unwrapped.object_poses()``).

    Args:
        offsets_deg: yaw offsets in degrees (0 runs the configuration as planned).

    Raises:
        ProtocolError: for no offsets, a non-finite one, or a repeated one.
    """

    name: ClassVar[str] = "yaw_offsets"

    def __init__(self, offsets_deg: Sequence[float]) -> None:
        offsets = [float(o) for o in offsets_deg]
        if not offsets:
            raise ProtocolError("--yaw-offsets needs at least one offset in degrees, e.g. --yaw-offsets 45 90 135")
        bad = [o for o in offsets if not math.isfinite(o)]
        if bad:
            raise ProtocolError(f"--yaw-offsets: offsets must be finite degrees, got {bad[0]}")
        if len(set(offsets)) != len(offsets):
            raise ProtocolError(f"--yaw-offsets: offsets must differ, got {offsets}")
        self.offsets = tuple(offsets)
        self._yaw: dict[str, float] = {}

    def plan(self, env: gym.Env, episodes: list[EvalEpisode]) -> list[EvalEpisode]:
        """Each episode once per offset, objects turned, range check off, tagged.

        Raises:
            ProtocolError: an offset turns an object beyond what it can physically turn
                (its ``yaw_limit``: a toaster or a faucet turns ±30°), named with the object.
        """
        workspace = env.unwrapped.workspace
        out = []
        for ep in episodes:
            for off in self.offsets:
                turn = yaw_quat(math.radians(off))
                poses = {
                    name: np.concatenate([np.asarray(p, float)[:3], canonical_quat(quat_multiply(turn, p[3:]))])
                    for name, p in ep.object_poses.items()
                }
                try:  # checked here, not at the reset: a run must not fail after hours of episodes
                    workspace.validate({k: v.copy() for k, v in poses.items()}, check_range=False)
                except WorkspaceError as err:
                    raise ProtocolError(f"--yaw-offsets {off:g}: {err}") from None
                out.append(
                    dataclasses.replace(
                        ep,
                        object_poses=poses,
                        options={**ep.options, keys.OPT_CHECK_RANGE: False},
                        tags={**ep.tags, TAG_YAW_OFFSET: off},
                    )
                )
        return out

    def on_reset(self, env: gym.Env, episode: EvalEpisode, obs: Any) -> None:
        """Read back the yaw each object got in the simulator."""
        from demogen_gym.geometry.pose import quat_to_yaw

        self._yaw = {
            name: round(math.degrees(float(quat_to_yaw(p[3:]))), 3) for name, p in env.unwrapped.object_poses().items()
        }

    def episode_record(self) -> dict[str, Any]:
        """``{"sim_yaw_deg": {object: degrees}}`` at reset."""
        return {"sim_yaw_deg": dict(self._yaw)}

    def summary(self, results: Sequence[Any]) -> dict[str, Any]:
        """Episodes and success rate per offset (keys as in ``success_by_tag``)."""
        per = {str(o): [r.success for r in results if r.tags.get(TAG_YAW_OFFSET) == o] for o in self.offsets}
        return {
            "offsets_deg": list(self.offsets),
            "episodes": {k: len(v) for k, v in per.items()},
            "success_rate": {k: _rate(v) for k, v in per.items()},
        }


# --- disturbances (ADR) -------------------------------------------------------------
class Disturbances(EpisodeProtocol):
    """The ADR protocol: ``k`` times per episode an object is moved to a neighbouring spot.

    The moments are drawn once per episode from its seed: ``k`` distinct steps uniform in
    ``window`` (fractions of the episode limit). At each, the object (the first one, or
    each of ``objects`` in turn) is moved by ``radius`` from where it is then, to one of
    ``spots`` spots evenly spaced on that circle: the spot drawn from the seed, or, when it
    lies outside the object's evaluation range or overlaps another object, the next spot
    round the circle (none fits: the disturbance is recorded as skipped). The move goes
    through ``env.unwrapped.move_object(name, pose)``, after the step's observation was
    returned, so the policy sees the displaced object from the next observation on.
    Each disturbance is recorded (step, object, spot, from, to).

    Args:
        k: disturbances per episode (the paper: 2).
        radius: displacement (m).
        spots: neighbouring spots on the circle (the paper: 5).
        window: ``(lo, hi)`` fractions of the episode limit the moments are drawn in.
        objects: the objects moved, cycled through the disturbances (default: the first object).

    Raises:
        ProtocolError: for ``k < 1``, ``radius <= 0``, ``spots < 1``, a window not within
            ``0 < lo < hi <= 1`` or (at :meth:`plan`) holding fewer than ``k`` steps, an unknown
            object, or an env without ``move_object``.
    """

    name: ClassVar[str] = "disturbances"
    _SALT = 0xAD2  # the moments' stream is not the env's (that one is seeded with the same seed)

    def __init__(
        self,
        k: int,
        radius: float = 0.05,
        spots: int = 5,
        window: tuple[float, float] = (0.1, 0.6),
        objects: Sequence[str] | None = None,
    ) -> None:
        if int(k) != k or k < 1:
            raise ProtocolError(f"--disturb must be a positive number of disturbances per episode, got {k}")
        if not (math.isfinite(radius) and radius > 0):
            raise ProtocolError(f"--disturb-radius must be a positive distance in metres, got {radius}")
        if int(spots) != spots or spots < 1:
            raise ProtocolError(f"disturbance spots must be a positive integer, got {spots}")
        lo, hi = (float(w) for w in window)
        if not 0 < lo < hi <= 1:
            raise ProtocolError(f"disturbance window must be fractions 0 < lo < hi <= 1 of the episode, got {window}")
        self.k, self.radius, self.spots, self.window = int(k), float(radius), int(spots), (lo, hi)
        self.objects = tuple(objects) if objects else None
        self._limit: int | None = None
        self._steps: dict[int, int] = {}
        self._start_spots: list[int] = []
        self._records: list[dict[str, Any]] = []

    def _window_steps(self, limit: int | None = None) -> range:
        limit = limit or self._limit
        if limit is None:
            raise ProtocolError("Disturbances: no episode limit yet (plan() sets it, or pass limit=)")
        lo, hi = self.window
        return range(max(1, math.ceil(lo * limit)), math.floor(hi * limit) + 1)

    def plan(self, env: gym.Env, episodes: list[EvalEpisode]) -> list[EvalEpisode]:
        """Check the env and the window (the plan itself is unchanged)."""
        limit = env.spec.max_episode_steps if env.spec is not None else None
        if not limit:
            raise ProtocolError("--disturb needs an episode limit (max_episode_steps) to place its moments in")
        self._limit = int(limit)
        if len(self._window_steps()) < self.k:
            raise ProtocolError(
                f"--disturb {self.k}: the window {self.window} of a {limit}-step episode holds "
                f"{len(self._window_steps())} steps, fewer than {self.k}"
            )
        names = env.unwrapped.object_names
        for name in self.objects or ():
            if name not in names:
                raise ProtocolError(f"disturbance object {name!r} is not an object of the task; objects: {list(names)}")
        if not callable(getattr(env.unwrapped, "move_object", None)):
            raise ProtocolError(f"--disturb: {type(env.unwrapped).__name__} has no move_object(name, pose)")
        return episodes

    def moments(self, seed: int, limit: int | None = None) -> tuple[list[int], list[int]]:
        """The disturbance steps (sorted, 1-based) and the drawn spot of each, for an episode seed.

        Args:
            seed: the episode's reset seed.
            limit: the episode limit (default: the one :meth:`plan` read from the env).
        """
        rng = np.random.default_rng([self._SALT, seed])
        steps = sorted(int(s) for s in rng.choice(self._window_steps(limit), self.k, replace=False))
        return steps, [int(s) for s in rng.integers(0, self.spots, self.k)]

    def on_reset(self, env: gym.Env, episode: EvalEpisode, obs: Any) -> None:
        """Draw the episode's moments and spots."""
        steps, self._start_spots = self.moments(episode.seed)
        self._steps = {s: n for n, s in enumerate(steps)}
        self._records = []

    def _target(self, env: gym.Env, name: str, start: int) -> tuple[int | None, NDArray[np.float64]]:
        """The first allowed spot from ``start`` round the circle, and the object's current pose."""
        base = env.unwrapped
        poses = base.object_poses()
        here = np.asarray(poses[name], float)
        ws = base.workspace
        obj = ws.range_of(name)
        for m in range(self.spots):
            spot = (start + m) % self.spots
            angle = 2 * math.pi * spot / self.spots
            to = here.copy()
            to[:2] += self.radius * np.array([math.cos(angle), math.sin(angle)])
            # A pushed object sinks a little into the table under contact (1-2 mm): it is put
            # back at no less than its resting height, which move_object demands.
            to[2] = max(to[2], obj.z)
            inside = bool(np.all(to[:2] >= obj.low) and np.all(to[:2] <= obj.high))
            if inside and ws.overlapping({**poses, name: to}) is None:
                return spot, to
        return None, here

    def on_step(self, env: gym.Env, episode: EvalEpisode, step: int, obs: Any, info: Mapping[str, Any]) -> None:
        """At a planned step, move the object to its spot and record it."""
        n = self._steps.get(step)
        if n is None:
            return
        names = self.objects or env.unwrapped.object_names[:1]
        name = names[n % len(names)]
        spot, to = self._target(env, name, self._start_spots[n])
        before = np.asarray(env.unwrapped.object_poses()[name], float)
        refused = None
        if spot is not None:
            try:
                env.unwrapped.move_object(name, to)
            except WorkspaceError as err:
                # The env refuses an unphysical move (e.g. a lifted object above the workspace):
                # one rare disturbance must not end a long run; it is recorded as skipped, with why.
                spot, refused = None, str(err)
        self._records.append(
            {
                "step": step,
                "object": name,
                "spot": spot,
                "from": np.round(before, 6).tolist(),
                "to": np.round(to, 6).tolist() if spot is not None else None,
                **({"refused": refused} if refused else {}),
            }
        )

    def episode_record(self) -> dict[str, Any]:
        """``{"planned_steps": [...], "events": [{step, object, spot, from, to}, ...]}``.

        A skipped disturbance has ``spot`` None: no spot fitted, or the env refused the move
        (then ``refused`` holds its message).
        """
        return {"planned_steps": sorted(self._steps), "events": list(self._records)}

    def summary(self, results: Sequence[Any]) -> dict[str, Any]:
        """Disturbances applied per episode, and success of the episodes that were disturbed ``k`` times."""
        events = [r.extra.get(self.name, {}).get("events", []) for r in results]
        applied = [sum(e["spot"] is not None for e in ev) for ev in events]
        full = [r.success for r, a in zip(results, applied, strict=True) if a == self.k]
        return {
            "k": self.k,
            "radius": self.radius,
            "spots": self.spots,
            "window": list(self.window),
            "mean_applied": _rate(applied),
            "skipped": int(sum(sum(e["spot"] is None for e in ev) for ev in events)),
            "fully_disturbed_episodes": len(full),
            "success_rate_fully_disturbed": _rate(full),
        }


# --- obstacles ----------------------------------------------------------------------
class ObstacleCourse(EpisodeProtocol):
    """Obstacles in the simulation: ``gym.make(id, obstacles=path)``, contacts counted per episode.

    The env reports ``info[keys.INFO_OBSTACLE_CONTACTS]`` (contacts of the robot or a held
    object with an obstacle in that step) at every step; the protocol sums them. An
    episode with no contact avoided the obstacles.

    Args:
        path: the obstacle file (as ``gym.make(..., obstacles=)`` reads it).

    Raises:
        ProtocolError: if the file does not exist, or (during a run) a step info lacks the count.
    """

    name: ClassVar[str] = "obstacles"

    def __init__(self, path: str | Path) -> None:
        if not Path(path).is_file():
            raise ProtocolError(f"--obstacles: no such obstacle file {str(path)!r}")
        from demogen_gym.generation.obstacles import load_obstacles

        try:  # its content too, before any episode: a bad entry is said with the file's name
            load_obstacles(path)
        except DemoGenError as err:
            raise ProtocolError(f"--obstacles: {err}") from None
        self.path = str(path)
        self._contacts = 0
        self._contact_steps = 0

    def env_kwargs(self) -> dict[str, Any]:
        """``{"obstacles": path}``."""
        return {"obstacles": self.path}

    def on_reset(self, env: gym.Env, episode: EvalEpisode, obs: Any) -> None:
        """Zero the episode's counts."""
        self._contacts = self._contact_steps = 0

    def on_step(self, env: gym.Env, episode: EvalEpisode, step: int, obs: Any, info: Mapping[str, Any]) -> None:
        """Add the step's contacts."""
        if keys.INFO_OBSTACLE_CONTACTS not in info:
            raise ProtocolError(
                f"--obstacles: the env's step info has no {keys.INFO_OBSTACLE_CONTACTS!r} (made without obstacles?)"
            )
        n = int(info[keys.INFO_OBSTACLE_CONTACTS])
        self._contacts += n
        self._contact_steps += n > 0

    def episode_record(self) -> dict[str, Any]:
        """``{"contacts": n, "contact_steps": m}``."""
        return {"contacts": self._contacts, "contact_steps": self._contact_steps}

    def summary(self, results: Sequence[Any]) -> dict[str, Any]:
        """Mean contacts per episode and the fraction of episodes with any contact (not avoided)."""
        contacts = [r.extra.get(self.name, {}).get("contacts", 0) for r in results]
        return {
            "file": self.path,
            "mean_contacts": _rate(contacts),
            "contact_fraction": _rate([c > 0 for c in contacts]),
            "avoided": int(sum(c == 0 for c in contacts)),
            "success_without_contact": _rate([r.success and c == 0 for r, c in zip(results, contacts, strict=True)]),
        }


# --- stages -------------------------------------------------------------------------
STAGES: tuple[str, ...] = ("not reached", "reached", "moved", "lifted")
"""The stages an episode reaches with an object, in order (see :class:`ObjectStages`)."""


class ObjectStages(EpisodeProtocol):
    """How far each episode got with each object, from the simulator's poses: where failures stop.

    At every step it reads the true EE position (``env.unwrapped.ee_pose()``) and the objects'
    poses (``env.unwrapped.object_poses()``), and keeps per object the closest EE approach to
    its reference point, its largest displacement from its pose at reset and its largest
    rise. An episode's stage with an object is the last of :data:`STAGES` it reached:
    *reached* (EE within ``reach_m``), *moved* (displaced by ``move_m``), *lifted* (raised by
    ``lift_m``). The summary counts the failed episodes per stage and object, so a rate of 13/20
    says whether the 7 misses never got to the object, pushed it, or lost it after lifting.
    The protocol only reads: the episodes run exactly as without it.

    Args:
        reach_m: closest approach that counts as reaching the object (m).
        move_m: displacement that counts as moving it (m).
        lift_m: rise that counts as lifting it (m).

    Raises:
        ProtocolError: for a threshold that is not a positive finite number.
    """

    name: ClassVar[str] = "stages"

    def __init__(self, reach_m: float = 0.03, move_m: float = 0.01, lift_m: float = 0.02) -> None:
        for label, value in (("reach_m", reach_m), ("move_m", move_m), ("lift_m", lift_m)):
            if not (math.isfinite(value) and value > 0):
                raise ProtocolError(f"ObjectStages: {label} must be a positive distance in metres, got {value!r}")
        self.reach_m, self.move_m, self.lift_m = float(reach_m), float(move_m), float(lift_m)
        self._start: dict[str, NDArray[np.float64]] = {}
        self._closest: dict[str, float] = {}
        self._closest_ee: dict[str, NDArray[np.float64]] = {}
        self._moved: dict[str, float] = {}
        self._lifted: dict[str, float] = {}

    def on_reset(self, env: gym.Env, episode: EvalEpisode, obs: Any) -> None:
        """Take the objects' poses at reset; clear the episode's extremes."""
        self._start = {k: np.asarray(v[:3], dtype=np.float64) for k, v in env.unwrapped.object_poses().items()}
        self._closest = {k: math.inf for k in self._start}
        self._closest_ee = {k: np.full(3, np.nan) for k in self._start}
        self._moved = dict.fromkeys(self._start, 0.0)
        self._lifted = dict.fromkeys(self._start, 0.0)
        self._observe(env)

    def on_step(self, env: gym.Env, episode: EvalEpisode, step: int, obs: Any, info: Mapping[str, Any]) -> None:
        """Update the extremes with this step's poses."""
        self._observe(env)

    def _observe(self, env: gym.Env) -> None:
        ee = np.asarray(env.unwrapped.ee_pose()[:3], dtype=np.float64)
        for name, pose in env.unwrapped.object_poses().items():
            xyz, start = np.asarray(pose[:3], dtype=np.float64), self._start[name]
            distance = float(np.linalg.norm(ee - xyz))
            if distance < self._closest[name]:
                self._closest[name], self._closest_ee[name] = distance, ee
            self._moved[name] = max(self._moved[name], float(np.linalg.norm(xyz - start)))
            self._lifted[name] = max(self._lifted[name], float(xyz[2] - start[2]))

    def stage(self, closest: float, moved: float, lifted: float) -> str:
        """The last of :data:`STAGES` that these extremes (m) reach."""
        if lifted >= self.lift_m:
            return STAGES[3]
        if moved >= self.move_m:
            return STAGES[2]
        return STAGES[1] if closest <= self.reach_m else STAGES[0]

    def episode_record(self) -> dict[str, Any]:
        """Per object: ``closest_mm``, ``moved_mm``, ``lifted_mm``, the ``stage`` reached, and two positions (m).

        The positions are the object's at reset (``start``) and the EE's at its closest approach
        (``closest_ee``): where a policy that never reached the object went instead.
        """
        return {
            name: {
                "start": [round(float(v), 4) for v in self._start[name]],
                "closest_ee": [round(float(v), 4) for v in self._closest_ee[name]],
                "closest_mm": round(1000 * self._closest[name], 2),
                "moved_mm": round(1000 * self._moved[name], 2),
                "lifted_mm": round(1000 * self._lifted[name], 2),
                "stage": self.stage(self._closest[name], self._moved[name], self._lifted[name]),
            }
            for name in self._start
        }

    def summary(self, results: Sequence[Any]) -> dict[str, Any]:
        """Per object: failures per stage, median closest approaches, and the mean approach offset.

        The offset is the EE's position at its closest approach minus the object's at reset,
        averaged over all episodes (mm, xyz).
        """
        records = [(r.success, r.extra.get(self.name, {})) for r in results]
        names = sorted({n for _, rec in records for n in rec})
        out: dict[str, Any] = {
            "thresholds_mm": {"reach": 1000 * self.reach_m, "move": 1000 * self.move_m, "lift": 1000 * self.lift_m}
        }
        for name in names:
            failed = [rec[name] for ok, rec in records if not ok and name in rec]
            won = [rec[name] for ok, rec in records if ok and name in rec]
            offsets = [np.subtract(r["closest_ee"], r["start"]) for r in failed + won if "closest_ee" in r]
            out[name] = {
                "failures_by_stage": {st: sum(r["stage"] == st for r in failed) for st in STAGES},
                # A policy that misses to one side in every episode has a bias, not noise.
                "approach_offset_mm": [round(1000 * float(v), 1) for v in np.mean(offsets, axis=0)]
                if offsets
                else None,
                "closest_mm_failed": float(np.median([r["closest_mm"] for r in failed])) if failed else None,
                "closest_mm_succeeded": float(np.median([r["closest_mm"] for r in won])) if won else None,
            }
        return out
