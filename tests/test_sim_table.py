import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import sim_table  # noqa: E402

torch.set_num_threads(1)

TASK = "DemoGen/PickCube-v0"
# A DP3 small enough that 13 steps and 2 short episodes take seconds.
TINY = {
    "down_dims": (16, 32),
    "encoder_channels": (16, 32),
    "encoder_output_dim": 16,
    "state_mlp_dims": (16,),
    "diffusion_step_embed_dim": 16,
    "batch_size": 16,
    "lr_warmup_steps": 5,
}


def tiny_plan(**changes):
    values = dict(
        mode="test",
        tasks=(TASK,),
        settings=("source1", "demogen"),
        seeds=(0,),
        config_name="cpu",
        config_overrides=TINY,
        budget=200,
        episodes=2,
        generated=4,
        max_episode_steps=30,
    )
    values.update(changes)
    return sim_table.Plan(**values)


def forbid(monkeypatch, *names):
    """Make the script's heavy functions fail if called (the cache must make them unnecessary)."""
    for name in names:

        def boom(*args, _name=name, **kwargs):
            raise AssertionError(f"{_name} called although the result is cached")

        monkeypatch.setattr(sim_table, name, boom)


def fake_record(plan, cell, rate):
    return {
        "identity": sim_table.cell_identity(plan, cell),
        "train": {"steps": plan.steps(), "obs_action_pairs": plan.budget, "seconds": 12.0, "device": "cpu"},
        "eval": {
            "success_rate": rate,
            "successes": round(rate * plan.episodes),
            "episodes": plan.episodes,
            "seconds": 3.0,
        },
    }


def fake_data(plan, workdir):
    """A data.json whose entries match the plan, with their (empty) dataset folders."""
    root = sim_table.task_dir(workdir, TASK) / "data"
    index = {}
    for name in plan.datasets():
        (root / f"{name}.zarr").mkdir(parents=True)
        index[name] = {
            "path": str(root / f"{name}.zarr"),
            "identity": sim_table.data_identity(plan, TASK, name),
            "episodes": 4 if name == "generated_ok" else 1,
            "pairs": 200 if name == "generated_ok" else 50,
            "seconds": 1.0,
        }
    index["generated_ok"].update(generated=4, kept=4, generate_s=2.0, validate_s=3.0)
    sim_table.write_json(root / "data.json", index)


def test_plan_counts_and_generated_demos_per_object_count():
    plan = sim_table.Plan(
        "quick", ("DemoGen/PickCube-v0", "DemoGen/StackCube-v0"), sim_table.SETTINGS, (0, 1, 2), "cpu"
    )
    assert len(plan.cells()) == 2 * 4 * 3
    assert plan.n_generated("DemoGen/PickCube-v0") == 100
    assert plan.n_generated("DemoGen/StackCube-v0") == 200
    assert plan.datasets() == ["source_1", "generated_ok", "sources_10", "sources_25"]
    assert tiny_plan(settings=("demogen",)).datasets() == ["source_1", "generated_ok"]
    scaled = sim_table.Plan("quick", plan.tasks, sim_table.SETTINGS, (0,), "cpu", generated_scale=3)
    assert scaled.n_generated("DemoGen/PickCube-v0") == 300 and scaled.n_generated("DemoGen/StackCube-v0") == 600


def test_shards_partition_the_cells_and_write_no_section(tmp_path, monkeypatch):
    plan = sim_table.Plan(
        "quick", ("DemoGen/PickCube-v0", "DemoGen/StackCube-v0"), sim_table.SETTINGS, (0, 1, 2), "cpu"
    )
    seen = []
    fake = {"train": {"steps": 1, "seconds": 0.0}, "eval": {"successes": 0, "episodes": 1, "seconds": 0.0}}
    monkeypatch.setattr(sim_table, "prepare_data", lambda *a, **k: {})
    monkeypatch.setattr(sim_table, "run_cell", lambda plan, workdir, cell, *a, **k: seen.append(cell) or fake)
    for k in range(3):
        sim_table.run(plan, tmp_path, None, shard=(k, 3))
    assert sorted(seen, key=plan.cells().index) == plan.cells() and len(set(seen)) == len(seen)
    assert not (tmp_path / "RESULTS.md").exists()


def test_cached_cells_are_reused_and_a_changed_plan_is_not(tmp_path, monkeypatch):
    plan = tiny_plan()
    fake_data(plan, tmp_path)
    for cell, rate in zip(plan.cells(), (0.5, 1.0), strict=True):
        sim_table.write_json(sim_table.cell_path(tmp_path, cell), fake_record(plan, cell, rate))
    forbid(monkeypatch, "train", "evaluate", "collect", "run_generation", "validate_dataset")
    results = tmp_path / "RESULTS.md"
    records = sim_table.run(plan, tmp_path, results, command="cmd")
    assert [r["eval"]["success_rate"] for r in records.values()] == [0.5, 1.0]
    assert "| PickCube | 50/50 | 100/100 |" in results.read_text()
    # Another budget is another experiment: nothing cached applies.
    other = tiny_plan(budget=400)
    assert {sim_table.cell_state(other, tmp_path, c) for c in other.cells()} == {"todo"}
    assert {sim_table.cell_state(plan, tmp_path, c) for c in plan.cells()} == {"done"}


