import json
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import sim_table  # noqa: E402
from simtable import core, report  # noqa: E402

from demogen_gym.exceptions import ProtocolError  # noqa: E402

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


def fake_evaluate(task, ckpt, episodes, seed, hold_out=(), **kwargs):
    """The evaluation's episodes (its real held-out configurations), alternating successes."""
    ws = core.task_workspace(task, "evaluation")
    configs = core.held_out_configurations(ws, episodes, seed, hold_out)
    results = [SimpleNamespace(success=i % 2 == 0, object_poses=c) for i, c in enumerate(configs)]
    return SimpleNamespace(
        episodes=episodes,
        success_rate=sum(r.success for r in results) / episodes,
        seconds=0.1,
        results=results,
        hold_out=[{**h.to_json(), "nearest_m": 0.05} for h in hold_out],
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

    monkeypatch.setattr(core, "train", train)
    monkeypatch.setattr(core, "evaluate", fake_evaluate)
    return budgets


def _entry(path, episodes, pairs, content, **extra):
    return {"path": path, "episodes": episodes, "pairs": pairs, "content": content, **extra}


FAKE_DATA = {
    "source_1": _entry("s1", 1, 50, "c-s1"),
    "generated_published": _entry("gp", 4, 280, "c-gp", generated=4, kept=3, generate_s=1.0),
    "generated_ok": _entry("g", 4, 300, "c-g", generated=4, kept=4, generate_s=2.0),
    "generated_twin_ok": _entry("gt", 4, 300, "c-gt", generated=4, kept=4, generate_s=3.0),
    "generated_simarm_ok": _entry("gs", 4, 300, "c-gs", generated=4, kept=4, generate_s=3.0),
    "sources_10": _entry("s10", 10, 500, "c-s10"),
    "sources_25": _entry("s25", 25, 1200, "c-s25"),
}


def fake_record(plan, cell, successes, data=FAKE_DATA):
    """A cell file's content as run_cell writes it (what the report reads, with the current identity)."""
    per_episode = [int(s) for s in successes]
    assert len(per_episode) == plan.episodes
    return {
        "task": cell.task,
        "setting": cell.setting,
        "seed": cell.seed,
        "budget": cell.budget,
        "config_hash": core.config_hash(plan, cell, data),
        "commit": "abc1234",
        "wall_s": 20.0,
        "data": {"episodes": 4, "pairs": 300, "generated": 4, "kept": 3},
        "generation_s": 2.0,
        "train": {"budget": cell.budget, "steps": plan.steps(cell.budget), "seconds": 12.0, "device": "cpu"},
        "eval": {
            "success_rate": float(np.mean(per_episode)),
            "successes": sum(per_episode),
            "episodes": plan.episodes,
            "per_episode": per_episode,
            "seconds": 3.0,
        },
        "identity": core.cell_identity(plan, cell, data),
    }


def rate(k, n):
    """``k`` successes of ``n`` episodes, as a per-episode list."""
    return [1] * k + [0] * (n - k)


def test_plan_has_the_headline_columns_the_oracle_apart_and_generated_demos_per_object_count():
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(["--quick"]))
    assert (
        plan.settings
        == core.HEADLINE
        == (
            "source1",
            "demogen_published",
            "demogen",
            "demogen_twin",
            "demogen_recipe",
            "sources10",
            "sources25",
            "demogen_simarm",
        )
    )
    assert core.ORACLE == {"demogen_simarm"} and "oracle" in core.LABELS["demogen_simarm"]
    assert plan.episodes == 50 and plan.min_epochs == 1 and plan.eval_seed == core.EVALUATION_SEED
    assert len(plan.cells()) == 11 * 8 * 3
    # Task-major, seed-major within a task: every column's seed 0 before any seed 1.
    first = plan.cells()[:9]
    assert {c.task for c in first} == {plan.tasks[0]} and [c.seed for c in first] == [0] * 8 + [1]
    assert plan.n_generated(TASK) == 300 and plan.n_generated(STACK) == 600
    # The oracle's data and the optional variants do not set the budget.
    assert core.EPOCH_DATASETS == (
        "source_1",
        "generated_published",
        "generated_ok",
        "generated_twin_ok",
        "sources_10",
        "sources_25",
    )


