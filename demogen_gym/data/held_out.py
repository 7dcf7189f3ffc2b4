"""Held-out evaluation: object configurations that no training data was made at.

An evaluation that places its objects where a source demo was recorded, a generated demo was
aimed or a calibration run was executed measures recall, not generalisation. This module draws
evaluation configurations from a stream of their own and keeps each one away from every
configuration of the training side, given as :class:`HoldOut` sets:

* a **source** demo is an execution at its object configuration; a configuration whose every
  object lies within ``radius`` (x-y) of the same object in a source is refused
  (:data:`SOURCE_RADIUS`, 1 cm, by default);
* a **generated** demo is aimed at its target configuration; the generator's targets cover
  the generation range densely by design (300 targets over 48 x 48 cm), so only a copy of
  one, within :data:`TARGET_RADIUS` (1 mm), is refused.

The distance between two configurations is the largest x-y distance over their objects
(:func:`configuration_distance`): "within 1 cm" means every object within 1 cm of its
counterpart. Draws are sequential, so the first ``k`` configurations of a larger set are
those of a smaller one with the same hold-out.

Example:
    >>> import numpy as np
    >>> from demogen_gym.geometry.workspace import ObjectRange, Workspace
    >>> ws = Workspace((ObjectRange("cube", (0.0, 0.6), (0.4, 0.4), 0.02),))
    >>> source = HoldOut("source", reset_configurations(ws, [0]), SOURCE_RADIUS)
    >>> configs = held_out_configurations(ws, 5, EVALUATION_SEED, [source])
    >>> bool(nearest_distance(as_configurations(ws, configs), source).min() > SOURCE_RADIUS)
    True
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import ProtocolError
from demogen_gym.geometry.workspace import Workspace

__all__ = [
    "EVALUATION_SEED",
    "SOURCE_RADIUS",
    "TARGET_RADIUS",
    "HoldOut",
    "configuration_distance",
    "configurations_digest",
    "held_out_configurations",
    "nearest_distance",
    "reset_configurations",
    "as_configurations",
]

EVALUATION_SEED = 1_000_000
"""The evaluation's default seed: its reset seeds (``seed + i``) stay clear of collection seeds (0, 1, ...)."""
SOURCE_RADIUS = 0.01
"""How close (m, x-y, every object) an evaluation configuration may not come to an executed demo's."""
TARGET_RADIUS = 0.001
"""How close (m) it may not come to a generated demo's target: a copy, not a neighbour (see the module docstring)."""
_STREAM = 0xE7A1
"""Salt of the evaluation's stream: ``default_rng([_STREAM, seed])`` is no reset's ``default_rng(seed)``."""
MAX_DRAWS = 200
"""Draws per wanted configuration before the hold-out is declared to leave no room."""


@dataclass(frozen=True)
class HoldOut:
    """Configurations the evaluation keeps away from.

    Attributes:
        name: what they are (``"sources"``, ``"generated targets"``, a dataset path), for messages.
        configurations: ``(k, n_objects, 7)`` object poses, objects in the workspace's order.
        radius: an evaluation configuration whose every object lies within this x-y distance (m)
            of the same object in one of them is refused.
        recipe: how the configurations were made (JSON-able), for the protocol record.
    """

    name: str
    configurations: NDArray[np.float64]
    radius: float
    recipe: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        configs = np.asarray(self.configurations, np.float64)
        if configs.ndim != 3 or configs.shape[2] != 7:
            raise ProtocolError(
                f"hold-out {self.name!r}: configurations must be (k, n_objects, 7), got {configs.shape}"
            )
        if not np.isfinite(configs).all():
            raise ProtocolError(f"hold-out {self.name!r}: configurations must be finite")
        if not (np.isfinite(self.radius) and self.radius >= 0):
            raise ProtocolError(f"hold-out {self.name!r}: radius must be a non-negative number (m), got {self.radius}")
        object.__setattr__(self, "configurations", configs)

    def to_json(self) -> dict[str, Any]:
        """The record of this hold-out: name, radius, count, recipe and the configurations' digest."""
        return {
            "name": self.name,
            "radius_m": self.radius,
            "configurations": len(self.configurations),
            "digest": configurations_digest(self.configurations),
            **({"recipe": dict(self.recipe)} if self.recipe else {}),
        }


