"""The held-out evaluation: no evaluation configuration near any training configuration, on every task.

The training side's configurations are taken from the simulator itself where it has them (the
objects where ``env.reset(seed=s)`` put them for every source's reset seed) and checked against
the recipes that the table's protocol uses without making an env.
"""

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.data.held_out import (
    EVALUATION_SEED,
    SOURCE_RADIUS,
    HoldOut,
    as_configurations,
    configuration_distance,
    configurations_digest,
    held_out_configurations,
    nearest_distance,
    reset_configurations,
)
from demogen_gym.exceptions import ProtocolError
from demogen_gym.geometry.workspace import ObjectRange, Workspace
from demogen_gym.learning.evaluation import evaluation_configurations

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
from simtable import core  # noqa: E402

SOURCE_SEEDS = range(26)  # the one source (0) and the 10 / 25 sources (1 on)
EPISODES = 50


@pytest.mark.parametrize("task", core.ALL_TASKS, ids=core.short)
def test_no_evaluation_configuration_lies_within_1_cm_of_any_source_calibration_or_target(task):
    env = gym.make(task)
    try:
        objects = []
        for seed in SOURCE_SEEDS:  # the simulator's own placement, not the recipe
            _, info = env.reset(seed=seed)
            objects.append({k: np.asarray(v) for k, v in info["object_poses"].items()})
        workspace = env.unwrapped.workspace
        executed = as_configurations(workspace, objects)
        plan = core.Plan("quick", (task,), core.HEADLINE, (0,), "cpu", generated_scale=3)
        holds = core.hold_outs(task, plan.n_generated(task))
        # The protocol's recipe is where the env put the objects.
        np.testing.assert_allclose(holds[0].configurations[:, :, :2], executed[:, :, :2], atol=1e-9)
        configs = as_configurations(workspace, evaluation_configurations(env, EPISODES, EVALUATION_SEED, holds))
    finally:
        env.close()
    assert configuration_distance(configs, executed).min() > 0.01  # every object of every source, 1 cm
    calibration, targets = holds[1], holds[2]
    assert nearest_distance(configs, calibration).min() > 0.01
    assert nearest_distance(configs, targets).min() > 0.001
    assert len(targets.configurations) == plan.n_generated(task) and len(calibration.configurations) == 10
    # What the table stores is this evaluation: the digest of the same configurations.
    assert core.protocol_record(plan, task)["configurations"] == configurations_digest(configs)


def test_the_stream_is_not_a_resets_and_is_a_prefix_of_itself():
    ws = Workspace((ObjectRange("cube", (0.0, 0.6), (0.4, 0.4), 0.02),))
    drawn = as_configurations(ws, held_out_configurations(ws, 10, 0))
    assert configuration_distance(drawn, reset_configurations(ws, [0])).min() > 0  # seed 0 is not reset seed 0
    np.testing.assert_array_equal(as_configurations(ws, held_out_configurations(ws, 4, 0)), drawn[:4])
    again = as_configurations(ws, held_out_configurations(ws, 10, 0))
    np.testing.assert_array_equal(again, drawn)


def test_a_configuration_is_refused_only_when_every_object_is_near():
    ws = Workspace(
        (
            ObjectRange("a", (0.0, 0.6), (0.4, 0.4), 0.02, radius=0.02),
            ObjectRange("b", (0.0, 0.6), (0.4, 0.4), 0.02, radius=0.02),
        )
    )
    free = as_configurations(ws, held_out_configurations(ws, 200, 7))
    # Hold out each drawn configuration with only object a in place (b moved 5 cm): nothing is refused.
    moved = free.copy()
    moved[:, 1, 0] += 0.05
    kept = as_configurations(ws, held_out_configurations(ws, 200, 7, [HoldOut("a only", moved, SOURCE_RADIUS)]))
    np.testing.assert_array_equal(kept, free)
    # Hold out the configurations themselves: every one of them is refused.
    held = as_configurations(ws, held_out_configurations(ws, 50, 7, [HoldOut("all", free, SOURCE_RADIUS)]))
    assert nearest_distance(held, HoldOut("all", free, SOURCE_RADIUS)).min() > SOURCE_RADIUS


def test_a_hold_out_that_leaves_no_room_is_a_one_line_error():
    ws = Workspace((ObjectRange("cube", (0.0, 0.6), (0.02, 0.02), 0.02),))  # a 2 x 2 cm range
    everywhere = HoldOut("sources", reset_configurations(ws, range(5)), 0.05)
    with pytest.raises(ProtocolError, match=r"found 0 of 3 .* 'sources' refused 600 of them") as err:
        held_out_configurations(ws, 3, 0, [everywhere])
    assert "\n" not in str(err.value)
    with pytest.raises(ProtocolError, match="configurations of 2 objects"):
        held_out_configurations(ws, 1, 0, [HoldOut("x", np.zeros((1, 2, 7)), 0.01)])
    with pytest.raises(ProtocolError, match="radius must be a non-negative"):
        HoldOut("x", np.zeros((1, 1, 7)), -1.0)


def test_the_evaluation_command_holds_out_a_dataset_and_names_a_bad_one(tmp_path, capsys):
    import json

    from demogen_gym.cli import evaluate as evaluation
    from demogen_gym.experts.collect import collect

    source = tmp_path / "src.zarr"
    collect("DemoGen/PickCube-v0", episodes=2, seed=0, out=source, progress=False)
    out = tmp_path / "report.json"
    argv = ["--env", "DemoGen/PickCube-v0", "--policy", "random", "--episodes", "3", "--max-episode-steps", "2"]
    assert evaluation.main([*argv, "--hold-out", str(source), "--report", str(out)]) == 0
    (hold,) = json.loads(out.read_text())["hold_out"]
    assert hold["name"] == str(source) and hold["configurations"] == 2 and hold["nearest_m"] > SOURCE_RADIUS
    missing = tmp_path / "missing.zarr"
    capsys.readouterr()
    assert evaluation.main([*argv, "--hold-out", str(missing), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert str(missing) in err and "\n" not in err and "Traceback" not in err
    with pytest.raises(SystemExit):
        evaluation.main([*argv, "--hold-out", str(source), "--hold-out-radius", "-1"])
