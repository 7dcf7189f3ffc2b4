import json
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import sim_table  # noqa: E402
from simtable import core, report  # noqa: E402

torch.set_num_threads(1)

TASK = "DemoGen/PickCube-v0"
STACK = "DemoGen/StackCube-v0"
LIFT = "DemoGen/RobosuiteLift-v0"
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
HEAVY = ("train", "evaluate", "collect", "run_generation", "validate_dataset")


def tiny_plan(**changes):
    values = dict(
        mode="test",
        tasks=(TASK,),
        settings=("source1", "demogen"),
        seeds=(0,),
        config_name="cpu",
        config_overrides=TINY,
        budgets=(200,),
        episodes=2,
        generated=4,
        max_episode_steps=30,
    )
    values.update(changes)
    return core.Plan(**values)


def options(tmp_path, **changes):
    values = dict(results=tmp_path / "results", data=tmp_path / "data", runs=tmp_path / "runs")
    values.update(changes)
    return core.Options(**values)


def forbid(monkeypatch, *names):
    """Make the heavy functions fail if called (the cell files must make them unnecessary)."""
    for name in names:

        def boom(*args, _name=name, **kwargs):
            raise AssertionError(f"{_name} called although the result is cached")

        monkeypatch.setattr(core, name, boom)


@pytest.fixture
def no_camera(monkeypatch):
    """The generation as it was before camera-aware synthesis: a config without ``visibility``."""
    monkeypatch.setattr(core.generation_cli, "_generation_config", lambda cfg, *a, **k: SimpleNamespace())


@pytest.fixture
def with_camera(monkeypatch):
    """A generation that forwards ``visibility`` (the field another change adds)."""
    monkeypatch.setattr(
        core.generation_cli,
        "_generation_config",
        lambda cfg, *a, **k: SimpleNamespace(visibility=cfg.get("visibility")),
    )


@pytest.fixture
def fake_training(monkeypatch):
    """train / evaluate stand-ins (a 1-byte checkpoint, alternating successes); returns the budgets trained."""
    budgets = []

    def train(datasets, out, cfg, budget, seed, device, progress=False):
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "ckpt.pt").write_bytes(b"x")
        budgets.append(budget)
        steps = math.ceil(budget / cfg.batch_size)
        return SimpleNamespace(steps=steps, obs_action_pairs=steps * cfg.batch_size, seconds=0.1, losses=(0.5,))

    def evaluate(task, ckpt, episodes, seed, **kwargs):
        results = [SimpleNamespace(success=i % 2 == 0) for i in range(episodes)]
        return SimpleNamespace(
            episodes=episodes, success_rate=sum(r.success for r in results) / episodes, seconds=0.1, results=results
        )

    monkeypatch.setattr(core, "train", train)
    monkeypatch.setattr(core, "evaluate", evaluate)
    return budgets


FAKE_DATA = {
    "source_1": {"path": "s1", "episodes": 1, "pairs": 50},
    "generated_ok": {"path": "g", "episodes": 4, "pairs": 300, "generated": 4, "kept": 4, "generate_s": 2.0},
    "sources_10": {"path": "s10", "episodes": 10, "pairs": 500},
    "sources_25": {"path": "s25", "episodes": 25, "pairs": 1200},
}


def fake_record(plan, cell, rate, generation_s=None):
    """A cell file's content as run_cell writes it (only what the report reads, plus the hash)."""
    return {
        "task": cell.task,
        "setting": cell.setting,
        "seed": cell.seed,
        "budget": cell.budget,
        "config_hash": core.config_hash(plan, cell),
        "commit": "abc1234",
        "wall_s": 20.0,
        "data": {"episodes": 4, "pairs": 300, "generated": 4, "kept": 3, "generate_s": generation_s},
        "generation_s": generation_s,
        "train": {"budget": cell.budget, "steps": plan.steps(cell.budget), "seconds": 12.0, "device": "cpu"},
        "eval": {
            "success_rate": rate,
            "successes": round(rate * plan.episodes),
            "episodes": plan.episodes,
            "per_episode": [],
            "seconds": 3.0,
        },
    }


def test_plan_has_every_task_and_setting_and_generated_demos_per_object_count(no_camera):
    args = sim_table.build_parser().parse_args(["--quick"])
    plan = sim_table.plan_from_args(args)
    assert len(plan.tasks) == 11 and len(plan.cells()) == 11 * 8 * 3
    assert plan.settings == (
        "source1",
        "demogen",
        "demogen_camera",
        "demogen_response",
        "demogen_arm",
        "demogen_simarm",
        "sources10",
        "sources25",
    )
    paper = sim_table.plan_from_args(sim_table.build_parser().parse_args([]))
    assert paper.config_name == "paper" and paper.min_epochs == 2000 and paper.episodes == 50
    assert paper.config().horizon == 4 and paper.config().n_obs_steps == 2 and paper.config().n_action_steps == 3
    base = core.Plan("quick", (TASK, STACK, LIFT), core.SETTINGS, (0,), "cpu")
    assert [base.n_generated(t) for t in base.tasks] == [100, 200, 100]
    assert base.n_generated("DemoGen/RobosuiteNutAssembly-v0") == 200
    assert base.datasets() == [
        "source_1",
        "generated_ok",
        "generated_camera_ok",
        "generated_response_ok",
        "generated_arm_ok",
        "generated_simarm_ok",
        "sources_10",
        "sources_25",
    ]
    assert tiny_plan(settings=("demogen",)).datasets() == ["source_1", "generated_ok"]
    study = sim_table.plan_from_args(sim_table.build_parser().parse_args(["--quick", "--budget-study"]))
    assert study.tasks == (TASK, STACK) and study.budgets == (15_000, 30_000, 60_000, 120_000)
    assert len(study.cells()) == 2 * 5 * 3 * 4
    # The study's 30k cells are the quick table's: the same files, the same hash.
    table = sim_table.plan_from_args(args)
    cell = core.Cell(TASK, "demogen", 0, 30_000)
    assert core.cell_path(Path("r"), study, cell) == core.cell_path(Path("r"), table, cell)
    assert core.config_hash(study, cell) == core.config_hash(table, cell)