def test_the_published_column_is_the_papers_synthesis_unfiltered_and_the_twin_starts_wrong():
    plan = tiny_plan()
    published = core.data_identity(plan, TASK, "generated_published")
    assert published["config"] == {"visibility": "none", "tracking_lag": 0, "settle_steps": 0, "skill_lead": 0}
    assert published["validated"] is None and core.data_identity(plan, TASK, "generated_ok")["validated"]
    # The recipe holds GenerationConfig's defaults: a changed default is another recipe.
    assert published["defaults"]["settle_steps"] == 10 and published["defaults"]["visibility"] == "none"
    twin = core.data_identity(plan, TASK, "generated_twin_ok")["config"]["arm_simulation"]
    assert twin == {"fit": True, "scales": {"weld_time_constant": 2.0, "joint_damping": 0.5, "body_masses": 1.25}}
    # robosuite's arms have no mocap weld: the wrong start is in damping and masses only.
    lift = core.data_identity(plan, LIFT, "generated_twin_ok")["config"]["arm_simulation"]
    assert lift["scales"] == {"joint_damping": 0.5, "body_masses": 1.25}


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


def test_the_protocol_record_holds_the_evaluation_out_of_every_training_configuration():
    plan = tiny_plan(episodes=50, generated=300)
    protocol = core.protocol_record(plan, TASK)
    assert protocol["episodes"] == 50 and protocol["eval_seed"] == core.EVALUATION_SEED
    assert protocol["evaluation_version"] == core.EVALUATION_VERSION
    names = [h["name"] for h in protocol["hold_out"]]
    assert names == ["sources", "calibration", "generated targets"]
    radius = {h["name"]: h["radius_m"] for h in protocol["hold_out"]}
    nearest = {h["name"]: h["nearest_m"] for h in protocol["hold_out"]}
    assert radius == {"sources": 0.01, "calibration": 0.01, "generated targets": 0.001}
    assert all(nearest[n] > radius[n] for n in names)
    assert protocol["hold_out"][0]["recipe"]["reset_seeds"] == list(range(26))
    # The same plan gives the same record; another episode count another one.
    assert core.protocol_record(plan, TASK) == protocol
    assert (
        core.protocol_record(tiny_plan(episodes=20, generated=300), TASK)["configurations"]
        != protocol["configurations"]
    )


def test_cell_file_is_written_then_skipped_and_another_identity_is_stale(tmp_path, monkeypatch, fake_training):
    plan, opts = tiny_plan(), options(tmp_path)
    cell = plan.cells()[1]
    record = core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs)
    path = tmp_path / "results" / "test" / "PickCube" / "demogen_seed0_200.json"
    assert json.loads(path.read_text()) == record
    assert record["config_hash"] == core.config_hash(plan, cell, FAKE_DATA) and len(record["config_hash"]) == 16
    assert record["eval"]["per_episode"] == [1, 0] and record["eval"]["nearest_m"]["sources"] == 0.05
    assert record["identity"]["protocol"] == core.protocol_record(plan, TASK)
    train = record["identity"]["train"]
    assert train["data"]["content"] == "c-g" and train["budget"] == 200
    assert train["training_version"] == core.TRAINING_VERSION and record["oracle"] is False
    assert core.cell_state(plan, opts.results, opts.runs, cell, FAKE_DATA) == "done"

    forbid(monkeypatch, *HEAVY)
    assert core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs) == record
    # Another DP3 config is another experiment: same file name, other identity -> stale, recomputed.
    other = tiny_plan(config_overrides={**TINY, "lr": 3e-4})
    assert core.config_hash(other, cell, FAKE_DATA) != record["config_hash"]
    assert core.cell_state(other, opts.results, opts.runs, cell, FAKE_DATA) == "stale"
    assert core.cached_cell(other, opts.results, cell, FAKE_DATA) is None
    assert core.stale_reason(other, cell, FAKE_DATA, record) == "train: config differ"
    # Data rebuilt with other content under the same recipe: stale too (the identity holds the content hash).
    rebuilt = {**FAKE_DATA, "generated_ok": {**FAKE_DATA["generated_ok"], "content": "c-other"}}
    assert core.cached_cell(plan, opts.results, cell, rebuilt) is None
    assert core.stale_reason(plan, cell, rebuilt, record) == "train: data differ"
    # A file made before the protocol is stale whatever it says.
    old = {k: v for k, v in record.items() if k != "identity"}
    assert core.stale_reason(plan, cell, FAKE_DATA, old) == "made before the held-out protocol"


