"""Action and proprio layouts as data: which entries of a vector are which part of the robot.

A :class:`Layout` is an ordered tuple of named :class:`Part` s that tile the vector
``[0, dim)``. Each part has a *kind*, which says how generation treats it:

* ``ee_pose`` (7 entries, ``x, y, z, qw, qx, qy, qz``): an end-effector (or hand-base)
  pose, transformed by the SE(3) change of the object its arm is working on;
* ``gripper`` (1 entry): a parallel gripper, copied. In an action it is the command in
  ``[-1, 1]`` (``> 0`` closes), in ``agent_pos`` the opening in ``[0, 1]``;
* ``joints`` (n entries, e.g. a hand's finger joints): copied.

Parts belong to an *arm* (``""`` for a robot with one, ``"left"`` / ``"right"`` for two):
an arm has one ``ee_pose`` part and at most one gripper or one set of joints, which is
what generation needs to know to move each arm with its own object.

The instances: :data:`SINGLE_ARM` (8-D, the layout every task used before layouts were
data), :data:`BIMANUAL` (16-D: left arm then right arm) and :func:`DEXTEROUS_HAND`
(hand-base pose + ``n`` finger joints, the paper's dexterous rule: the base pose moves
with the object, the finger joints are copied).

Layouts are stored with every dataset as JSON (:meth:`Layout.to_dict`); a dataset
written before layouts existed has no such attribute and loads as :data:`SINGLE_ARM`.

Example:
    >>> SINGLE_ARM.dim, SINGLE_ARM.part("gripper").slice
    (8, slice(7, 8, None))
    >>> Layout.from_dict(BIMANUAL.to_dict()) == BIMANUAL
    True
    >>> DEXTEROUS_HAND(24).dim
    31
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import LayoutError

__all__ = [
    "PartKind",
    "Part",
    "Layout",
    "SINGLE_ARM",
    "BIMANUAL",
    "DEXTEROUS_HAND",
    "layout_from_attr",
]

PartKind = Literal["ee_pose", "gripper", "joints"]
_KINDS: tuple[str, ...] = get_args(PartKind)
_POSE_SIZE = 7
_ARMS = ("", "left", "right")
_ARM_NAMES = {"": "the arm", "left": "the left arm", "right": "the right arm"}
# Default bounds of the observed (``agent_pos``) entries of each kind: positions within
# 2 m of the world origin, unit-quaternion entries in [-1, 1], a gripper opening in [0, 1],
# joint angles within one turn (a part may give its own bounds instead).
_POS_BOUND = 2.0
_JOINT_BOUND = float(2 * np.pi)


@dataclass(frozen=True)
class Part:
    """One named run of entries of a layout.

    Attributes:
        name: unique within its layout, e.g. ``ee_pose``, ``left_gripper``, ``finger_joints``.
        kind: ``ee_pose`` (transformed with the object), ``gripper`` or ``joints`` (copied).
        start: first entry.
        size: number of entries (7 for ``ee_pose``, 1 for ``gripper``).
        arm: the arm it belongs to: ``""`` (the only one), ``"left"`` or ``"right"``.
        low: per-entry lower bounds of the observed values (None: the kind's default).
        high: per-entry upper bounds (None: the kind's default).
    """

    name: str
    kind: PartKind
    start: int
    size: int
    arm: str = ""
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise LayoutError(f"layout part name must be an identifier such as 'ee_pose', got {self.name!r}")
        if self.kind not in _KINDS:
            raise LayoutError(f"layout part {self.name!r}: kind must be one of {list(_KINDS)}, got {self.kind!r}")
        for attr in ("start", "size"):
            value = getattr(self, attr)
            if isinstance(value, bool) or not isinstance(value, int) or value < (0 if attr == "start" else 1):
                raise LayoutError(
                    f"layout part {self.name!r}: {attr} must be an integer >= {0 if attr == 'start' else 1}, "
                    f"got {value!r}"
                )
        need = {"ee_pose": _POSE_SIZE, "gripper": 1}.get(self.kind)
        if need is not None and self.size != need:
            raise LayoutError(f"layout part {self.name!r}: a {self.kind} part has {need} entries, got size {self.size}")
        if self.arm not in _ARMS:
            raise LayoutError(f"layout part {self.name!r}: arm must be one of {list(_ARMS)}, got {self.arm!r}")
        for attr in ("low", "high"):
            value = getattr(self, attr)
            if value is None:
                continue
            arr = np.asarray(value, float)
            if arr.shape != (self.size,) or not np.all(np.isfinite(arr)):
                raise LayoutError(
                    f"layout part {self.name!r}: {attr} must be {self.size} finite numbers, got {list(value)!r}"
                )
            object.__setattr__(self, attr, tuple(float(v) for v in arr))
        if (
            self.low is not None
            and self.high is not None
            and any(lo > hi for lo, hi in zip(self.low, self.high, strict=True))
        ):
            raise LayoutError(f"layout part {self.name!r}: low {list(self.low)} exceeds high {list(self.high)}")

    @property
    def slice(self) -> slice:
        """Its entries, ``slice(start, start + size)``."""
        return slice(self.start, self.start + self.size)

    @property
    def stop(self) -> int:
        """One past its last entry."""
        return self.start + self.size

    @property
    def position(self) -> slice:
        """An ``ee_pose`` part's position entries (x, y, z)."""
        self._need_pose("position")
        return slice(self.start, self.start + 3)

    @property
    def quaternion(self) -> slice:
        """An ``ee_pose`` part's quaternion entries (w, x, y, z)."""
        self._need_pose("quaternion")
        return slice(self.start + 3, self.start + _POSE_SIZE)

    def _need_pose(self, what: str) -> None:
        if self.kind != "ee_pose":
            raise LayoutError(f"layout part {self.name!r} is a {self.kind} part and has no {what}")

    def entry_names(self) -> list[str]:
        """One name per entry, e.g. ``ee_pose.x`` ... ``ee_pose.qz``, ``gripper``, ``finger_joints.3``."""
        if self.kind == "ee_pose":
            return [f"{self.name}.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
        if self.size == 1:
            return [self.name]
        return [f"{self.name}.{i}" for i in range(self.size)]

    def bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``(low, high)`` of the observed values: the part's own, or its kind's default."""
        if self.kind == "ee_pose":
            lo = np.array([-_POS_BOUND] * 3 + [-1.0] * 4)
            hi = np.array([_POS_BOUND] * 3 + [1.0] * 4)
        elif self.kind == "gripper":
            lo, hi = np.zeros(1), np.ones(1)
        else:
            lo, hi = np.full(self.size, -_JOINT_BOUND), np.full(self.size, _JOINT_BOUND)
        if self.low is not None:
            lo = np.asarray(self.low)
        if self.high is not None:
            hi = np.asarray(self.high)
        return lo.astype(np.float32), hi.astype(np.float32)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (bounds only when given)."""
        out: dict[str, Any] = {"name": self.name, "kind": self.kind, "start": self.start, "size": self.size}
        if self.arm:
            out["arm"] = self.arm
        if self.low is not None:
            out["low"] = list(self.low)
        if self.high is not None:
            out["high"] = list(self.high)
        return out


@dataclass(frozen=True)
class Layout:
    """Named parts tiling a vector ``[0, dim)`` in order (an action's or ``agent_pos``'s layout).

    Attributes:
        parts: the parts, contiguous and in order of their entries.
        name: a label for messages and files (e.g. ``single_arm``).

    Raises:
        LayoutError: for no parts, repeated names, gaps or overlaps between parts, or an
            arm with no pose, two poses or two grippers.
    """

    parts: tuple[Part, ...]
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        parts = tuple(self.parts)
        object.__setattr__(self, "parts", parts)
        if not parts or not all(isinstance(p, Part) for p in parts):
            raise LayoutError(f"layout {self.name!r} needs at least one Part, got {self.parts!r}")
        names = [p.name for p in parts]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise LayoutError(f"layout {self.name!r}: part names must be unique, repeated: {dup}")
        cursor = 0
        for p in parts:
            if p.start != cursor:
                raise LayoutError(
                    f"layout {self.name!r}: part {p.name!r} starts at {p.start}, expected {cursor} "
                    "(parts must tile [0, dim) in order, without gaps or overlaps)"
                )
            cursor = p.stop
        for arm in dict.fromkeys(p.arm for p in parts):
            mine = [p for p in parts if p.arm == arm]
            poses = [p.name for p in mine if p.kind == "ee_pose"]
            hands = [p.name for p in mine if p.kind != "ee_pose"]
            if len(poses) != 1:
                raise LayoutError(
                    f"layout {self.name!r}: {_ARM_NAMES[arm]} (arm={arm!r}) needs exactly one ee_pose part, got {poses}"
                )
            if len(hands) > 1:
                raise LayoutError(
                    f"layout {self.name!r}: {_ARM_NAMES[arm]} (arm={arm!r}) has more than one gripper/joints part: "
                    f"{hands}"
                )
        arms = {p.arm for p in parts}
        if "" in arms and len(arms) > 1:
            raise LayoutError(f"layout {self.name!r}: mixes parts of no arm ('') with arms {sorted(arms - {''})}")

    # --- lookup ---------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """Number of entries."""
        return self.parts[-1].stop

    @property
    def arms(self) -> tuple[str, ...]:
        """The arms, in order of their first part (``("",)`` for one arm)."""
        return tuple(dict.fromkeys(p.arm for p in self.parts))

    def part(self, name: str) -> Part:
        """The part called ``name``.

        Raises:
            LayoutError: if there is none.
        """
        for p in self.parts:
            if p.name == name:
                return p
        raise LayoutError(f"layout {self.name!r} has no part {name!r}; parts: {[p.name for p in self.parts]}")

    def pose_part(self, arm: str = "") -> Part:
        """The ``ee_pose`` part of ``arm``.

        Raises:
            LayoutError: if the layout has no such arm.
        """
        for p in self.parts:
            if p.arm == arm and p.kind == "ee_pose":
                return p
        raise LayoutError(f"layout {self.name!r} has no arm {arm!r}; arms: {list(self.arms)}")

    def hand_part(self, arm: str = "") -> Part | None:
        """The gripper or joints part of ``arm`` (None if it has neither)."""
        self.pose_part(arm)
        return next((p for p in self.parts if p.arm == arm and p.kind != "ee_pose"), None)

    @property
    def pose_parts(self) -> tuple[Part, ...]:
        """Every ``ee_pose`` part (one per arm)."""
        return tuple(p for p in self.parts if p.kind == "ee_pose")

    def columns(self, kinds: Sequence[str]) -> NDArray[np.int64]:
        """Indices of the entries of every part of one of ``kinds``, in order."""
        return np.array([i for p in self.parts if p.kind in kinds for i in range(p.start, p.stop)], np.int64)

    @property
    def copied_columns(self) -> NDArray[np.int64]:
        """Entries generation copies from the source frame (every non-pose part)."""
        return self.columns(("gripper", "joints"))

    @property
    def quaternion_columns(self) -> NDArray[np.int64]:
        """Entries that are quaternion components (normalised differently from positions)."""
        return np.array([i for p in self.pose_parts for i in range(p.quaternion.start, p.quaternion.stop)], np.int64)

    def entry_names(self) -> list[str]:
        """One name per entry, in order (e.g. LeRobot's ``names`` of a feature)."""
        return [n for p in self.parts for n in p.entry_names()]

    def bounds(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``(low, high)`` ``(dim,)`` of observed values (the ``agent_pos`` space)."""
        lows, highs = zip(*(p.bounds() for p in self.parts), strict=True)
        return np.concatenate(lows), np.concatenate(highs)

    def action_bounds(self, reach_low: ArrayLike, reach_high: ArrayLike) -> tuple[NDArray[np.float32], ...]:
        """``(low, high)`` ``(dim,)`` of actions: poses within the reach box, grippers in ``[-1, 1]``.

        Args:
            reach_low: ``(3,)`` lowest EE target position (every arm's).
            reach_high: ``(3,)`` highest.

        Quaternion entries are in ``[-1, 1]``; joints take the part's bounds.
        """
        lo, hi = self.bounds()
        lo, hi = lo.copy(), hi.copy()
        for p in self.parts:
            if p.kind == "ee_pose":
                lo[p.position], hi[p.position] = reach_low, reach_high
            elif p.kind == "gripper":
                lo[p.slice], hi[p.slice] = -1.0, 1.0
        return lo, hi

    def check(self, values: ArrayLike, what: str = "vector") -> NDArray[np.float64]:
        """``values`` ``(..., dim)`` as float64, or a one-line error naming the layout.

        Raises:
            LayoutError: for another last axis or non-finite entries.
        """
        arr = np.asarray(values, dtype=np.float64)
        if arr.ndim == 0 or arr.shape[-1] != self.dim:
            raise LayoutError(
                f"{what} must have a last axis of {self.dim} (layout {self.name!r}: "
                f"{', '.join(f'{p.name}[{p.start}:{p.stop}]' for p in self.parts)}), got shape {np.shape(values)}"
            )
        if not np.all(np.isfinite(arr)):
            raise LayoutError(f"{what} has non-finite entries")
        return arr

    def closed(self, actions: ArrayLike, arm: str = "") -> NDArray[np.bool_]:
        """``(T,)`` whether ``arm``'s hand is closed in each action (a grasp is holding).

        A gripper closes for a command ``> 0``. A set of joints is closed where its mean is
        past the middle of its range over the given actions (a hand flexes its fingers to
        grasp; its open and closed postures are the extremes of a grasping demo). A hand
        with neither never closes.
        """
        a = np.asarray(actions, float)
        hand = self.hand_part(arm)
        if hand is None:
            return np.zeros(len(a), bool)
        if hand.kind == "gripper":
            return a[:, hand.start] > 0
        flex = a[:, hand.slice].mean(axis=1)
        lo, hi = float(flex.min()), float(flex.max())
        if hi - lo < 1e-6:  # never flexes: no grasp to find
            return np.zeros(len(a), bool)
        return flex > (lo + hi) / 2

    # --- files ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, ``{"name": ..., "parts": [...]}`` (what datasets store)."""
        return {"name": self.name, "parts": [p.to_dict() for p in self.parts]}

    def to_json(self) -> str:
        """:meth:`to_dict` as a JSON string."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, value: Mapping[str, Any]) -> Layout:
        """Inverse of :meth:`to_dict`.

        Raises:
            LayoutError: for anything that is not a valid layout.
        """
        if not isinstance(value, Mapping) or not isinstance(value.get("parts"), list):
            raise LayoutError(f"layout must be a JSON object with a 'parts' list, got {value!r}")
        unknown = sorted(set(value) - {"name", "parts"})
        if unknown:
            raise LayoutError(f"layout has unknown keys {unknown} (allowed: name, parts)")
        fields = {"name", "kind", "start", "size", "arm", "low", "high"}
        parts = []
        for i, p in enumerate(value["parts"]):
            if not isinstance(p, Mapping):
                raise LayoutError(f"layout part {i} must be a JSON object, got {p!r}")
            bad = sorted(set(p) - fields)
            missing = sorted({"name", "kind", "start", "size"} - set(p))
            if bad or missing:
                raise LayoutError(
                    f"layout part {i} ({p.get('name')!r}): unknown keys {bad}, missing keys {missing} "
                    f"(fields: {sorted(fields)})"
                )
            parts.append(Part(**{k: tuple(v) if isinstance(v, list) else v for k, v in p.items()}))
        return cls(tuple(parts), str(value.get("name", "custom")))

    @classmethod
    def from_json(cls, text: str) -> Layout:
        """Inverse of :meth:`to_json`.

        Raises:
            LayoutError: for text that is not JSON or not a layout.
        """
        try:
            value = json.loads(text)
        except (TypeError, json.JSONDecodeError) as err:
            raise LayoutError(f"layout is not valid JSON ({err})") from None
        return cls.from_dict(value)


def layout_from_attr(value: Any, where: str) -> Layout:
    """The layout stored as a dataset attribute, :data:`SINGLE_ARM` when there is none.

    Args:
        value: the attribute (a dict, a JSON string, or None for a dataset written before
            layouts were stored).
        where: what to name in an error (file and attribute).

    Raises:
        LayoutError: for a value that is not a layout, naming ``where``.
    """
    if value is None:
        return SINGLE_ARM
    try:
        return Layout.from_json(value) if isinstance(value, str) else Layout.from_dict(value)
    except LayoutError as err:
        raise LayoutError(f"{where}: {err}") from None


def _arm(prefix: str, arm: str, start: int, hand: str = "gripper", fingers: int = 1) -> tuple[Part, Part]:
    pose = Part(f"{prefix}ee_pose" if hand == "gripper" else "hand_pose", "ee_pose", start, _POSE_SIZE, arm)
    kind: PartKind = "gripper" if hand == "gripper" else "joints"
    return pose, Part(f"{prefix}{hand}", kind, start + _POSE_SIZE, fingers, arm)


SINGLE_ARM = Layout(_arm("", "", 0), "single_arm")
"""8-D: ``ee_pose`` [0:7] (x, y, z, qw, qx, qy, qz), ``gripper`` [7]; every task's layout
before layouts were data, and what a dataset without a stored layout holds."""

BIMANUAL = Layout((*_arm("left_", "left", 0), *_arm("right_", "right", 8)), "bimanual")
"""16-D: ``left_ee_pose`` [0:7], ``left_gripper`` [7], ``right_ee_pose`` [8:15], ``right_gripper`` [15]."""


def DEXTEROUS_HAND(n_fingers: int) -> Layout:  # noqa: N802 -- reads as the constant it stands beside
    """``7 + n_fingers``-D: ``hand_pose`` [0:7] (moves with the object), ``finger_joints`` (copied).

    Raises:
        LayoutError: for ``n_fingers`` that is not a positive integer.
    """
    if isinstance(n_fingers, bool) or not isinstance(n_fingers, int) or n_fingers < 1:
        raise LayoutError(f"DEXTEROUS_HAND: n_fingers must be a positive integer, got {n_fingers!r}")
    return Layout(_arm("", "", 0, "finger_joints", n_fingers), f"dexterous_hand_{n_fingers}")