def test_write_json_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "a" / "cell.json"
    core.write_json(path, {"x": 1})
    assert json.loads(path.read_text()) == {"x": 1} and [p.name for p in path.parent.iterdir()] == ["cell.json"]

    def killed(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(core.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        core.write_json(tmp_path / "b" / "cell.json", {"x": 2})
    assert not (tmp_path / "b" / "cell.json").exists()  # only the hidden temporary, never a finished-looking file


def test_cell_file_is_written_then_skipped_and_a_new_config_hash_recomputes(tmp_path, monkeypatch, fake_training):
    plan, opts = tiny_plan(), options(tmp_path)
    cell = plan.cells()[1]
    record = core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs)
    path = tmp_path / "results" / "test" / "PickCube" / "demogen_seed0_200.json"
    assert json.loads(path.read_text()) == record
    assert record["config_hash"] == core.config_hash(plan, cell) and len(record["config_hash"]) == 16
    assert record["eval"] == {"successes": 1, "episodes": 2, "success_rate": 0.5, "per_episode": [1, 0], "seconds": 0.1}
    assert record["generation_s"] == 2.0 and record["data"]["pairs"] == 300 and record["train"]["budget"] == 200
    assert record["commit"] and record["wall_s"] >= 0
    assert not list(path.parent.glob(".*.tmp"))
    assert core.cell_state(plan, opts.results, opts.runs, cell) == "done"

    forbid(monkeypatch, *HEAVY)
    assert core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs) == record
    # Another DP3 config is another experiment: same file name, other hash -> recomputed and replaced.
    other = tiny_plan(config_overrides={**TINY, "lr": 3e-4})
    assert core.config_hash(other, cell) != record["config_hash"]
    assert core.cell_state(other, opts.results, opts.runs, cell) == "stale"
    assert core.cached_cell(other, opts.results, cell) is None
    assert core.load_cells(other, opts.results) == {}


def test_a_changed_hash_trains_again_and_a_finished_training_is_not_repeated(tmp_path, monkeypatch, fake_training):
    plan, opts = tiny_plan(), options(tmp_path)
    cell = plan.cells()[0]
    core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs)
    other = tiny_plan(episodes=4)
    core.run_cell(other, cell, FAKE_DATA, opts.results, opts.runs)
    assert fake_training == [200, 200]
    assert json.loads(core.cell_path(opts.results, plan, cell).read_text())["eval"]["episodes"] == 4
    # Killed between training and evaluation: the next run evaluates without training.
    third = tiny_plan(episodes=6)
    core.write_json(
        core.run_dir(opts.runs, third, cell) / "train.json",
        {"config_hash": core.config_hash(third, cell), "train": {"budget": 200}},
    )
    (core.run_dir(opts.runs, third, cell) / "ckpt.pt").write_bytes(b"x")
    assert core.cell_state(third, opts.results, opts.runs, cell) == "trained"
    forbid(monkeypatch, "train")
    assert core.run_cell(third, cell, FAKE_DATA, opts.results, opts.runs)["eval"]["episodes"] == 6


def test_min_epochs_raises_every_setting_to_the_same_budget(tmp_path, fake_training):
    plan = tiny_plan(settings=("source1", "demogen", "sources25"), min_epochs=10)
    opts = options(tmp_path)
    for cell in plan.cells():
        assert core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs)["train"]["budget"] == 12_000
    assert fake_training == [12_000] * 3  # 10 epochs of the largest dataset (25 sources, 1,200 pairs)
    assert core.cell_path(opts.results, plan, plan.cells()[0]).name == "source1_seed0_200_e10.json"


def test_a_floor_cell_the_floor_does_not_raise_is_the_flat_cell_not_a_second_training(
    tmp_path, monkeypatch, fake_training, no_camera
):
    flat, opts = tiny_plan(budgets=(2000,)), options(tmp_path)
    floor = tiny_plan(budgets=(2000,), min_epochs=1)  # 1 pass = 1,200 pairs < 2,000: the floor does not bind
    raised = tiny_plan(budgets=(2000,), min_epochs=2)  # 2,400 > 2,000: another training
    source, demogen = flat.cells()
    flat_record = core.run_cell(flat, demogen, FAKE_DATA, opts.results, opts.runs)
    forbid(monkeypatch, "train", "evaluate")
    twin = core.run_cell(floor, demogen, FAKE_DATA, opts.results, opts.runs)
    assert twin["same_as"] == "demogen_seed0_2k.json" and twin["eval"] == flat_record["eval"]
    assert twin["config_hash"] == core.config_hash(floor, demogen) != flat_record["config_hash"]
    assert json.loads(core.cell_path(opts.results, floor, demogen).read_text()) == twin
    assert core.load_cells(floor, opts.results) == {demogen: twin}
    with pytest.raises(AssertionError, match="train called"):  # no flat cell: computed
        core.run_cell(floor, source, FAKE_DATA, opts.results, opts.runs)
    with pytest.raises(AssertionError, match="train called"):  # the floor raises the budget: computed
        core.run_cell(raised, demogen, FAKE_DATA, opts.results, opts.runs)
    text = report.table_text(floor, {demogen: twin})
    assert "1 of the 1 cells are the flat-budget table's own" in text
    assert "| all tasks |" not in text  # it cost nothing here: no time row