def test_a_changed_evaluation_re_evaluates_the_kept_policy_and_a_finished_training_is_not_repeated(
    tmp_path, monkeypatch, fake_training
):
    plan, opts = tiny_plan(), options(tmp_path)
    cell = plan.cells()[0]
    core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs)
    assert fake_training == [200]
    # Another evaluation (episodes), the same training identity: evaluated again, not trained.
    other = tiny_plan(episodes=4)
    assert core.cell_state(other, opts.results, opts.runs, cell, FAKE_DATA) == "trained"
    forbid(monkeypatch, "train")
    again = core.run_cell(other, cell, FAKE_DATA, opts.results, opts.runs)
    assert again["eval"]["episodes"] == 4 and again["config_hash"] != core.config_hash(plan, cell, FAKE_DATA)
    # Another training (seed, budget or data) trains again.
    monkeypatch.setattr(core, "train", fake_training_train(fake_training))
    longer = tiny_plan(budgets=(400,))
    core.run_cell(longer, longer.cells()[0], FAKE_DATA, opts.results, opts.runs)
    assert fake_training == [200, 400]


def fake_training_train(budgets):
    def train(datasets, out, cfg, budget, seed, device, progress=False):
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "ckpt.pt").write_bytes(b"x")
        budgets.append(budget)
        steps = math.ceil(budget / cfg.batch_size)
        return SimpleNamespace(steps=steps, obs_action_pairs=steps * cfg.batch_size, seconds=0.1, losses=(0.5,))

    return train


def test_an_evaluation_on_other_configurations_than_the_protocol_is_refused(tmp_path, monkeypatch, fake_training):
    """Fault injection: an evaluation that ignores the hold-out must not write a cell."""
    plan, opts = tiny_plan(), options(tmp_path)
    # The evaluation before the protocol: configuration seed 0, no hold-out.
    monkeypatch.setattr(core, "evaluate", lambda task, ckpt, n, seed, hold_out=(), **k: fake_evaluate(task, ckpt, n, 0))
    with pytest.raises(ProtocolError, match="the protocol record has"):
        core.run_cell(plan, plan.cells()[0], FAKE_DATA, opts.results, opts.runs)
    assert not core.cell_path(opts.results, plan, plan.cells()[0]).exists()


def test_min_epochs_raises_every_setting_to_the_same_budget_whichever_settings_a_run_has(tmp_path, fake_training):
    plan = tiny_plan(settings=("source1", "demogen", "sources25"), min_epochs=10)
    opts = options(tmp_path)
    for cell in plan.cells():
        assert core.run_cell(plan, cell, FAKE_DATA, opts.results, opts.runs)["train"]["budget"] == 12_000
    assert fake_training == [12_000] * 3  # 10 epochs of the largest dataset (25 sources, 1,200 pairs)
    assert core.cell_path(opts.results, plan, plan.cells()[0]).name == "source1_seed0_200_e10.json"
    alone = tiny_plan(settings=("sources25",), min_epochs=10)
    (cell,) = alone.cells()
    assert core.config_hash(alone, cell, FAKE_DATA) == core.config_hash(plan, plan.cells()[2], FAKE_DATA)
    assert set(core.EPOCH_DATASETS) <= set(alone.datasets())  # built for the budget
    few = {k: v for k, v in FAKE_DATA.items() if k != "generated_twin_ok"}
    with pytest.raises(core.DataNotBuilt, match="generated_twin_ok"):
        core.config_hash(alone, cell, few)