def as_configurations(workspace: Workspace, poses: Iterable[Mapping[str, ArrayLike]]) -> NDArray[np.float64]:
    """``{name: pose}`` configurations as one ``(k, n_objects, 7)`` array in the workspace's object order."""
    rows = [np.stack([np.asarray(p[name], np.float64) for name in workspace.names]) for p in poses]
    return np.stack(rows) if rows else np.zeros((0, len(workspace.names), 7))


def reset_configurations(workspace: Workspace, seeds: Iterable[int]) -> NDArray[np.float64]:
    """``(k, n_objects, 7)``: where ``env.reset(seed=s)`` of an env with this workspace places the objects.

    A task env seeds its generator as Gymnasium does (``default_rng(s)``) and samples its
    workspace first (``tests/test_held_out.py`` checks this against every task's env).
    """
    return as_configurations(workspace, (workspace.sample(np.random.default_rng(int(s))) for s in seeds))


def configuration_distance(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``(m, k)``: for configurations ``a`` ``(m, n, >=2)`` and ``b`` ``(k, n, >=2)``, the largest x-y distance.

    The largest over the objects: two configurations are within ``d`` when every object is.
    """
    a, b = np.asarray(a, np.float64)[..., :2], np.asarray(b, np.float64)[..., :2]
    if a.shape[1:] != b.shape[1:]:
        raise ProtocolError(f"configurations of {a.shape[1]} and {b.shape[1]} objects cannot be compared")
    return np.linalg.norm(a[:, None] - b[None], axis=-1).max(axis=-1)


def nearest_distance(configurations: ArrayLike, hold_out: HoldOut) -> NDArray[np.float64]:
    """Per configuration ``(m, n, 7)``, the distance (m) to the nearest of ``hold_out``'s (inf if it has none)."""
    configurations = np.asarray(configurations, np.float64)
    if not len(hold_out.configurations):
        return np.full(len(configurations), np.inf)
    return configuration_distance(configurations, hold_out.configurations).min(axis=1)


def held_out_configurations(
    workspace: Workspace, episodes: int, seed: int, hold_out: Sequence[HoldOut] = ()
) -> list[dict[str, NDArray[np.float64]]]:
    """``episodes`` configurations drawn from the evaluation's own stream, none near a hold-out set.

    Args:
        workspace: the object ranges to draw from (the evaluation range).
        episodes: how many.
        seed: the stream's seed (the same seed, workspace and hold-out give the same list).
        hold_out: the training side's configurations.

    Raises:
        ProtocolError: when the hold-out leaves too little room: ``MAX_DRAWS`` draws per wanted
            configuration found too few (the message names the set that refused the most).
    """
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    for h in hold_out:
        if h.configurations.shape[1] != len(workspace.names):
            raise ProtocolError(
                f"hold-out {h.name!r} has configurations of {h.configurations.shape[1]} objects; the workspace has "
                f"{len(workspace.names)} ({list(workspace.names)})"
            )
    rng = np.random.default_rng([_STREAM, int(seed)])
    out: list[dict[str, NDArray[np.float64]]] = []
    refused = dict.fromkeys((h.name for h in hold_out), 0)
    for _ in range(MAX_DRAWS * episodes):
        poses = workspace.sample(rng)
        config = as_configurations(workspace, [poses])
        near = [h for h in hold_out if nearest_distance(config, h)[0] <= h.radius]
        if not near:
            out.append(poses)
            if len(out) == episodes:
                return out
        for h in near:
            refused[h.name] += 1
    worst = max(refused, key=refused.get)
    raise ProtocolError(
        f"found {len(out)} of {episodes} evaluation configurations clear of the hold-out in {MAX_DRAWS * episodes} "
        f"draws; {worst!r} refused {refused[worst]} of them: its radius leaves too little of the range"
    )


def configurations_digest(configurations: ArrayLike) -> str:
    """A short hash of configurations, rounded to 1 um so that the last bits of a float do not count."""
    arr = np.round(np.asarray(configurations, np.float64), 6) + 0.0  # + 0.0: no negative zero
    return hashlib.sha256(arr.tobytes() + str(arr.shape).encode()).hexdigest()[:16]