def test_a_flat_cell_takes_a_floor_cell_computed_first_only_where_that_floor_left_its_budget(
    tmp_path, monkeypatch, fake_training, no_camera
):
    flat, opts = tiny_plan(budgets=(2000,)), options(tmp_path)
    floor = tiny_plan(budgets=(2000,), min_epochs=1)  # 1 pass = 1,200 pairs < 2,000: the same training
    raised = tiny_plan(budgets=(2000,), min_epochs=2)  # 2,400 > 2,000: another training
    source, demogen = flat.cells()
    floor_record = core.run_cell(floor, demogen, FAKE_DATA, opts.results, opts.runs)
    core.run_cell(raised, source, FAKE_DATA, opts.results, opts.runs)
    forbid(monkeypatch, "train", "evaluate")
    twin = core.run_cell(flat, demogen, FAKE_DATA, opts.results, opts.runs)
    assert twin["same_as"] == "demogen_seed0_2k_e1.json" and twin["eval"] == floor_record["eval"]
    assert twin["config_hash"] == core.config_hash(flat, demogen) != floor_record["config_hash"]
    assert core.load_cells(flat, opts.results) == {demogen: twin}
    with pytest.raises(AssertionError, match="train called"):  # its only floor cell trained for 2,400 pairs
        core.run_cell(flat, source, FAKE_DATA, opts.results, opts.runs)
    # A floor cell of another identity (here another evaluation) is not this cell's twin.
    other = tiny_plan(budgets=(2000,), episodes=4)
    with pytest.raises(AssertionError, match="train called"):
        core.run_cell(other, other.cells()[1], FAKE_DATA, opts.results, opts.runs)
    # A twin is never taken from a twin (the 2-epoch flat twin would chain back to nothing real).
    core.write_json(
        core.cell_path(opts.results, raised, demogen), {**twin, "config_hash": core.config_hash(raised, demogen)}
    )
    core.cell_path(opts.results, floor, demogen).unlink()
    core.cell_path(opts.results, flat, demogen).unlink()
    with pytest.raises(AssertionError, match="train called"):
        core.run_cell(flat, demogen, FAKE_DATA, opts.results, opts.runs)
    text = report.table_text(flat, {demogen: twin})
    assert "1 of the 1 cells are an epoch-floor table's own" in text


def test_a_min_epochs_cell_has_one_budget_and_hash_whichever_settings_a_run_has(tmp_path):
    """A table filled by ``--settings sources25`` then the rest must not mix budgets under one hash."""
    full = tiny_plan(settings=core.SETTINGS, min_epochs=10)
    alone = tiny_plan(settings=("sources25",), min_epochs=10)
    (cell,) = alone.cells()
    assert core.config_hash(alone, cell) == core.config_hash(full, cell)
    assert "generated_ok" in alone.datasets() and "sources_10" in alone.datasets()  # built for the budget
    assert core.resolved_budget(alone, cell, FAKE_DATA) == core.resolved_budget(full, cell, FAKE_DATA) == 12_000
    few = {k: v for k, v in FAKE_DATA.items() if k != "generated_ok"}
    with pytest.raises(ValueError, match=r"10-epoch budget of PickCube needs the data \['generated_ok'\] built"):
        core.resolved_budget(alone, cell, few)
    assert tiny_plan(settings=("sources25",)).datasets() == ["sources_25"]  # no epoch floor: its own data only


def test_shards_partition_the_cells(tmp_path, monkeypatch, no_camera):
    plan = core.Plan("quick", (TASK, STACK), core.SETTINGS, (0, 1, 2), "cpu")
    seen = []
    fake = {
        "wall_s": 0.0,
        "train": {"steps": 1, "seconds": 0.0},
        "eval": {"successes": 0, "episodes": 1, "seconds": 0.0},
    }
    monkeypatch.setattr(core, "prepare_data", lambda *a, **k: {})
    monkeypatch.setattr(core, "run_cell", lambda plan, cell, *a, **k: seen.append(cell) or fake)
    for k in range(3):
        core.run(plan, options(tmp_path), shard=(k, 3))
    # camera-aware and response orientation: unavailable without the generation's visibility, skipped
    runnable = [c for c in plan.cells() if c.setting not in core.VARIANTS]
    assert sorted(seen) == sorted(runnable) and len(set(seen)) == len(seen)


def test_camera_cells_skip_with_a_message_while_the_generation_has_no_visibility(
    tmp_path, monkeypatch, capsys, no_camera
):
    plan = tiny_plan(settings=("demogen_camera",))
    assert not core.visibility_supported()
    assert core.generation_config("generated_ok") == {}
    with pytest.raises(core.SettingUnavailable, match="camera-aware synthesis is not available"):
        core.data_identity(plan, TASK, "generated_camera_ok")
    forbid(monkeypatch, *HEAVY)
    assert core.run(plan, options(tmp_path)) == {}
    assert "camera-aware synthesis is not available in this checkout" in capsys.readouterr().out
    assert core.cell_state(plan, tmp_path / "results", tmp_path / "runs", plan.cells()[0]) == "unavailable"