def test_same_as_only_between_cells_of_one_identity(tmp_path, monkeypatch, fake_training):
    flat, opts = tiny_plan(budgets=(2000,)), options(tmp_path)
    floor = tiny_plan(budgets=(2000,), min_epochs=1)  # 1 pass = 1,200 pairs < 2,000: the same training
    raised = tiny_plan(budgets=(2000,), min_epochs=2)  # 2,400 > 2,000: another training
    source, demogen = flat.cells()
    flat_record = core.run_cell(flat, demogen, FAKE_DATA, opts.results, opts.runs)
    assert core.config_hash(floor, demogen, FAKE_DATA) == flat_record["config_hash"]  # one identity
    forbid(monkeypatch, "train", "evaluate")
    twin = core.run_cell(floor, demogen, FAKE_DATA, opts.results, opts.runs)
    assert twin["same_as"] == "demogen_seed0_2k.json" and twin["eval"] == flat_record["eval"]
    assert core.load_cells(floor, opts.results) == {}  # no manifest in results: identities unknown
    core.write_manifest(opts.results, floor, TASK, FAKE_DATA)
    assert core.load_cells(floor, opts.results) == {demogen: twin}
    with pytest.raises(AssertionError, match="train called"):  # no cell of its identity: computed
        core.run_cell(floor, source, FAKE_DATA, opts.results, opts.runs)
    with pytest.raises(AssertionError, match="train called"):  # the floor raises the budget: computed
        core.run_cell(raised, demogen, FAKE_DATA, opts.results, opts.runs)
    # Another evaluation is another identity: the kept policy (same training identity) is evaluated again.
    with pytest.raises(AssertionError, match="evaluate called"):
        core.run_cell(tiny_plan(budgets=(2000,), episodes=4), demogen, FAKE_DATA, opts.results, opts.runs)


def test_the_manifest_is_what_the_report_computes_identities_from(tmp_path):
    plan = tiny_plan()
    results = tmp_path / "r"
    assert core.write_manifest(results, plan, TASK, FAKE_DATA) == []
    manifest = core.read_manifest(results, plan, TASK)
    assert manifest["generated_ok"]["content"] == "c-g" and "path" not in manifest["generated_ok"]
    assert manifest["generated_ok"]["recipe"] == core.digest(core.data_identity(plan, TASK, "generated_ok"))
    rebuilt = {"generated_ok": {**FAKE_DATA["generated_ok"], "content": "c-new"}}
    assert core.write_manifest(results, plan, TASK, rebuilt) == ["generated_ok"]
    assert core.read_manifest(results, plan, TASK)["generated_ok"]["content"] == "c-new"
    # Another recipe (more generated demos) does not read this manifest's entries.
    assert "generated_ok" not in core.read_manifest(results, tiny_plan(generated=8), TASK)


def test_shards_partition_the_cells(tmp_path, monkeypatch):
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
    assert sorted(seen) == sorted(plan.cells()) and len(set(seen)) == len(seen)


def headline_records(plan, successes):
    """Fake cells of every MetaWorld task: ``successes[setting]`` per seed (k of plan.episodes, at random episodes)."""
    records = {}
    for i, cell in enumerate(plan.cells()):
        if cell.task in core.METAWORLD_TASKS and cell.setting in successes:
            k = successes[cell.setting][cell.seed]
            if k is not None:
                episodes = np.random.default_rng(i).permutation(rate(k, plan.episodes))
                records[cell] = fake_record(plan, cell, episodes)
    return records


QUICK = ["--quick"]