def test_section_text_on_fake_results(tmp_path):
    plan = sim_table.Plan(
        "quick", ("DemoGen/PickCube-v0", "DemoGen/StackCube-v0"), sim_table.SETTINGS, (0, 1, 2), "cpu", budget=30_000
    )
    pick, stack = "DemoGen/PickCube-v0", "DemoGen/StackCube-v0"
    rates = {
        (pick, "source1"): (0.1, 0.2, 0.3),
        (pick, "demogen"): (0.8, 0.9, 1.0),
        (pick, "sources10"): (0.5, 0.6, 0.7),
        (stack, "source1"): (0.5, 0.7),  # 2 of 3 seeds done
        (stack, "demogen"): (0.6, 0.8, 0.7),
    }
    records = {}
    for cell in plan.cells():
        r = rates.get((cell.task, cell.setting), ())
        if cell.seed < len(r):
            records[cell] = fake_record(plan, cell, r[cell.seed])
    text = sim_table.section_text(plan, records, {}, {stack: "DatasetError: nothing kept"})
    lines = text.splitlines()
    assert "| task | 1 source | DemoGen (1 source) | 10 sources | 25 sources |" in lines
    assert "| PickCube | 30/20 | 100/90 | 70/60 | – |" in lines
    assert "| StackCube (failed, see below) | 70/60 (2/3 seeds) | 80/70 | – | – |" in lines
    # Means over tasks of the per-task max and avg; `*`: a task lacks that setting.
    assert "| mean over tasks (this run) | **50/40** | **90/80** | **70/60*** | – |" in lines
    assert "| paper: DP3, mean over 8 tasks | 16/13 | 91/88 | 70/68 | 94/91 |" in lines
    assert "30,000 obs-action pairs" in text and "938 steps x batch 32" in text
    assert "only the successful ones were kept" in text
    assert "100 / 200 demos per task" in text
    assert "StackCube: DatasetError: nothing kept" in text
    # The section goes to the injected file, and replaces itself there on a rewrite.
    path = tmp_path / "RESULTS.md"
    path.write_text("# Benchmark results\n\n<!-- Other:start -->\n## Other\nkeep me\n<!-- Other:end -->\n")
    for _ in range(2):
        sim_table.write_section(sim_table.SECTION, "cmd", text, path)
    written = path.read_text()
    assert written.count(f"## {sim_table.SECTION}") == 1 and "keep me" in written


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, monkeypatch, capsys):
    forbid(monkeypatch, "train", "evaluate", "collect", "run_generation", "validate_dataset")
    assert sim_table.main(["--quick", "--dry-run", "--workdir", str(tmp_path), "--env", "PickCube"]) == 0
    out = capsys.readouterr().out
    assert "1 tasks x 4 settings x 3 seeds = 12 cells" in out
    assert "30,000 obs-action pairs = 938 steps" in out
    assert "cache: 0 done, 0 trained, 12 todo" in out
    assert "generated_ok (300 generated, validated)" in out  # the quick plan makes 3x the paper's demos
    assert not any(tmp_path.iterdir())


def test_tiny_table_end_to_end_then_fully_cached(tmp_path, monkeypatch):
    plan = tiny_plan()
    results = tmp_path / "RESULTS.md"
    first = sim_table.run(plan, tmp_path / "work", results, command="cmd")
    assert len(first) == 2
    for cell in plan.cells():
        cached = json.loads(sim_table.cell_path(tmp_path / "work", cell).read_text())
        assert cached["identity"] == sim_table.cell_identity(plan, cell)
        assert cached["train"]["steps"] == 13 and cached["train"]["obs_action_pairs"] == 13 * 16
        assert cached["eval"]["episodes"] == 2 and 0 <= cached["eval"]["success_rate"] <= 1
        assert (sim_table.run_dir(tmp_path / "work", cell) / "eval.json").is_file()
    data = json.loads((tmp_path / "work" / "PickCube" / "data" / "data.json").read_text())
    assert data["generated_ok"]["generated"] == 4 and 0 < data["generated_ok"]["kept"] <= 4
    text = results.read_text()
    assert f"## {sim_table.SECTION}" in text and "| PickCube |" in text

    forbid(monkeypatch, "train", "evaluate", "collect", "run_generation", "validate_dataset")
    second = sim_table.run(plan, tmp_path / "work", results, command="cmd")
    assert second == first


@pytest.mark.parametrize("bad", [["--set", "nope=1"], ["--env", "NoSuchTask"], ["--shard", "2/2"], ["--shard", "x"]])
def test_bad_arguments_fail_before_any_work(tmp_path, bad):
    with pytest.raises(SystemExit):
        sim_table.main(["--quick", "--dry-run", "--workdir", str(tmp_path), *bad])


def test_the_reproduce_line_names_the_runs_not_the_report():
    line = sim_table.reproduce_command(
        ["--quick", "--threads", "1", "--shard=1/2", "--env", "StackCube", "--report-only"]
    )
    assert line.startswith("python benchmarks/sim_table.py --quick --env StackCube` in one process")
    assert "--shard K/2" in line and line.endswith("--quick --env StackCube --report-only")
    assert "1/2" not in line and line.count("--threads") == 1
