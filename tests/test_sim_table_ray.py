"""benchmarks/sim_table.py --workers N: the table's cells as Ray tasks give the cells of one process."""

import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import sim_table  # noqa: E402
from simtable import core  # noqa: E402

from tests.test_sim_table import options, tiny_plan  # noqa: E402

torch.set_num_threads(1)  # as each Ray worker (and each --jobs process) runs


def _measured(record):
    """What a cell measures (not when, where or how fast)."""
    return {
        "train": {k: record["train"][k] for k in ("budget", "steps", "obs_action_pairs", "final_loss")},
        "eval": {k: record["eval"][k] for k in ("successes", "episodes", "per_episode")},
        "identity": record["identity"],
        "config_hash": record["config_hash"],
    }


@pytest.mark.slow
def test_two_ray_workers_run_the_cells_of_one_process(tmp_path):
    ray = pytest.importorskip("ray")
    plan = tiny_plan(settings=("source1",), seeds=(0, 1))
    one = core.run(plan, options(tmp_path, results=tmp_path / "one", runs=tmp_path / "runs_one"))
    try:
        two = core.run(plan, options(tmp_path, results=tmp_path / "two", runs=tmp_path / "runs_two", workers=2))
    finally:
        ray.shutdown()
    assert len(one) == len(two) == 2
    for cell in plan.cells():
        assert _measured(one[cell]) == _measured(two[cell])
        saved = json.loads(core.cell_path(tmp_path / "two", plan, cell).read_text())
        assert _measured(saved) == _measured(two[cell])


def test_workers_and_jobs_together_are_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        sim_table.main(["--quick", "--dry-run", "--results-dir", str(tmp_path), "--jobs", "2", "--workers", "2"])
    assert "give one of them" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        sim_table.main(["--quick", "--dry-run", "--results-dir", str(tmp_path), "--workers", "0"])
    assert "--workers must be positive, got 0" in capsys.readouterr().err


def test_workers_are_how_a_run_goes_not_what_it_measures():
    assert sim_table.plan_options(["--quick", "--workers", "8", "--ray-address", "ray://head:10001"]) == ["--quick"]
    # The dry run of a Ray table is the plan of any other run.
    assert sim_table.reproduce_command(["--quick", "--workers", "4"]).startswith(
        "python benchmarks/sim_table.py --quick --jobs 2"
    )