def test_the_goals_come_with_intervals_and_verdicts_and_the_oracle_is_never_a_goal():
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(QUICK))
    # 50 episodes: DemoGen 45 (90 %), 25 sources 46 (92 %): a 2-point gap, far inside the noise;
    # 1 source 5 (10 %): 9x, far above 4x; the fitted twin 20 (40 %): below 25 sources beyond doubt.
    records = headline_records(
        plan,
        {
            "demogen": [45, 45, 45],
            "sources25": [46, 46, 46],
            "source1": [5, 5, 5],
            "demogen_twin": [20, 20, 20],
            "demogen_simarm": [50, 50, 50],
            "demogen_published": [40, 40, 40],
        },
    )
    text = report.table_text(plan, records)
    goals = text.split("Goals")[1].split("Paired comparisons")[0]
    assert "DemoGen, project defaults (1 source) ≥ 25 sources: -2.0 points [" in goals
    line = next(x for x in goals.splitlines() if "project defaults (1 source) ≥ 25 sources" in x)
    assert line.endswith("**undecided**.") and "8/8 MetaWorld tasks" in line and "provisional" not in line
    line = next(x for x in goals.splitlines() if "project defaults (1 source) ≥ 4x 1 source" in x)
    assert line.startswith("- DemoGen, project defaults (1 source) ≥ 4x 1 source: 9.00x [") and "**met**" in line
    line = next(x for x in goals.splitlines() if "fitted twin (1 source) ≥ 25 sources" in x)
    assert "-52.0 points" in line and line.endswith("**missed**.")
    oracle = next(x for x in goals.splitlines() if "oracle" in x)
    assert "(oracle: reported, not a goal)" in oracle and "**" not in oracle.split(":", 1)[1].replace("**[", "")
    assert "DemoGen as published (1 source) against 25 sources: -12.0 points [" in goals
    # The table: every figure with its interval; the oracle column marked; the paper's published row.
    assert "| DemoGen exact twin, oracle (1 source) **[oracle]** |" in text
    assert "| PickCube | 10 [" in text and "| mean over the 8 MetaWorld tasks | **10 [" in text
    assert "| paper: DP3, mean over its 8 tasks (avg) | 13 | 88 | – | – | – | 68 | 91 | – |" in text
    assert "What remains different from the paper" in text and "Stale cells: none." in text


def test_a_goal_is_provisional_until_every_task_and_seed_is_in():
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(QUICK))
    records = headline_records(plan, {"demogen": [45, 45, None], "source1": [5, 5, 5]})
    goals = "\n".join(
        report.goals_text(plan, report.matrices(records, 30_000), report.replicates(report.matrices(records, 30_000)))
    )
    line = next(x for x in goals.splitlines() if "≥ 4x 1 source" in x)
    assert "**provisional**" in line and "**met**" in line  # the interval clears it, the table is not complete
    assert "…" in next(x for x in goals.splitlines() if "≥ 25 sources" in x)


def test_intervals_widen_with_fewer_episodes_and_seeds():
    def width(per_seed):
        cells = {core.Cell(TASK, "demogen", s, 1): {"eval": {"per_episode": e}} for s, e in enumerate(per_seed)}
        lo, hi = report.interval(report.replicates(report.matrices(cells, 1))[TASK]["demogen"])
        return hi - lo

    # Three seeds that fail on different episodes pool 150 episodes: narrower than one seed's 50, than 10.
    half = [np.random.default_rng(s).permutation(rate(25, 50)).tolist() for s in range(3)]
    assert width(half) < width(half[:1]) < width([rate(5, 10)])
    assert width([rate(10, 50), rate(25, 50), rate(40, 50)]) > width(half)  # seeds that disagree: wider


def test_paired_comparisons_pool_counts_and_give_fisher_and_the_paired_interval():
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args([*QUICK, "--env", "PickCube"]))
    records = {}
    for cell in plan.cells():
        if cell.setting == "demogen":
            records[cell] = fake_record(plan, cell, rate(45, 50))
        if cell.setting == "sources25" and cell.seed == 0:
            records[cell] = fake_record(plan, cell, rate(25, 50))
    text = report.table_text(plan, records)
    row = next(x for x in text.splitlines() if x.startswith("| DemoGen, project defaults (1 source) − 25 sources |"))
    assert "| PickCube | 135/150 | 25/50 | +40 [" in row
    assert row.endswith(" | 1.7e-09 |") or "e-" in row.split("|")[-2]