def _index_a_built_source(plan, tmp_path):
    """Index the task's one-source dataset as built (an empty folder), so that only the generation is left to run."""
    source = {"path": str(tmp_path / "s.zarr"), "identity": core.data_identity(plan, TASK, "source_1"), "content": "-"}
    index = {f"source_1-{core.digest(source['identity'])}": source}
    core.write_json(tmp_path / "data" / "PickCube" / "data.json", index)
    (tmp_path / "s.zarr").mkdir()


def test_camera_setting_passes_visibility_through_the_generation_config(tmp_path, monkeypatch, with_camera):
    assert core.visibility_supported()
    plan = tiny_plan(settings=("demogen", "demogen_camera"))
    plain = core.data_identity(plan, TASK, "generated_ok")
    camera = core.data_identity(plan, TASK, "generated_camera_ok")
    assert plain["config"] == {"visibility": "none"} and camera["config"] == {"visibility": "camera"}
    cells = plan.cells()
    assert core.config_hash(plan, cells[0]) != core.config_hash(plan, cells[1])
    given = []

    class Stop(Exception):
        pass

    def run_generation(args, out, **kwargs):
        given.append((args.config, Path(out).name))
        raise Stop

    monkeypatch.setattr(core, "run_generation", run_generation)
    _index_a_built_source(plan, tmp_path)
    with pytest.raises(Stop):
        core.prepare_data(plan, tmp_path / "data", TASK, names=["generated_camera_ok"])
    assert given == [({"visibility": "camera"}, f"generated_camera_ok-{core.digest(camera)}.all.zarr")]


def test_report_checks_the_goals_for_every_variant_too_and_compares_it_with_plain(tmp_path, with_camera):
    settings = ("source1", "demogen", "demogen_camera", "demogen_response", "sources25")
    plan = core.Plan("quick", (TASK,), settings, (0,), "cpu", budgets=(30_000,))
    results = tmp_path / "results"
    rates = {"source1": 0.2, "demogen": 0.5, "demogen_camera": 0.7, "demogen_response": 0.9, "sources25": 0.8}
    for cell in plan.cells():
        gen = 3.0 if cell.setting.startswith("demogen") else None
        core.write_json(core.cell_path(results, plan, cell), fake_record(plan, cell, rates[cell.setting], gen))
    text = report.table_text(plan, core.load_cells(plan, results))
    assert "| generation (s): plain / camera / response |" in text
    assert "- DemoGen (1 source) >= 25 sources: 50 vs 80 % (-30 points)" in text
    assert "- DemoGen response orientation (1 source) >= 25 sources: 90 vs 80 % (+10 points)" in text
    assert "- DemoGen response orientation (1 source) >= 4x 1 source: 90 vs 20 % = 4.5x" in text
    assert "DemoGen response orientation (1 source) against DemoGen (1 source) per task" in text
    assert "- DemoGen camera-aware (1 source) >= 25 sources: 70 vs 80 % (-10 points)" in text
    assert "DemoGen camera-aware (1 source) against DemoGen (1 source) per task" in text


def test_response_setting_is_its_own_dataset_and_leaves_the_plain_cells_alone(tmp_path, monkeypatch, with_camera):
    plan = tiny_plan(settings=("demogen", "demogen_response"), min_epochs=1)
    plain = core.data_identity(plan, TASK, "generated_ok")
    response = core.data_identity(plan, TASK, "generated_response_ok")
    # The plain data keep the identity (and so the cells their hash) they were made under before the variant.
    assert plain["config"] == {"visibility": "none"}
    assert response["config"] == {"visibility": "none", "ee_orientation": "response"}
    assert "generated_response_ok" not in core.EPOCH_DATASETS  # same demos: the budget stays the plain table's
    plain_cell, response_cell = (c for c in plan.cells() if c.seed == 0)
    alone = tiny_plan(settings=("demogen",), min_epochs=1)
    assert core.config_hash(plan, plain_cell) == core.config_hash(alone, plain_cell)
    assert core.config_hash(plan, plain_cell) != core.config_hash(plan, response_cell)
    given = []

    class Stop(Exception):
        pass

    def run_generation(args, out, **kwargs):
        given.append(args.config)
        raise Stop

    monkeypatch.setattr(core, "run_generation", run_generation)
    _index_a_built_source(plan, tmp_path)
    with pytest.raises(Stop):
        core.prepare_data(plan, tmp_path / "data", TASK, names=["generated_response_ok"])
    assert given == [{"visibility": "none", "ee_orientation": "response"}]


def test_arm_setting_calibrates_from_the_one_source_and_hands_the_model_file_to_the_generation(
    tmp_path, monkeypatch, with_camera
):
    plan = tiny_plan(settings=("demogen", "demogen_arm"), min_epochs=1)
    arm = core.data_identity(plan, TASK, "generated_arm_ok")
    # The identity names the calibration, not a file path: it is the same on every machine.
    calibration = {"runs": 10, "seed": 1000, "source_residual": True}
    assert arm["config"] == {"visibility": "none", "arm_identification": calibration}
    assert "generated_arm_ok" not in core.EPOCH_DATASETS
    calls, given = [], []

    class Stop(Exception):
        pass

    def calibrate_arm(source, runs, seed, source_residual):
        calls.append((Path(source).name, runs, seed, source_residual))
        return "model"

    def save_arm_model(model, path):
        assert model == "model"
        Path(path).write_text("{}")
        return Path(path)

    def run_generation(args, out, **kwargs):
        given.append((args.config, Path(out).name))
        raise Stop

    monkeypatch.setattr(core, "calibrate_arm", calibrate_arm)
    monkeypatch.setattr(core, "save_arm_model", save_arm_model)
    monkeypatch.setattr(core, "run_generation", run_generation)
    _index_a_built_source(plan, tmp_path)
    with pytest.raises(Stop):
        core.prepare_data(plan, tmp_path / "data", TASK, names=["generated_arm_ok"])
    key = f"generated_arm_ok-{core.digest(arm)}"
    assert calls == [("s.zarr", 10, 1000, True)]
    model_path = tmp_path / "data" / "PickCube" / f"{key}.arm.json"
    assert given == [({"visibility": "none", "arm_model": str(model_path)}, f"{key}.all.zarr")]
    assert model_path.exists()


