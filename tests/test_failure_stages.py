"""The failure-stages study: a table cell's evaluation rerun with the stages protocol, checked against the cell."""

import json
import shutil
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1]))
from demogen_gym.experts.collect import collect  # noqa: E402
from demogen_gym.learning import evaluation  # noqa: E402
from demogen_gym.learning.training import train  # noqa: E402
from studies.failure_stages import failure_stages  # noqa: E402

torch.set_num_threads(1)

ENV = "DemoGen/PickCube-v0"
LIMIT = 20  # steps per episode: a barely trained policy fails them all, which is what the stages explain


@pytest.fixture(scope="module")
def table(tmp_path_factory, tiny_dp3):
    """A finished cell as sim_table leaves it: the cell file, and the checkpoint in the runs folder."""
    root = tmp_path_factory.mktemp("stages")
    collect(ENV, episodes=2, seed=0, out=root / "src.zarr", progress=False)
    cfg = tiny_dp3()
    ckpt = train([root / "src.zarr"], root / "train", cfg, obs_action_pairs=20 * 16, seed=0, progress=False).checkpoint
    run = root / "runs" / "quick" / "PickCube" / "demogen_seed0_30k"
    run.mkdir(parents=True)
    shutil.copy(ckpt, run / "ckpt.pt")
    first = evaluation.evaluate(ENV, str(run / "ckpt.pt"), 2, 0, max_episode_steps=LIMIT, progress=False)
    cell = {
        "task": ENV,
        "setting": "demogen",
        "seed": 0,
        "mode": "quick",
        "commit": "abc1234",
        "eval": {"per_episode": [int(r.success) for r in first.results]},
        "identity": {"episodes": 2, "eval_seed": 0, "max_episode_steps": LIMIT},
    }
    cells = root / "results" / "quick" / "PickCube"
    cells.mkdir(parents=True)
    (cells / "demogen_seed0_30k.json").write_text(json.dumps(cell))
    # A floor table's cell that is the flat one (same_as): its checkpoint is the flat cell's.
    (cells / "demogen_seed0_30k_e1.json").write_text(json.dumps({**cell, "same_as": "demogen_seed0_30k.json"}))
    return root, cells


def test_a_cell_is_rerun_with_its_stages_checked_against_its_file_then_skipped(table, tmp_path, monkeypatch, capsys):
    root, cells = table
    out, results = tmp_path / "out", tmp_path / "RESULTS.md"
    argv = ["--runs-dir", str(root / "runs"), "--out", str(out), "--results", str(results)]
    assert failure_stages.main(["--cells", str(cells / "demogen_seed0_30k_e1.json"), *argv]) == 0
    (saved,) = failure_stages.load(out)
    assert saved["per_episode"] == saved["cell_per_episode"]  # deterministic: the same episodes again
    assert saved["cell"] == "PickCube/demogen_seed0_30k_e1.json" and saved["cell_commit"] == "abc1234"
    (cube,) = [v for k, v in saved["stages"].items() if k != "thresholds_mm"]
    assert sum(cube["failures_by_stage"].values()) == 2 - sum(saved["per_episode"])
    assert len(saved["episodes"]) == 2 and all("closest_mm" in next(iter(e.values())) for e in saved["episodes"])
    text = results.read_text()
    assert (
        "## Where the policies fail" in text
        and "| PickCube/demogen_seed0_30k_e1 (DemoGen, project defaults (1 source)) |" in text
    )
    assert "2/2 | cube |" in text  # both episodes as in the cell file

    def boom(*args, **kwargs):
        raise AssertionError("evaluated again although the rerun file exists")

    monkeypatch.setattr(evaluation, "evaluate", boom)
    assert failure_stages.main(["--cells", str(cells / "demogen_seed0_30k_e1.json"), *argv]) == 0
    assert failure_stages.main(["--report-only", *argv]) == 0
    assert "1 reruns" in capsys.readouterr().out


@pytest.mark.parametrize(
    "content, message",
    [
        ("{not json", "not a readable cell file"),
        ('{"task": "x"}', "not a finished sim_table cell (no 'eval' / 'identity')"),
    ],
)
def test_a_bad_cell_file_is_one_line_before_any_work(tmp_path, content, message, capsys):
    bad = tmp_path / "quick" / "PickCube" / "cell.json"
    bad.parent.mkdir(parents=True)
    bad.write_text(content)
    with pytest.raises(SystemExit) as err:
        failure_stages.main(["--cells", str(bad), "--runs-dir", str(tmp_path), "--out", str(tmp_path / "o")])
    assert err.value.code == 2 and message in capsys.readouterr().err.strip().splitlines()[-1]


def test_a_cell_without_its_checkpoint_says_so(table, tmp_path, capsys):
    _, cells = table
    with pytest.raises(SystemExit):
        failure_stages.main(["--cells", str(cells / "demogen_seed0_30k.json"), "--runs-dir", str(tmp_path / "none")])
    assert "demogen_seed0_30k/ckpt.pt is not kept" in capsys.readouterr().err


def test_an_object_the_successes_leave_in_place_is_left_out_of_the_section():
    def episode(peg, ring):
        return {"peg": {"stage": peg}, "ring": {"stage": ring}}

    stages = {"failures_by_stage": {"not reached": 1, "reached": 0, "moved": 0, "lifted": 1}}
    result = {
        "cell": "Assembly/demogen_seed0_30k_e1.json",
        "setting": "demogen",
        "seed": 0,
        "commit": "abc1234",
        "per_episode": [1, 0, 0],
        "cell_per_episode": [1, 0, 1],
        "episodes": [episode("not reached", "lifted"), episode("not reached", "lifted"), episode("reached", "reached")],
        "stages": {
            "thresholds_mm": {},
            "peg": {**stages, "closest_mm_failed": 130.0, "closest_mm_succeeded": 131.0, "approach_offset_mm": None},
            "ring": {
                **stages,
                "closest_mm_failed": 100.0,
                "closest_mm_succeeded": 99.0,
                "approach_offset_mm": [1, -2, 0],
            },
        },
    }
    text = failure_stages.section([result])
    assert "| 1/3 | 2/3 | ring | 1 | 0 | 0 | 1 | 100 / 99 | +1 / -2 |" in text
    assert "| peg |" not in text and "leave in place (peg)" in text
    # No success: nothing says which objects the task leaves in place, so every object stays.
    text = failure_stages.section([{**result, "per_episode": [0, 0, 0], "cell_per_episode": [0, 0, 0]}])
    assert "| peg |" in text and "leave in place" not in text
