"""Object configuration ranges of a task: sampling, validation and overlap rejection.

A task's *workspace* says where each object may be placed: an x-y rectangle for the
object's reference frame at a fixed resting height, and a yaw interval about the vertical
axis relative to the object's nominal orientation. The paper evaluates on one range and
generates on a larger one; a task holds both.

Orientation has two intervals per object. ``yaw`` is what the workspace samples and accepts
(the task's headline ranges keep it at 0 for every MetaWorld object, so the paper-style
tables are unchanged); ``yaw_limit`` is how far the object can physically be turned in its
scene (it stays on the table, within reach, clear of the walls; a round peg has no yaw to
speak of). :meth:`Workspace.with_yaw` widens ``yaw`` up to ``yaw_limit`` — what the
generation config's ``object_yaw`` does — and a check without ranges
(``check_range=False``, the out-of-distribution evaluations) still holds poses to
``yaw_limit``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import InvalidPoseError, UnknownObjectError, WorkspaceError
from demogen_gym.geometry.pose import POSE_DIM, normalize_quat, quat_multiply, quat_to_matrix, yaw_quat

__all__ = ["ObjectRange", "Workspace"]

_EPS = 1e-6
_Z_TOL = 1e-3
_TILT_TOL = 1e-3


@dataclass(frozen=True)
class ObjectRange:
    """Where one object may be placed.

    Attributes:
        name: the object's name (one of the task's ``object_names``).
        center: x, y of the rectangle centre (m).
        size: full x, y extent of the rectangle (m); the paper's "40 x 40 cm" is (0.4, 0.4).
        z: resting height of the object's reference frame (m).
        nominal_quat: orientation at yaw 0 (w, x, y, z).
        yaw: allowed yaw interval (rad) about world z, relative to ``nominal_quat``.
        radius: footprint radius (m) used to reject overlapping placements.
        yaw_limit: the interval (rad) the object can physically be turned within in its
            scene, containing ``yaw``; ``None`` (the default, and what datasets written
            before it existed read back as) means ``yaw`` itself: the object is not turned
            further.
    """

    name: str
    center: tuple[float, float]
    size: tuple[float, float]
    z: float
    nominal_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    yaw: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.05
    yaw_limit: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if min(self.size) < 0:
            raise ValueError(f"object {self.name!r}: range size must be non-negative, got {self.size}")
        if self.yaw[0] > self.yaw[1]:
            raise ValueError(f"object {self.name!r}: yaw interval {self.yaw} is reversed")
        if self.yaw_limit is None:
            object.__setattr__(self, "yaw_limit", tuple(self.yaw))
        lo, hi = self.yaw_limit
        if lo > hi or lo < -np.pi - _EPS or hi > np.pi + _EPS:
            raise ValueError(f"object {self.name!r}: yaw_limit {self.yaw_limit} must be an interval within [-pi, pi]")
        if not (lo - _EPS <= self.yaw[0] and self.yaw[1] <= hi + _EPS):
            raise ValueError(f"object {self.name!r}: yaw interval {self.yaw} is outside its yaw_limit {self.yaw_limit}")

    def with_yaw(self, lo: float, hi: float) -> ObjectRange:
        """This range with the yaw interval ``[lo, hi]`` (rad), which must lie within ``yaw_limit``.

        Raises:
            WorkspaceError: for a reversed interval or one beyond the object's ``yaw_limit``.
        """
        limit = self.yaw_limit
        if lo > hi:
            raise WorkspaceError(f"object {self.name!r}: yaw interval [{lo:.4f}, {hi:.4f}] rad is reversed")
        if lo < limit[0] - _EPS or hi > limit[1] + _EPS:
            raise WorkspaceError(
                f"object {self.name!r}: yaw interval [{np.degrees(lo):.1f}, {np.degrees(hi):.1f}] deg exceeds what "
                f"the object can turn in its scene, [{np.degrees(limit[0]):.1f}, {np.degrees(limit[1]):.1f}] deg"
            )
        return dataclasses.replace(self, yaw=(float(lo), float(hi)))

    @property
    def low(self) -> NDArray[np.float64]:
        """Lower x, y corner."""
        return np.asarray(self.center) - np.asarray(self.size) / 2

    @property
    def high(self) -> NDArray[np.float64]:
        """Upper x, y corner."""
        return np.asarray(self.center) + np.asarray(self.size) / 2

    def pose(self, x: float, y: float, yaw: float = 0.0) -> NDArray[np.float64]:
        """The 7-vector pose at ``x, y`` and ``yaw`` on this object's resting plane."""
        q = quat_multiply(yaw_quat(yaw), self.nominal_quat)
        return np.concatenate([[x, y, self.z], q])

    def sample(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """A uniformly random pose within the range."""
        x, y = rng.uniform(self.low, self.high)
        yaw = rng.uniform(*self.yaw) if self.yaw[1] > self.yaw[0] else self.yaw[0]
        return self.pose(x, y, yaw)

    def yaw_of(self, quat: ArrayLike) -> float:
        """Yaw of ``quat`` relative to the nominal orientation.

        Raises:
            WorkspaceError: if ``quat`` is tilted, not a pure yaw about world z.
        """
        q = normalize_quat(quat)
        nominal_inv = np.asarray(self.nominal_quat) * np.array([1, -1, -1, -1])
        rel = quat_to_matrix(quat_multiply(q, nominal_inv))
        if abs(rel[2, 2] - 1.0) > _TILT_TOL:
            raise WorkspaceError(
                f"object {self.name!r}: orientation {np.round(q, 4).tolist()} is tilted; only rotations "
                f"about the vertical axis from {list(self.nominal_quat)} are allowed"
            )
        return float(np.arctan2(rel[1, 0], rel[0, 0]))

    def validate(self, pose: ArrayLike, check_range: bool = True) -> NDArray[np.float64]:
        """Check a pose against the range; return it as float64 with a unit quaternion.

        Args:
            pose: the 7-vector.
            check_range: False checks only that the pose is physical — resting height,
                upright, yaw within ``yaw_limit`` — not the x-y rectangle or ``yaw``.

        Raises:
            InvalidPoseError: if the pose is not 7 finite numbers.
            WorkspaceError: naming the object, the value and the allowed range.
        """
        p = np.array(pose, dtype=np.float64).reshape(-1)  # a copy: the caller's array is not normalised in place
        if p.shape != (POSE_DIM,) or not np.all(np.isfinite(p)):
            raise InvalidPoseError(
                f"object {self.name!r}: pose must be 7 finite numbers [x, y, z, qw, qx, qy, qz], "
                f"got {np.asarray(pose).tolist()}"
            )
        for axis, value, lo, hi in (("x", p[0], self.low[0], self.high[0]), ("y", p[1], self.low[1], self.high[1])):
            if check_range and not lo - _EPS <= value <= hi + _EPS:
                raise WorkspaceError(
                    f"object {self.name!r}: {axis} = {value:.4f} is outside the allowed range [{lo:.4f}, {hi:.4f}]"
                )
        if abs(p[2] - self.z) > _Z_TOL:
            raise WorkspaceError(
                f"object {self.name!r}: z = {p[2]:.4f} must be the resting height {self.z:.4f} (±{_Z_TOL})"
            )
        p[3:] = normalize_quat(p[3:])
        yaw = self.yaw_of(p[3:])
        lo, hi = self.yaw if check_range else self.yaw_limit
        if not lo - _EPS <= yaw <= hi + _EPS:
            what = "allowed range" if check_range else "range the object can turn in its scene (yaw_limit)"
            raise WorkspaceError(
                f"object {self.name!r}: yaw = {yaw:.4f} rad is outside the {what} [{lo:.4f}, {hi:.4f}]"
            )
        return p


@dataclass(frozen=True)
class Workspace:
    """The ranges of all objects of a task; samples and validates whole configurations.

    Example:
        >>> ws = Workspace((ObjectRange("cube", (0.0, 0.6), (0.4, 0.4), 0.02),))
        >>> sorted(ws.sample(np.random.default_rng(0)))
        ['cube']
    """

    objects: tuple[ObjectRange, ...]
    max_tries: int = 1000

    @property
    def names(self) -> tuple[str, ...]:
        """Object names in order."""
        return tuple(o.name for o in self.objects)

    def to_list(self) -> list[dict[str, Any]]:
        """JSON-ready description (stored with datasets, so generation needs no simulator)."""
        return [dataclasses.asdict(o) for o in self.objects]

    @classmethod
    def from_list(cls, items: list[Mapping[str, Any]]) -> Workspace:
        """Inverse of :meth:`to_list`.

        Raises:
            WorkspaceError: if an entry does not describe an :class:`ObjectRange`.
        """
        try:
            return cls(
                tuple(ObjectRange(**{k: tuple(v) if isinstance(v, list) else v for k, v in o.items()}) for o in items)
            )
        except (TypeError, ValueError) as err:
            raise WorkspaceError(f"bad workspace description {items!r}: {err}") from None

    def range_of(self, name: str) -> ObjectRange:
        """The range of object ``name``.

        Raises:
            UnknownObjectError: if no object has that name.
        """
        for o in self.objects:
            if o.name == name:
                return o
        raise UnknownObjectError(f"unknown object {name!r}; this task's objects are {list(self.names)}")

    def overlapping(self, poses: Mapping[str, NDArray[np.float64]]) -> tuple[str, str] | None:
        """The first pair of objects whose footprints overlap, or None."""
        names = list(poses)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                gap = np.linalg.norm(np.asarray(poses[a])[:2] - np.asarray(poses[b])[:2])
                if gap < self.range_of(a).radius + self.range_of(b).radius:
                    return a, b
        return None

    def with_yaw(self, yaw: Mapping[str, tuple[float, float]]) -> Workspace:
        """This workspace with the yaw intervals (rad) of the named objects replaced.

        Raises:
            UnknownObjectError: for a name that is not an object of the task.
            WorkspaceError: for an interval beyond an object's ``yaw_limit``.
        """
        for name in yaw:
            self.range_of(name)
        return dataclasses.replace(
            self, objects=tuple(o.with_yaw(*yaw[o.name]) if o.name in yaw else o for o in self.objects)
        )

    def sample(
        self, rng: np.random.Generator, fixed: Mapping[str, ArrayLike] | None = None, check_range: bool = True
    ) -> dict[str, NDArray[np.float64]]:
        """A random non-overlapping configuration; objects in ``fixed`` keep their pose.

        ``check_range=False`` holds ``fixed`` only to being physical (see :meth:`validate`).

        Raises:
            WorkspaceError: if no non-overlapping sample is found in ``max_tries``.
        """
        fixed = self.validate(fixed or {}, check_range=check_range)
        for _ in range(self.max_tries):
            poses = {o.name: fixed[o.name] if o.name in fixed else o.sample(rng) for o in self.objects}
            if self.overlapping(poses) is None:
                return poses
        raise WorkspaceError(f"found no non-overlapping placement of {list(self.names)} in {self.max_tries} tries")

    def validate(self, poses: Mapping[str, ArrayLike], check_range: bool = True) -> dict[str, NDArray[np.float64]]:
        """Validate named poses (any subset of the objects) and return them as arrays.

        Args:
            poses: ``{name: 7-vector}``.
            check_range: False checks only that the poses are physical (resting height,
                upright, yaw within each object's ``yaw_limit``, no overlap), not the
                x-y rectangles or the ``yaw`` intervals: for evaluations away from the ranges.

        Raises:
            UnknownObjectError: for a name that is not an object of the task.
            WorkspaceError: for a pose out of range, or two objects that overlap.
        """
        if not isinstance(poses, Mapping):
            raise WorkspaceError(
                f"object_poses must be a mapping {{name: [x, y, z, qw, qx, qy, qz]}}, got {type(poses).__name__}"
            )
        out = {name: self.range_of(name).validate(pose, check_range) for name, pose in poses.items()}
        pair = self.overlapping(out)
        if pair is not None:
            raise WorkspaceError(
                f"objects {pair[0]!r} and {pair[1]!r} overlap at {[out[n][:2].round(4).tolist() for n in pair]}"
            )
        return out