def test_the_generation_column_gives_the_newest_build_and_names_its_machine(no_camera):
    plan = core.Plan("quick", (TASK, STACK), ("demogen", "sources25"), (0, 1), "cpu", budgets=(30_000,))
    old, new, stack = core.Cell(TASK, "demogen", 0, 30_000), core.Cell(TASK, "demogen", 1, 30_000), None
    records = {old: fake_record(plan, old, 0.5, 17.0), new: fake_record(plan, new, 0.5, 6.0)}
    records[old]["finished"] = "2026-12-15T17:24:04+0000"  # a build on an older machine, no machine recorded
    records[new].update(finished="2026-12-16T01:02:41+0000")
    records[new]["data"]["machine"] = "AMD EPYC 7B13"
    stack = core.Cell(STACK, "demogen", 0, 30_000)
    records[stack] = fake_record(plan, stack, 0.5, 9.0)
    records[stack]["data"]["machine"] = "AMD EPYC 7B13"
    text = report.table_text(plan, records)
    assert "| PickCube | 50/50 | … | 6 |" in text and "| StackCube | 50/50 (1/2 seeds) | … | 9 |" in text
    assert "measured on: AMD EPYC 7B13 (2 figures)." in text
    del records[new]
    assert "| PickCube | 50/50 (1/2 seeds) | … | 17 |" in report.table_text(plan, records)
    assert "a machine that older cell files do not name (1 figure)" in report.table_text(plan, records)


def test_the_report_says_whether_the_cells_of_one_recipe_trained_on_one_build_of_their_data(no_camera):
    plan = core.Plan("quick", (TASK,), ("demogen", "sources25"), (0, 1), "cpu", budgets=(30_000,))
    cells = [core.Cell(TASK, s, k, 30_000) for s in ("demogen", "sources25") for k in (0, 1)]
    records = {c: fake_record(plan, c, 0.5) for c in cells}
    assert "no cell file names the content hash" in report.table_text(plan, records)
    for c in cells:
        records[c]["data"]["content"] = f"{c.setting}-a"
    assert "4 of the 4 cells name the content hash of their data; every task and setting" in report.table_text(
        plan, records
    )
    records[cells[1]]["data"]["content"] = "demogen-b"  # seed 1 trained on a rebuild that came out different
    assert "**cells of one recipe trained on different data**: PickCube DemoGen (1 source) (2 builds)." in (
        report.table_text(plan, records)
    )


def test_report_from_fake_cell_files_with_missing_cells(tmp_path, no_camera):
    settings = tuple(s for s in core.SETTINGS if s not in ("demogen_response", "demogen_arm", "demogen_simarm"))
    plan = core.Plan("quick", (TASK, STACK, LIFT), settings, (0, 1, 2), "cpu", budgets=(30_000,))
    rates = {
        (TASK, "source1"): (0.1, 0.2, 0.3),
        (TASK, "demogen"): (0.8, 0.9, 1.0),
        (TASK, "sources10"): (0.5, 0.6, 0.7),
        (STACK, "source1"): (0.5, 0.7),  # 2 of 3 seeds done
        (STACK, "demogen"): (0.6, 0.8, 0.7),
        (LIFT, "sources25"): (1.0, 0.9, 0.8),
    }
    results = tmp_path / "results"
    for cell in plan.cells():
        r = rates.get((cell.task, cell.setting), ())
        if cell.seed < len(r):
            gen = {TASK: 4.0, STACK: 9.0}.get(cell.task) if cell.setting == "demogen" else None
            core.write_json(core.cell_path(results, plan, cell), fake_record(plan, cell, r[cell.seed], gen))
    # A file of another config is not this plan's result.
    stale = core.Cell(LIFT, "source1", 0, 30_000)
    core.write_json(core.cell_path(results, plan, stale), {**fake_record(plan, stale, 1.0), "config_hash": "other"})
    records = core.load_cells(plan, results)
    assert len(records) == 3 + 3 + 3 + 2 + 3 + 3
    lines = report.table_text(plan, records, ["cmd a", "cmd b"]).splitlines()
    head = (
        "| task | 1 source | DemoGen (1 source) | DemoGen camera-aware (1 source) | 10 sources | 25 sources "
        "| generation (s): plain / camera |"
    )
    assert head in lines
    assert "| PickCube | 30/20 | 100/90 | … | 70/60 | … | 4 / … |" in lines
    assert "| StackCube | 70/60 (2/3 seeds) | 80/70 | … | … | … | 9 / … |" in lines
    assert "| RobosuiteLift | … | … | … | … | 100/90 | … / … |" in lines
    # Means over tasks of the per-task max and avg, with how many tasks they cover.
    assert "| mean over the 2 MetaWorld tasks | **50/40** | **90/80** | … | **70/60** (1/2 tasks) | … | |" in lines
    assert "| mean over the 1 robosuite tasks | … | … | … | … | **100/90** | |" in lines
    assert "| paper: DP3, mean over its 8 tasks | 16/13 | 91/88 | – | 70/68 | 94/91 | |" in lines
    text = "\n".join(lines)
    assert "Mode `quick`: 17/45 cells done" in text
    assert "30,000 obs-action pairs** for every setting (938 steps x batch 32)" in text
    assert "only the successful ones were kept" in text and "- `cmd a`" in text
    assert "has no `visibility` option" in text


