"""studies/gap_by_distance/gap_by_distance.py: the real cloud's parts against the synthetic one."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
from demogen_gym.data import keys  # noqa: E402
from studies.gap_by_distance import gap_by_distance  # noqa: E402


def test_each_part_gets_its_own_distance_to_the_synthetic_cloud():
    # EE at the origin; a hand point 5 cm from it, two arm points 30 cm away, one object point.
    real = np.array([[0.05, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, -0.2]])
    obs = {
        keys.POINT_CLOUD: real,
        keys.POINT_LABELS: np.array([0, 0, 0, 1]),
        keys.AGENT_POS: np.zeros(8),
    }
    # The synthetic cloud: the hand exact, the arm 4 mm off, the object 10 mm off.
    synthetic = real + np.array([[0, 0, 0], [0.004, 0, 0], [0, 0.004, 0], [0, 0, 0.01]])
    out = {k: [] for k in gap_by_distance.PARTS}
    assert gap_by_distance._parts(obs, synthetic, out) == 0.5  # 2 of 4 points on the arm
    assert np.allclose([out["hand"][0], out["arm"][0], out["objects"][0]], [0.0, 4.0, 10.0])
    # A frame without object points adds nothing for the objects.
    obs[keys.POINT_LABELS] = np.zeros(4, int)
    gap_by_distance._parts(obs, synthetic, out)
    assert len(out["objects"]) == 1 and len(out["arm"]) == 2


def test_a_missing_evaluation_cell_is_refused_before_the_replays(tmp_path, monkeypatch, capsys):
    # The replays take minutes; a mistyped --eval-report used to fail only after them.
    data = tmp_path / "gen.zarr"
    data.mkdir()
    monkeypatch.setattr(gap_by_distance, "measure", lambda *a: pytest.fail("replayed before checking the inputs"))
    argv = [
        "gap_by_distance.py",
        "--dataset",
        str(data),
        "--source",
        str(data),
        "--eval-report",
        str(tmp_path / "no.json"),
    ]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit):
        gap_by_distance.main()
    assert f"{tmp_path / 'no.json'}: no such file" in capsys.readouterr().err
