"""Target object configurations: grid or random over a workspace, perturbation, nearest source.

The paper's perturbation scheme multiplies each target by a 3 x 3 grid of small shifts.
:func:`widen_yaw` applies the generation config's ``object_yaw`` (the orientation extension):
the targets of a source then turn its objects as well as moving them.

A configuration is a ``(K, 7)`` array of object poses in the task's object order; a batch
of them is ``(M, K, 7)``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import WorkspaceError
from demogen_gym.geometry.workspace import ObjectRange, Workspace

__all__ = [
    "object_grid",
    "grid_targets",
    "random_targets",
    "perturb_targets",
    "validate_targets",
    "nearest_source",
    "widen_yaw",
]


def _as_config(workspace: Workspace, poses: dict[str, NDArray[np.float64]]) -> NDArray[np.float64]:
    return np.stack([poses[n] for n in workspace.names])


def _yaw_steps(obj: ObjectRange, g: int) -> NDArray[np.float64]:
    """``g`` yaws evenly over the object's yaw interval (one, its low end, when it is a point).

    A full turn (``[-pi, pi]``) leaves out its end, which is its start again.
    """
    lo, hi = obj.yaw
    if hi - lo <= 1e-9 or g == 1:
        return np.array([lo if hi - lo <= 1e-9 else (lo + hi) / 2])
    full_turn = hi - lo >= 2 * np.pi - 1e-6
    return np.linspace(lo, hi, g, endpoint=not full_turn)


def object_grid(obj: ObjectRange, g: int, yaw: bool = False) -> list[NDArray[np.float64]]:
    """The ``g x g`` uniform grid of poses over one object's x-y range.

    Cell ``(i, j)`` (``i`` along x, ``j`` along y) is item ``i * g + j``; the grid includes
    the range's corners, and ``g = 1`` is the range's centre. Without ``yaw`` every pose is
    at the low end of the yaw interval (yaw 0 for the tasks' headline ranges); with it, an
    object whose yaw interval is not a point gets ``g`` yaws per cell (see
    :func:`_yaw_steps`), cell ``(i, j, k)`` at item ``(i * g + j) * g + k``.

    Raises:
        ValueError: if ``g`` is not positive.
    """
    if g <= 0:
        raise ValueError(f"grid size must be positive, got {g}")
    xs = np.linspace(obj.low[0], obj.high[0], g) if g > 1 else np.array([obj.center[0]])
    ys = np.linspace(obj.low[1], obj.high[1], g) if g > 1 else np.array([obj.center[1]])
    yaws = _yaw_steps(obj, g) if yaw else np.array([obj.yaw[0]])
    return [obj.pose(x, y, a) for x in xs for y in ys for a in yaws]


def _turns(obj: ObjectRange) -> bool:
    return obj.yaw[1] - obj.yaw[0] > 1e-9


def grid_targets(workspace: Workspace, n: int) -> NDArray[np.float64]:
    """``n`` configurations on a regular grid over every object's range, yaw included.

    Each object gets ``g`` values per dimension it varies in (x, y, and yaw where its yaw
    interval is not a point), with ``g = ceil(n ** (1 / D))`` for ``D`` such dimensions in
    all; the product over objects, without overlapping pairs, is thinned evenly to ``n``.

    Raises:
        WorkspaceError: if fewer than ``n`` non-overlapping grid configurations exist.
    """
    if n <= 0:
        raise ValueError(f"number of targets must be positive, got {n}")
    dims = sum(3 if _turns(o) else 2 for o in workspace.objects)
    g = max(1, int(np.ceil(n ** (1.0 / dims) - 1e-9)))
    while True:
        per_object = [object_grid(o, g, yaw=True) for o in workspace.objects]
        configs = [
            np.stack(c)
            for c in itertools.product(*per_object)
            if workspace.overlapping(dict(zip(workspace.names, c, strict=True))) is None
        ]
        if len(configs) >= n or g > 50:
            break
        g += 1
    if len(configs) < n:
        raise WorkspaceError(f"only {len(configs)} non-overlapping grid configurations exist, {n} asked")
    pick = np.linspace(0, len(configs) - 1, n).round().astype(int)
    return np.stack([configs[i] for i in pick])


def widen_yaw(
    workspace: Workspace, object_yaw: Sequence[float] | Mapping[str, Sequence[float]], source: str = "the source"
) -> Workspace:
    """The generation workspace with the config's ``object_yaw`` (degrees) as its yaw intervals.

    ``object_yaw`` is one ``[lo, hi]`` pair, for every object that can turn in its scene
    (whose ``yaw_limit`` is not a point: a round peg's is), or ``{name: [lo, hi]}``. The
    interval replaces the object's generation yaw interval (yaw 0 in every MetaWorld task's
    headline range, so this is a widening there) and must lie within its ``yaw_limit``.

    Raises:
        WorkspaceError: naming the object, the interval and the limit (and ``source``, whose
            stored workspace holds the limits), or when no object can turn.
        UnknownObjectError: for a table entry that is not an object of the task.
    """
    if isinstance(object_yaw, Mapping):
        per_object = {name: tuple(v) for name, v in object_yaw.items()}
    else:
        turnable = [o.name for o in workspace.objects if o.yaw_limit[1] - o.yaw_limit[0] > 1e-9]
        if not turnable:
            raise WorkspaceError(
                f"object_yaw {list(object_yaw)}: no object of {list(workspace.names)} can turn in its scene "
                f"(their yaw_limits as stored with {source} are points; a source collected before its task "
                "declared yaw limits must be collected again)"
            )
        per_object = {name: tuple(object_yaw) for name in turnable}
    try:
        return workspace.with_yaw({n: (np.radians(lo), np.radians(hi)) for n, (lo, hi) in per_object.items()})
    except WorkspaceError as err:
        raise WorkspaceError(f"object_yaw: {err} (yaw_limit as stored with {source})") from None


def random_targets(workspace: Workspace, n: int, seed: int) -> NDArray[np.float64]:
    """``n`` uniformly random non-overlapping configurations (deterministic under ``seed``)."""
    if n <= 0:
        raise ValueError(f"number of targets must be positive, got {n}")
    rng = np.random.default_rng(seed)
    return np.stack([_as_config(workspace, workspace.sample(rng)) for _ in range(n)])


def perturb_targets(targets: ArrayLike, workspace: Workspace, offset: float = 0.015) -> NDArray[np.float64]:
    """The paper's perturbation: each target × a 3 × 3 grid of ``±offset`` x-y shifts.

    All objects of a target shift together; shifted positions are clipped into the
    workspace, and a shift that makes objects overlap is dropped.
    """
    targets = np.asarray(targets, float)
    lows = np.stack([o.low for o in workspace.objects])
    highs = np.stack([o.high for o in workspace.objects])
    out = []
    for config in targets:
        for dx in (-offset, 0.0, offset):
            for dy in (-offset, 0.0, offset):
                c = config.copy()
                c[:, :2] = np.clip(c[:, :2] + [dx, dy], lows, highs)
                if workspace.overlapping(dict(zip(workspace.names, c, strict=True))) is None:
                    out.append(c)
    return np.stack(out)


def validate_targets(targets: ArrayLike, workspace: Workspace) -> NDArray[np.float64]:
    """Check every configuration against the workspace.

    Raises:
        WorkspaceError: naming the target index, the object, the value and the range.
    """
    targets = np.asarray(targets, float)
    k = len(workspace.objects)
    if targets.ndim != 3 or targets.shape[1:] != (k, 7):
        raise WorkspaceError(f"targets must be (M, K={k}, 7) object poses {list(workspace.names)}, got {targets.shape}")
    for i, config in enumerate(targets):
        try:
            workspace.validate(dict(zip(workspace.names, config, strict=True)))
        except WorkspaceError as err:
            raise WorkspaceError(f"target {i}: {err} (generation range)") from None
    return targets


def nearest_source(target: ArrayLike, source_poses: Sequence[ArrayLike]) -> int:
    """Index of the source whose initial configuration is nearest (summed x-y distance)."""
    target = np.asarray(target, float)
    dists = [np.linalg.norm(np.asarray(p)[:, :2] - target[:, :2], axis=1).sum() for p in source_poses]
    return int(np.argmin(dists))