def test_report_only_writes_the_section_and_the_budget_plot_from_the_cell_files(tmp_path, monkeypatch, no_camera):
    forbid(monkeypatch, *HEAVY)
    parser = sim_table.build_parser()
    study = sim_table.plan_from_args(parser.parse_args(["--quick", "--budget-study"]))
    results = tmp_path / "results"
    for cell in study.cells():
        if cell.setting in ("demogen", "sources25") and cell.budget <= 60_000:
            rate = min(1.0, cell.budget / 60_000 + 0.1 * cell.seed)
            core.write_json(core.cell_path(results, study, cell), fake_record(study, cell, rate))
    out = tmp_path / "RESULTS.md"
    out.write_text("# Benchmark results\n\n<!-- Other:start -->\n## Other\nkeep me\n<!-- Other:end -->\n")
    argv = ["--quick", "--report-only", "--results-dir", str(results), "--results", str(out)]
    for _ in range(2):  # the section replaces itself
        assert sim_table.main([*argv, "--plot", str(tmp_path / "study.png")]) == 0
    text = out.read_text()
    assert text.count(f"## {sim_table.SECTION}") == 1 and "keep me" in text
    assert "Reproduce: `python benchmarks/sim_table.py --quick --results-dir" in text
    # The table's PickCube / StackCube DemoGen and 25-source cells at 30k come from the study's files.
    assert "Mode `quick`: 12/264 cells done" in text  # 11 tasks x 8 settings x 3 seeds
    assert "### Budget study" in text and "36/120 cells" in text
    assert "| PickCube | DemoGen (1 source) | 45/35 | 70/60 | 100/100 | … |" in text
    assert (tmp_path / "study.png").stat().st_size > 10_000 and "![success against budget](study.png)" in text


def test_the_budget_curve_is_drawn_over_the_seeds_every_budget_has():
    study = tiny_plan(settings=("demogen",), seeds=(0, 1, 2), budgets=(100, 200, 400))
    rates = {(0, 100): 0.1, (0, 200): 0.5, (1, 200): 0.9, (2, 200): 1.0, (0, 400): 0.6}
    records = {}
    for (seed, budget), rate in rates.items():
        cell = core.Cell(TASK, "demogen", seed, budget)
        records[cell] = fake_record(study, cell, rate)
    common, points = report.study_curves(records, TASK, "demogen")
    assert common == [0]
    # 200: seed 0 alone on the curve (50 %), the mean of all three seeds (80 %) beside it.
    assert points == [(100, 10.0, 10.0, 10.0, None), (200, 50.0, 50.0, 50.0, 80.0), (400, 60.0, 60.0, 60.0, None)]
    assert report.study_curves(records, TASK, "sources25") == ([], [])
    assert report._seed_list([0, 1, 2]) == "seeds 0-2" and report._seed_list([0, 2]) == "seeds 0, 2"


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, monkeypatch, capsys, no_camera):
    forbid(monkeypatch, *HEAVY)
    argv = ["--quick", "--dry-run", "--results-dir", str(tmp_path / "r"), "--data-dir", str(tmp_path / "d")]
    # The runs folder too: the checkout's own runs/sim_table may hold a table run's trained cells.
    argv += ["--runs-dir", str(tmp_path / "runs")]
    assert sim_table.main([*argv, "--env", "PickCube"]) == 0
    out = capsys.readouterr().out
    assert "1 tasks x 8 settings x 3 seeds = 24 cells" in out
    assert "30,000 (938 steps) obs-action pairs" in out
    # Without the generation's visibility the camera-aware, response-orientation, identified-arm and
    # simulated-arm cells cannot be made.
    assert "cells: 0 done, 0 same, 0 trained, 12 todo, 0 stale, 12 unavailable" in out
    assert "generated_ok (300 generated, plain, validated)" in out  # the quick plan makes 3x the paper's demos
    assert not any(tmp_path.iterdir())