def test_the_report_lists_stale_cells_and_shows_only_current_ones(tmp_path, monkeypatch):
    forbid(monkeypatch, *HEAVY)
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args([*QUICK, "--env", "PickCube"]))
    results = tmp_path / "results"
    core.write_manifest(results, plan, TASK, FAKE_DATA)
    cells = plan.cells()
    core.write_json(core.cell_path(results, plan, cells[0]), fake_record(plan, cells[0], rate(10, 50)))
    stale = fake_record(plan, cells[1], rate(40, 50))
    stale["identity"]["protocol"] = {**stale["identity"]["protocol"], "episodes": 20}
    stale["config_hash"] = core.digest(stale["identity"])
    core.write_json(core.cell_path(results, plan, cells[1]), stale)
    assert list(core.load_cells(plan, results)) == [cells[0]]
    assert core.stale_cells(plan, results) == [(cells[1], "protocol: episodes differ")]
    out = tmp_path / "index" / "RESULTS.md"
    argv = [*QUICK, "--env", "PickCube", "--report-only", "--results-dir", str(results), "--results", str(out)]
    assert sim_table.main([*argv, "--plot", str(tmp_path / "p.png")]) == 0
    # The whole section on its page, beside the index.
    text = (out.parent / "results" / "sim_table.md").read_text()
    assert f"## {sim_table.SECTION}\n" in text and "1/24 current cells" in text
    assert (
        "Stale cells (files of another identity; not in the table, to be rerun): 1 (protocol: episodes differ)" in text
    )
    assert "| PickCube | 20 [" in text and "] (1/3 seeds) | … |" in text
    # The index: the headline table and its goals, a link to the section, not the protocol.
    index = out.read_text()
    assert "| PickCube | 20 [" in index and "Goals (MetaWorld mean" in index
    assert "(results/sim_table.md#simulated-results-dp3)" in index and "Stale cells" not in index


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, monkeypatch, capsys):
    forbid(monkeypatch, *HEAVY)
    argv = ["--quick", "--dry-run", "--results-dir", str(tmp_path / "r"), "--data-dir", str(tmp_path / "d")]
    argv += ["--runs-dir", str(tmp_path / "runs")]
    assert sim_table.main([*argv, "--env", "PickCube"]) == 0
    out = capsys.readouterr().out
    assert "1 tasks x 8 settings x 3 seeds = 24 cells" in out
    assert "50 episodes, configuration seed 1000000 (held-out stream)" in out
    assert "oracle columns: ['demogen_simarm']" in out
    assert "cells: 0 done, 0 same, 0 trained, 24 todo, 0 stale" in out
    assert "generated_recipe (300 generated" in out and "source through RealRobotEnv(SimDriver)" in out
    assert "generated_published (300 generated, {'visibility': 'none', 'tracking_lag': 0" in out and "unfiltered" in out
    assert not any(tmp_path.iterdir())


def test_tiny_table_end_to_end_then_fully_cached(tmp_path, monkeypatch):
    settings = ("source1", "demogen_published", "demogen")
    plan, opts = tiny_plan(settings=settings), options(tmp_path, jobs=2)  # 2 'spawn' worker processes
    first = core.run(plan, opts)
    assert len(first) == len(settings)
    data = core.cached_data(plan, opts.data, TASK)
    assert core.read_manifest(opts.results, plan, TASK).keys() == data.keys()
    for cell in plan.cells():
        cached = json.loads(core.cell_path(opts.results, plan, cell).read_text())
        assert cached["config_hash"] == core.config_hash(plan, cell, data)
        assert cached["train"]["steps"] == 13 and cached["eval"]["episodes"] == 2
        assert cached["identity"]["protocol"] == core.protocol_record(plan, TASK)
        assert (core.run_dir(opts.runs, plan, cell) / "eval.json").is_file()
        # The evaluation's report records the hold-out and how near it came: never within its radius.
        ev = json.loads((core.run_dir(opts.runs, plan, cell) / "eval.json").read_text())
        assert [h["name"] for h in ev["hold_out"]] == ["sources", "calibration", "generated targets"]
        assert all(h["nearest_m"] > h["radius_m"] for h in ev["hold_out"])
    published, demogen = first[plan.cells()[1]], first[plan.cells()[2]]
    assert published["data"]["episodes"] == 4  # every generated demo kept: no filter
    assert data["generated_published"]["path"].endswith(".all.zarr")
    assert demogen["data"]["generated"] == 4 and 0 < demogen["data"]["kept"] <= 4
    built = core.load_dataset(data["generated_ok"]["path"])
    assert demogen["identity"]["train"]["data"]["content"] == core.content_digest(built)
    # Every built dataset starts where its hold-out says; a source passed off as generated data does not.
    holds = core.hold_outs(TASK, plan.n_generated(TASK))
    assert core.check_hold_out(TASK, "generated_published", data["generated_published"]["path"], holds) < 1e-6
    with pytest.raises(ProtocolError, match=r"PickCube generated_ok .*episode 0 starts .* mm from every one"):
        core.check_hold_out(TASK, "generated_ok", data["source_1"]["path"], holds)
    assert [h.to_json() for h in core.record_hold_outs(demogen)] == [h.to_json() for h in holds]
    text = report.table_text(plan, core.load_cells(plan, opts.results))
    assert "| PickCube |" in text and "3/3 current cells" in text

    forbid(monkeypatch, *HEAVY)
    assert core.run(plan, options(tmp_path)) == first


