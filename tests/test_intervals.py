"""Intervals: coverage of the two-level bootstrap on a known truth, pairing, and the verdict rule."""

import numpy as np
import pytest

from demogen_gym.learning.intervals import interval, mean_replicates, task_replicates, verdict


def test_the_interval_covers_the_true_rate_about_95_percent_of_the_time():
    """3 seeds whose policies differ (true rates 0.5, 0.6, 0.7 around a 0.6 mean) x 50 episodes each."""
    rng = np.random.default_rng(0)
    trials, hits = 300, 0
    for t in range(trials):
        seed_rates = np.clip(rng.normal(0.6, 0.1, size=3), 0, 1)  # the seed's policy is drawn too
        m = (rng.random((3, 50)) < seed_rates[:, None]).astype(float)
        lo, hi = interval(task_replicates({"x": m}, replicates=2000, seed=t)["x"])
        hits += lo <= 0.6 <= hi
    # A percentile bootstrap on 3 seeds under-covers somewhat; it must stay near its nominal 95 %.
    assert 0.80 <= hits / trials <= 0.99


def test_episodes_are_paired_across_settings_so_a_shared_failure_cancels():
    base = np.zeros((3, 50))
    base[:, :40] = 1  # 80 %
    better = base.copy()
    better[:, 40:42] = 1  # the same episodes plus two: 84 %
    reps = task_replicates({"a": better, "b": base}, replicates=4000, seed=1)
    lo, hi = interval(reps["a"] - reps["b"])
    assert lo >= 0 and hi <= 0.1  # paired: the difference is never negative
    assert verdict(lo, hi, 0.0) == "met"
    unpaired_lo, _ = interval(reps["a"] - np.random.default_rng(2).permutation(reps["b"]))
    assert unpaired_lo < 0  # unpaired, the same data straddle zero


def test_verdicts_and_the_mean_over_tasks():
    assert verdict(0.01, 0.2, 0.0) == "met" and verdict(-0.2, -0.01, 0.0) == "missed"
    assert verdict(-0.1, 0.1, 0.0) == "undecided" and verdict(float("nan"), 1.0, 0.0) == "undecided"
    assert verdict(4.0, 9.0, 4.0) == "met"  # at the goal counts
    np.testing.assert_allclose(mean_replicates([np.array([0.0, 1.0]), np.array([1.0, 1.0])]), [0.5, 1.0])
    lo, hi = interval(np.array([1.0, 2.0, np.inf]), level=0.5)
    assert lo == 1.0 and hi == np.inf  # a ratio over a zero stays infinite, not nan
    with pytest.raises(ValueError, match="same episodes"):
        task_replicates({"a": np.ones((1, 3)), "b": np.ones((1, 4))})
    with pytest.raises(ValueError, match="0 or 1"):
        task_replicates({"a": np.full((1, 3), 0.5)})