def test_dry_run_names_the_floor_cells_that_are_the_flat_tables(tmp_path, monkeypatch, capsys, no_camera):
    forbid(monkeypatch, *HEAVY)
    base = ["--quick", "--env", "PickCube", "--settings", "demogen", "--seeds", "1"]
    where = ["--results-dir", str(tmp_path / "r"), "--data-dir", str(tmp_path / "d"), "--runs-dir", str(tmp_path / "x")]
    flat = sim_table.plan_from_args(sim_table.build_parser().parse_args(base))
    (cell,) = flat.cells()
    core.write_json(core.cell_path(tmp_path / "r", flat, cell), fake_record(flat, cell, 0.5))
    built = {name: {"path": name, "pairs": 20_000} for name in core.EPOCH_DATASETS}  # 1 pass < 30k: no raise
    monkeypatch.setattr(sim_table, "cached_data", lambda plan, data, task: built)
    assert sim_table.main([*base, *where, "--min-epochs", "1", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "demogen 30k              seed 0 same" in out and "cells: 0 done, 1 same," in out
    built = {name: {"path": name, "pairs": 40_000} for name in core.EPOCH_DATASETS}  # the floor raises it
    assert sim_table.main([*base, *where, "--min-epochs", "1", "--dry-run"]) == 0
    assert "resolved budget 40,000 pairs" in (out := capsys.readouterr().out) and "seed 0 todo" in out


def test_tiny_table_end_to_end_then_fully_cached(tmp_path, monkeypatch):
    # With camera-aware synthesis in the generation, its cell runs for real too.
    settings = ("source1", "demogen") + (("demogen_camera",) if core.visibility_supported() else ())
    plan, opts = tiny_plan(settings=settings), options(tmp_path, jobs=2)  # 2 'spawn' worker processes
    first = core.run(plan, opts)
    assert len(first) == len(settings)
    for cell in plan.cells():
        cached = json.loads(core.cell_path(opts.results, plan, cell).read_text())
        assert cached["config_hash"] == core.config_hash(plan, cell)
        assert cached["train"]["steps"] == 13 and cached["train"]["obs_action_pairs"] == 13 * 16
        assert cached["eval"]["episodes"] == 2 and len(cached["eval"]["per_episode"]) == 2
        assert (core.run_dir(opts.runs, plan, cell) / "eval.json").is_file()
    demogen = first[plan.cells()[1]]
    assert demogen["data"]["generated"] == 4 and 0 < demogen["data"]["kept"] <= 4 and demogen["generation_s"] > 0
    assert demogen["data"]["machine"] == demogen["train"]["machine"] == core.cpu_model()  # what the times are of
    built = core.load_dataset(core.cached_data(plan, opts.data, TASK)["generated_ok"]["path"])
    assert demogen["data"]["content"] == core.content_digest(built)  # the hash of what it trained on
    text = report.table_text(plan, core.load_cells(plan, opts.results))
    assert "| PickCube |" in text and f"{len(settings)}/{len(settings)} cells done" in text
    if "demogen_camera" in settings:
        camera = first[plan.cells()[2]]
        assert camera["identity"]["data"]["config"] == {"visibility": "camera"} and camera["generation_s"] > 0

    forbid(monkeypatch, *HEAVY)
    assert core.run(plan, options(tmp_path)) == first


def test_the_comparison_pools_the_seeds_both_settings_have_and_tests_the_counts(no_camera):
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(["--quick"]))
    records = {}
    for cell in plan.cells():
        name = core.short(cell.task)
        if name == "PickCube" and cell.setting in ("demogen", "sources25"):
            rate = {"demogen": 17 / 20, "sources25": 19 / 20}[cell.setting]
            if cell.setting == "demogen" or cell.seed == 0:  # DemoGen has 3 seeds, 25 sources only seed 0
                records[cell] = fake_record(plan, cell, rate)
        if name == "StackCube" and cell.setting in ("demogen", "sources25") and cell.seed < 2:
            records[cell] = fake_record(plan, cell, 1.0 if cell.setting == "demogen" else 0.0)
        if name == "BoxLid" and cell.setting == "demogen":  # no 25-source cell: no row
            records[cell] = fake_record(plan, cell, 1.0)
    text = "\n".join(report.comparison_text(plan, records))
    assert "| PickCube | 1 | 17/20 | 19/20 | -10 | 0.60 |" in text  # seed 0 only; p of [[17, 3], [19, 1]]
    assert "| StackCube | 2 | 40/40 | 0/40 | +100 | 0.00 |" in text
    assert "BoxLid" not in text and report.comparison_text(plan, {}) == []


def test_the_goals_say_met_or_missed_only_when_every_metaworld_task_and_seed_is_in(no_camera):
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(["--quick"]))
    metaworld = [t for t in plan.tasks if t in core.METAWORLD_TASKS]
    rates = {}
    for t in metaworld:
        rates[t, "demogen", 30_000] = [1.0, 0.8, 0.9]  # avg 90
        rates[t, "sources25", 30_000] = [0.95, 0.95, 0.95]
        rates[t, "source1", 30_000] = [0.2, 0.2, 0.2]  # 90 / 20 = 4.5x
    rates[core.ROBOSUITE[0], "source1", 30_000] = [1.0]  # robosuite cells do not enter the MetaWorld goals
    text = "\n".join(report.goals_text(plan, rates, 30_000))
    assert "90 vs 95 % (-5 points) on the mean over 8 MetaWorld tasks (3 seeds per task): **missed**" in text
    assert "90 vs 20 % = 4.5x on the mean over 8 MetaWorld tasks (3 seeds per task): **met**" in text
    rates[metaworld[0], "sources25", 30_000] = [0.95]  # every task, not every seed: no verdict yet
    text = "\n".join(report.goals_text(plan, rates, 30_000))
    assert "(1-3 seeds per task): below it so far (not every seed in)" in text and "**met**" in text
    del rates[metaworld[0], "source1", 30_000]  # one task short: no verdict yet
    text = "\n".join(report.goals_text(plan, rates, 30_000))
    assert "90 vs 20 % = 4.5x on the mean over 7 MetaWorld tasks" in text and "above it so far (7/8 tasks)" in text
    assert report.goals_text(plan, {}, 30_000) == []


