"""Intervals for success rates: a two-level bootstrap over training seeds and evaluation episodes.

A success rate measured on 3 training seeds x 50 episodes carries two kinds of noise: which
policy the seed trained (seeds differ by tens of points on hard tasks) and which episodes it
was evaluated on. A verdict from the mean alone reads noise as a difference. Here every
figure gets a percentile interval from resampling both, and a goal's verdict comes from the
interval of the difference (or ratio) it names:

* per task and setting: seeds resampled with replacement, then each resampled seed's episodes
  resampled with replacement; the replicate is the mean success;
* between settings of one task: the **episode indices are drawn once per replicate and shared**
  by every setting (all policies of a task are evaluated on the same configurations, so the
  comparison is paired by configuration); seeds are drawn per setting (seed ``k`` of two
  settings trained on different data and are not paired);
* a mean over tasks: the tasks' replicates averaged (tasks are resampled independently).

:func:`verdict` says ``met`` when the interval clears the goal, ``missed`` when it lies below
it and ``undecided`` otherwise.

Example:
    >>> import numpy as np
    >>> a = np.array([[1] * 45 + [0] * 5] * 3)  # 3 seeds x 50 episodes, 90 %
    >>> b = np.array([[1] * 25 + [0] * 25] * 3)  # 50 %
    >>> reps = task_replicates({"a": a, "b": b}, replicates=2000, seed=0)
    >>> lo, hi = interval(reps["a"] - reps["b"])
    >>> verdict(lo, hi, 0.0)
    'met'
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["REPLICATES", "LEVEL", "task_replicates", "mean_replicates", "interval", "verdict"]

REPLICATES = 10_000
"""Bootstrap replicates of a report: the interval ends move by well under a point between rng seeds."""
LEVEL = 0.95


def _successes(matrix: ArrayLike, name: str) -> NDArray[np.float64]:
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2 or m.size == 0:
        raise ValueError(f"{name}: successes must be a non-empty (seeds, episodes) matrix, got shape {m.shape}")
    if not np.isin(m, (0.0, 1.0)).all():
        raise ValueError(f"{name}: successes must be 0 or 1")
    return m


def task_replicates(
    successes: Mapping[str, ArrayLike], replicates: int = REPLICATES, seed: int = 0
) -> dict[str, NDArray[np.float64]]:
    """Bootstrap replicates of each setting's mean success on one task.

    Args:
        successes: per setting a ``(seeds, episodes)`` 0/1 matrix; every setting has the same
            episodes (the same configurations, in the same order), seeds may differ in number.
        replicates: how many.
        seed: the resampling's seed (the same inputs and seed give the same replicates).

    Returns:
        Per setting ``(replicates,)`` mean successes; replicate ``r`` of every setting used the
        same episode indices.

    Raises:
        ValueError: for matrices that are not 0/1, or settings with different episode counts.
    """
    mats = {name: _successes(m, name) for name, m in successes.items()}
    if not mats:
        return {}
    episodes = {m.shape[1] for m in mats.values()}
    if len(episodes) != 1:
        raise ValueError(f"every setting of a task must have the same episodes, got counts {sorted(episodes)}")
    (n_ep,) = episodes
    rng = np.random.default_rng(seed)
    ep = rng.integers(0, n_ep, size=(replicates, n_ep))  # shared: paired by configuration
    out = {}
    for name, m in mats.items():
        n_seeds = m.shape[0]
        seeds = rng.integers(0, n_seeds, size=(replicates, n_seeds))
        # picked[r, s, e] = m[seeds[r, s], ep[r, e]]
        picked = m[seeds[:, :, None], ep[:, None, :]]
        out[name] = picked.mean(axis=(1, 2))
    return out


def mean_replicates(per_task: Sequence[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Replicates of the mean over tasks: the tasks' replicates averaged replicate by replicate."""
    if not per_task:
        raise ValueError("a mean over tasks needs at least one task")
    return np.mean(np.stack(per_task), axis=0)


def interval(replicates: ArrayLike, level: float = LEVEL) -> tuple[float, float]:
    """The central percentile interval of ``replicates`` (``nan`` replicates are dropped; all-nan gives nan).

    The ends are order statistics (no interpolation), so that a ratio's infinite replicates
    (a denominator of zero) give an infinite end, not ``nan``.
    """
    r = np.asarray(replicates, dtype=np.float64)
    r = r[~np.isnan(r)]
    if not r.size:
        return float("nan"), float("nan")
    tail = (1 - level) / 2
    lo, hi = np.quantile(r, [tail, 1 - tail], method="inverted_cdf")
    return float(lo), float(hi)


def verdict(lo: float, hi: float, goal: float) -> str:
    """``met`` if the interval ``[lo, hi]`` lies at or above ``goal``, ``missed`` if below it, else ``undecided``."""
    if np.isnan(lo) or np.isnan(hi):
        return "undecided"
    if lo >= goal:
        return "met"
    if hi < goal:
        return "missed"
    return "undecided"