def test_the_budget_curve_is_drawn_over_the_seeds_every_budget_has():
    rates = {(0, 100): 0.1, (0, 200): 0.5, (1, 200): 0.9, (2, 200): 1.0, (0, 400): 0.6}
    records = {}
    for (seed, budget), rate in rates.items():
        cell = core.Cell(TASK, "demogen", seed, budget)
        records[cell] = {"eval": {"success_rate": rate}}
    common, points = report.study_curves(records, TASK, "demogen")
    assert common == [0]
    # 200: seed 0 alone on the curve (50 %), the mean of all three seeds (80 %) beside it.
    assert points == [(100, 10.0, 10.0, 10.0, None), (200, 50.0, 50.0, 50.0, 80.0), (400, 60.0, 60.0, 60.0, None)]
    assert report.study_curves(records, TASK, "sources25") == ([], [])
    assert report._seed_list([0, 1, 2]) == "seeds 0-2" and report._seed_list([0, 2]) == "seeds 0, 2"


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

def cell_job(job):
    Path(os.environ["PIDS"], str(os.getpid())).write_text("")
    time.sleep(120)  # a cell that would outlive the run
"""

RUN_SLOWLY = """
import sys
sys.path[:0] = [{bench!r}, {tmp!r}]
from simtable import core
import slowjobs
core._star_cell_job = slowjobs.cell_job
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
    (path,) = (tmp_path / "r" / "paper" / "PickCube").glob("source1_*.json")
    record = json.loads(path.read_text())
    assert path.name == "source1_seed0_64_e2.json" and record["config_name"] == "paper"
    plan = sim_table.plan_from_args(sim_table.build_parser().parse_args(argv))
    built = core.cached_data(plan, tmp_path / "d", plan.tasks[0])
    largest = max(built[name]["pairs"] for name in core.EPOCH_DATASETS)  # 25 sources here (--generated 2)
    train = record["train"]
    assert train["budget"] == 2 * largest and train["epochs"] >= train["budget"] / record["data"]["pairs"]
    config = record["identity"]["train"]["config"]
    assert config["horizon"] == 4 and config["batch_size"] == 16 and record["eval"]["episodes"] == 1
    forbid(monkeypatch, *HEAVY)
    assert sim_table.main(argv) == 0  # resumable: the finished cell is skipped


def test_each_budget_protocol_writes_its_own_section():
    parser = sim_table.build_parser()
    quick = sim_table.plan_from_args(parser.parse_args(["--quick"]))
    floor = sim_table.plan_from_args(parser.parse_args(["--quick", "--min-epochs", "2"]))
    flat = sim_table.plan_from_args(parser.parse_args(["--quick", "--min-epochs", "0"]))
    assert sim_table.section_name(quick) == sim_table.SECTION  # the headline: at least 1 epoch
    assert sim_table.section_name(floor) == f"{sim_table.SECTION}, at least 2 epochs"
    assert sim_table.section_name(flat) == f"{sim_table.SECTION}, at least 0 epochs"