def test_an_epoch_floor_table_writes_its_own_section_beside_the_flat_budget_one(tmp_path, monkeypatch, no_camera):
    """``--quick --min-epochs 2`` is another protocol: its report must not replace the 30k table."""
    forbid(monkeypatch, *HEAVY)
    parser = sim_table.build_parser()
    results, out = tmp_path / "results", tmp_path / "RESULTS.md"
    floor = ["--quick", "--min-epochs", "2", "--env", "StackCube", "--settings", "demogen", "sources25"]
    flat = sim_table.plan_from_args(parser.parse_args(["--quick"]))
    floored = sim_table.plan_from_args(parser.parse_args(floor))
    for plan, rate in ((flat, 0.4), (floored, 0.95)):
        for cell in plan.cells():
            if core.short(cell.task) == "StackCube" and cell.setting == "demogen" and cell.seed == 0:
                core.write_json(core.cell_path(results, plan, cell), fake_record(plan, cell, rate))
    common = ["--report-only", "--results-dir", str(results), "--results", str(out), "--plot", str(tmp_path / "p.png")]
    for _ in range(2):  # each section replaces only itself
        assert sim_table.main(["--quick", *common]) == 0
        assert sim_table.main([*floor, *common]) == 0
    text = out.read_text()
    name = sim_table.section_name(floored)
    assert name == f"{sim_table.SECTION}, at least 2 epochs" and sim_table.section_name(flat) == sim_table.SECTION
    assert text.count(f"## {sim_table.SECTION}\n") == 1 and text.count(f"## {name}\n") == 1
    flat_part, floor_part = text.split(f"## {name}\n")
    assert "| StackCube | 5/5 (1/3 seeds) |" not in flat_part and "40/40 (1/3 seeds)" in flat_part
    assert "95/95 (1/3 seeds)" in floor_part and "40/40" not in floor_part
    assert "2 passes over the task's largest dataset" in floor_part and "--min-epochs 2" in floor_part


def test_paper_protocol_on_a_tiny_budget_through_the_command_line(tmp_path, monkeypatch):
    """The paper mode (min-epochs budget, paper horizons, 'paper' results folder) with a narrowed U-Net."""
    narrow = [f"--set={k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in TINY.items()]
    argv = [
        *("--env", "PickCube", "--settings", "source1", "--seeds", "1", "--min-epochs", "2", "--budgets", "64"),
        *("--episodes", "1", "--max-episode-steps", "20", "--generated", "2", "--no-progress"),
        *("--results-dir", str(tmp_path / "r"), "--data-dir", str(tmp_path / "d"), "--runs-dir", str(tmp_path / "u")),
        *narrow,
    ]
    assert sim_table.main(argv) == 0
    (path,) = (tmp_path / "r" / "paper" / "PickCube").glob("*.json")
    record = json.loads(path.read_text())
    assert path.name == "source1_seed0_64_e2.json" and record["config_name"] == "paper"
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(argv))
    built = core.cached_data(plan, tmp_path / "d", plan.tasks[0])
    largest = max(built[name]["pairs"] for name in core.EPOCH_DATASETS)  # 25 sources here (--generated 2)
    train = record["train"]
    assert train["budget"] == 2 * largest and train["epochs"] >= train["budget"] / record["data"]["pairs"]
    assert record["identity"]["config"]["horizon"] == 4 and record["identity"]["config"]["batch_size"] == 16
    forbid(monkeypatch, *HEAVY)
    assert sim_table.main(argv) == 0  # resumable: the finished cell is skipped


@pytest.mark.parametrize(
    "bad",
    [["--set", "nope=1"], ["--env", "NoSuchTask"], ["--shard", "2/2"], ["--shard", "x"], ["--budgets", "1", "2"]],
)
def test_bad_arguments_fail_before_any_work(tmp_path, bad):
    with pytest.raises(SystemExit):
        sim_table.main(["--quick", "--dry-run", "--results-dir", str(tmp_path), *bad])


def test_the_reproduce_line_names_the_runs_not_the_report():
    line = sim_table.reproduce_command(
        ["--quick", "--threads", "1", "--jobs", "2", "--shard=1/2", "--env", "StackCube", "--report-only"]
    )
    assert line.startswith("python benchmarks/sim_table.py --quick --env StackCube --jobs 2 --background`")
    assert line.endswith("--quick --env StackCube --report-only")
    assert "1/2" not in line and "--threads" not in line
    cmds = sim_table.commands(["--quick", "--budget-study", "--report-only"])
    assert cmds[0] == "python benchmarks/sim_table.py --quick --jobs 2 --background"
    assert cmds[2] == "python benchmarks/sim_table.py --quick --budget-study --jobs 2 --background"


SLOW_JOBS = """
import os, sys, time
from pathlib import Path

def data_job(plan, task, options):
    return task, {}, None

def cell_job(job):
    Path(os.environ["PIDS"], str(os.getpid())).write_text("")
    time.sleep(120)  # a cell that would outlive the run
"""

RUN_SLOWLY = """
import sys
sys.path[:0] = [{bench!r}, {tmp!r}]
from simtable import core
import slowjobs
core._data_job, core._star_cell_job = slowjobs.data_job, slowjobs.cell_job
plan = core.Plan("test", ("DemoGen/PickCube-v0",), ("source1", "sources10"), (0,), "cpu", budgets=(200,))
core.install_sigterm_exit()
core.run(plan, core.Options(results={tmp!r} + "/r", data={tmp!r} + "/d", runs={tmp!r} + "/x", jobs=2))
"""


def test_a_terminated_run_stops_its_worker_processes(tmp_path):
    """SIGTERM to a --jobs run must not leave its workers computing their cells (they used to)."""
    import os
    import signal
    import subprocess
    import time

    (tmp_path / "slowjobs.py").write_text(SLOW_JOBS)
    pids = tmp_path / "pids"
    pids.mkdir()
    script = RUN_SLOWLY.format(bench=str(Path(sim_table.__file__).parent), tmp=str(tmp_path))
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, "PIDS": str(pids)})
    deadline = time.monotonic() + 120
    while len(list(pids.iterdir())) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    workers = [int(p.name) for p in pids.iterdir()]
    assert len(workers) == 2, "both workers should be running a cell"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 128 + signal.SIGTERM

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True

    deadline = time.monotonic() + 10
    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(alive(p) for p in workers)
