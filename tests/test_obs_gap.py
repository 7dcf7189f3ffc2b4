import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
from studies.obs_gap import obs_gap  # noqa: E402


def test_each_input_swaps_only_what_it_names():
    t_len, n = 5, 4
    syn = SimpleNamespace(point_cloud=np.zeros((t_len, n, 3)), agent_pos=np.zeros((t_len, 8)))
    clouds, proprio = np.ones((t_len, n, 3)), np.ones((t_len, 8))
    got = obs_gap.inputs(syn, clouds, proprio, t=3, to=2)
    assert list(got) == list(obs_gap.INPUTS)
    pc_real = {k: bool(np.all(pc == 1)) for k, (pc, _) in got.items()}
    assert pc_real == {k: k in ("real cloud", "real") for k in obs_gap.INPUTS}
    # Which proprio channels are measured: none, none, the position, the quaternion, all, all.
    measured = {k: np.flatnonzero(ap[-1] == 1).tolist() for k, (_, ap) in got.items()}
    assert measured["synthetic"] == measured["real cloud"] == []
    assert measured["real position"] == [0, 1, 2]
    assert measured["real quaternion"] == [3, 4, 5, 6]
    assert measured["real proprio"] == measured["real"] == list(range(8))
    # The history ends at frame t; before frame 0 it repeats frame 0, as an env's reset padding does.
    syn.agent_pos[:, 0] = np.arange(t_len)
    assert obs_gap.inputs(syn, clouds, proprio, t=3, to=2)["synthetic"][1][:, 0].tolist() == [2, 3]
    assert obs_gap.inputs(syn, clouds, proprio, t=0, to=2)["synthetic"][1][:, 0].tolist() == [0, 0]


def test_bad_paths_get_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "missing.zarr"
    with pytest.raises(SystemExit) as exit_info:
        obs_gap.main(["--dataset", str(missing), "--ckpt", "a=ckpt.pt", "--no-write"])
    assert exit_info.value.code == 2
    assert str(missing) in capsys.readouterr().err
    with pytest.raises(SystemExit):
        obs_gap.main(["--dataset", str(missing), "--ckpt", "no-name", "--no-write"])
    assert "NAME=PATH" in capsys.readouterr().err


def test_the_report_gives_the_bias_beside_the_spread():
    errs = {k: [1.0, 3.0] for k in obs_gap.INPUTS}
    signed = {k: [np.array([1.0, -2.0, 0.0]), np.array([3.0, -4.0, 0.0])] for k in obs_gap.INPUTS}
    result = {
        "env_id": "DemoGen/PickCube-v0",
        "errors": {"a": errs},
        "signed": {"a": signed},
        "gap_mm": np.array([1.0, 2.0]),
        "gap_deg": np.array([0.5, 0.5]),
        "gap_xyz": np.array([[1.0, 0.0, 0.0], [3.0, -2.0, 0.0]]),
    }
    text = obs_gap.report(result, {"a": "a.pt"}, "d.zarr", 1, 1, 2)
    assert "| a | " + " | ".join(["+2.0 / -3.0 / +0.0"] * len(obs_gap.INPUTS)) + " |" in text
    assert "its mean, x / y / z: +2.0 / -1.0 / +0.0 mm." in text


def test_each_task_has_its_own_section():
    assert obs_gap.section_name("DemoGen/PickCube-v0") == "Policy input gap: PickCube"