def test_the_recipe_column_is_its_own_dataset_evaluated_through_the_driver(tmp_path, monkeypatch, fake_training):
    plan = tiny_plan(settings=("demogen_recipe",))
    recipe = core.data_identity(plan, TASK, "generated_recipe")
    assert recipe["kind"] == "recipe" and recipe["validated"] is None
    assert recipe["source"]["through"] == "RealRobotEnv(SimDriver)" and recipe["source"]["faults"]["latency"] == 0
    assert recipe["config"]["arm_simulation"]["env"] == TASK and recipe["config"]["arm_simulation"]["fit"] is True
    assert "generated_recipe" not in core.EPOCH_DATASETS  # it does not move the budget of the other columns
    seen = {}

    def through_driver(task, ckpt, configurations, seed, max_steps, hold_out=(), **kwargs):
        seen.update(task=task, seed=seed, max_steps=max_steps, n=len(configurations))
        return fake_evaluate(task, ckpt, len(configurations), seed, hold_out=hold_out)

    import demogen_gym.learning.driver_evaluation as driver_evaluation

    monkeypatch.setattr(driver_evaluation, "evaluate_through_driver", through_driver)
    monkeypatch.setattr(core, "evaluate", lambda *a, **k: pytest.fail("the recipe is not evaluated in the task env"))
    data = {**FAKE_DATA, "generated_recipe": _entry("gr", 4, 300, "c-gr", generated=4)}
    (cell,) = plan.cells()
    record = core.run_cell(plan, cell, data, tmp_path / "r", tmp_path / "u")
    assert seen == {"task": TASK, "seed": core.EVALUATION_SEED, "max_steps": 30, "n": 2}
    assert record["evaluated_through"] == "RealRobotEnv(SimDriver)" and record["eval"]["episodes"] == 2


def test_sources_recorded_through_a_noisy_driver_are_held_out_by_their_reset_seeds(tmp_path):
    noisy = core.data_identity(tiny_plan(), TASK, "sources_25_noisy")
    assert noisy["kind"] == "driver collect" and noisy["faults"]["latency"] == 1 and noisy["faults"]["depth_noise"] > 0
    recipe = core.data_identity(tiny_plan(), TASK, "generated_recipe_noisy")["config"]["arm_simulation"]
    assert (
        recipe["fit_latency"] == core.FIT_LATENCY
        and "fit_latency" not in core.generation_config("generated_recipe", TASK)["arm_simulation"]
    )
    assert core.data_identity(tiny_plan(), TASK, "generated_recipe_noisy")["source"]["faults"]["extrinsic_mm"] == 2.0
    holds = core.hold_outs(TASK, 4)
    ok, tried = core.record_through_driver(TASK, range(1, 3), 2, tmp_path / "ok.zarr", core.NOISY_FAULTS)
    assert tried == 2 and core.load_dataset(ok).num_episodes == 2
    assert core.check_hold_out(TASK, "sources_25_noisy", ok, holds) == 0.0
    far, _ = core.record_through_driver(TASK, range(40, 41), 1, tmp_path / "far.zarr", core.SensorFaults())
    with pytest.raises(ProtocolError, match=r"reset seeds \[40\] are not among the held-out sources' 0-25"):
        core.check_hold_out(TASK, "sources_25_noisy", far, holds)


def test_the_noisy_driver_columns_write_their_own_section():
    parser = sim_table.build_parser()
    noisy = sim_table.plan_from_args(
        parser.parse_args(["--quick", "--env", "PickCube", "--settings", "demogen_recipe_noisy", "sources25_noisy"])
    )
    assert sim_table.section_name(noisy) == f"{sim_table.SECTION} (demogen_recipe_noisy, sources25_noisy)"
    assert sim_table.section_name(sim_table.plan_from_args(parser.parse_args(["--quick"]))) == sim_table.SECTION


def test_a_recipe_that_cannot_be_built_fails_only_its_own_cells(tmp_path, monkeypatch, capsys):
    from demogen_gym.exceptions import GenerationError

    def refuse(*args, **kwargs):
        raise GenerationError("the parse finds no skill segment for object 'cube'")

    monkeypatch.setattr(core, "build_recipe", refuse)
    plan = tiny_plan(settings=("source1", "demogen_recipe"))
    data = core.prepare_data(plan, tmp_path / "d", TASK, results=tmp_path / "r")
    assert "source_1" in data and "generated_recipe" not in data
    assert "generated_recipe not built: GenerationError: the parse finds no skill segment" in capsys.readouterr().out
    source, recipe = plan.cells()
    with pytest.raises(core.DataNotBuilt, match="generated_recipe"):
        core.cell_identity(plan, recipe, data)
    assert core.cell_identity(plan, source, data)["train"]["data"]["name"] == "source_1"
