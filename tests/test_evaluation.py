import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from demogen_gym.cli.evaluate import main
from demogen_gym.data import keys
from demogen_gym.experts.collect import collect
from demogen_gym.learning.evaluation import (
    ActionChunking,
    PolicySpecError,
    evaluate,
    evaluation_configurations,
    load_policy,
)
from demogen_gym.learning.training import CheckpointError, train

torch.set_num_threads(1)

ENV = "DemoGen/PickCube-v0"
STEPS = 80  # episode limit for these tests: the expert needs ~40-65 steps, failures run to it
EPISODES = 4


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, tiny_dp3):
    root = tmp_path_factory.mktemp("eval")
    src = root / "pick_cube.zarr"
    collect(ENV, episodes=2, seed=0, out=src, progress=False)
    cfg = tiny_dp3()
    return train([src], root / "run", cfg, obs_action_pairs=20 * 16, seed=0, progress=False).checkpoint


@pytest.fixture(scope="module")
def sb3_model(tmp_path_factory):
    from stable_baselines3 import PPO

    env = gym.make(ENV)
    try:
        # An untrained PPO on the Dict observation: SB3's MultiInputPolicy takes it as is.
        model = PPO("MultiInputPolicy", env, n_steps=8, batch_size=8, seed=0, device="cpu")
    finally:
        env.close()
    path = tmp_path_factory.mktemp("sb3") / "ppo.zip"
    model.save(path)
    return path


@pytest.fixture(scope="module")
def pick_env():
    env = gym.make(ENV)
    yield env
    env.close()


@pytest.fixture(scope="module")
def expert_report():
    return evaluate(ENV, "expert", EPISODES, seed=0, max_episode_steps=STEPS, progress=False)


def configs_of(report):
    return [r.object_poses for r in report.results]


def test_configurations_are_fixed_by_the_seed_and_inside_the_evaluation_range(make_env):
    env = make_env(ENV, workspace="evaluation")
    a = evaluation_configurations(env, 6, seed=3)
    b = evaluation_configurations(env, 4, seed=3)
    c = evaluation_configurations(env, 4, seed=4)
    for x, y in zip(a, b, strict=False):  # a smaller set is a prefix of a larger one
        np.testing.assert_array_equal(x["cube"], y["cube"])
    assert not np.allclose(a[0]["cube"], c[0]["cube"])
    for config in a:
        env.unwrapped.workspace.validate(config)
    xy = np.array([config["cube"][:2] for config in a])
    assert len(np.unique(xy.round(4), axis=0)) == len(a)


def test_action_chunking_executes_three_of_four_predicted_actions():
    calls = []

    def predict(obs):
        calls.append(obs)
        return np.arange(4)[:, None] * np.ones((4, 8)) + 10 * len(calls)

    act = ActionChunking(predict, n_action_steps=3, start=1)
    first = [act(t)[0] for t in range(7)]
    assert first == [11, 12, 13, 21, 22, 23, 31] and calls == [0, 3, 6]
    act.reset()
    assert act(99)[0] == 41 and calls[-1] == 99  # reset drops the queue: a fresh chunk
    with pytest.raises(ValueError, match="H >= start \\+ n_action_steps = 4"):
        ActionChunking(lambda obs: np.zeros((3, 8)), n_action_steps=3, start=1)(None)


def test_expert_scores_far_above_random_on_the_same_configurations(expert_report, tmp_path):
    rand = evaluate(
        ENV,
        "demogen_gym.learning.evaluation:random_policy",
        EPISODES,
        seed=0,
        max_episode_steps=STEPS,
        progress=False,
        report=tmp_path / "r.json",
        heatmap=tmp_path / "r.png",
    )
    assert configs_of(rand) == configs_of(expert_report)
    assert expert_report.success_rate >= 0.75 and rand.success_rate <= 0.25
    assert expert_report.policy_kind == "expert" and rand.policy_kind == "factory"
    for r in expert_report.results:  # terminate_on_success: an episode ends at its first success
        assert r.success == (r.first_success_step is not None) and (not r.success or r.steps == r.first_success_step)
    assert all(r.steps == STEPS for r in rand.results if not r.success)
    saved = json.loads((tmp_path / "r.json").read_text())
    assert saved["success_rate"] == rand.success_rate and len(saved["results"]) == EPISODES
    assert saved["max_episode_steps"] == STEPS and saved["env_id"] == ENV
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sb3_model_and_dp3_checkpoint_run_through_the_same_loop(expert_report, sb3_model, checkpoint, tmp_path):
    sb3 = evaluate(ENV, f"sb3:PPO:{sb3_model}", EPISODES, seed=0, max_episode_steps=STEPS, progress=False)
    dp3 = evaluate(
        ENV, str(checkpoint), EPISODES, seed=0, max_episode_steps=STEPS, progress=False, heatmap=tmp_path / "dp3.png"
    )
    for report, kind in ((sb3, "sb3"), (dp3, "dp3")):
        assert report.policy_kind == kind and report.episodes == EPISODES
        assert configs_of(report) == configs_of(expert_report)
        assert all(1 <= r.steps <= STEPS for r in report.results)
    assert (tmp_path / "dp3.png").stat().st_size > 5_000


def test_dp3_policy_sees_a_stacked_history_and_acts_in_the_action_space(checkpoint, make_env):
    env = make_env(ENV)
    loaded = load_policy(str(checkpoint), env, seed=0, device="cpu")
    assert loaded.env.observation_space[keys.POINT_CLOUD].shape == (2, 512, 3)
    assert loaded.env.observation_space[keys.AGENT_POS].shape == (2, 8)
    obs, _ = loaded.env.reset(seed=0)
    loaded.policy.reset()
    actions = [loaded.policy(obs) for _ in range(3)]
    assert all(a.shape == (8,) and np.all(np.isfinite(a)) for a in actions)
    # The same seed gives the same actions (the diffusion noise is seeded per evaluation).
    again = load_policy(str(checkpoint), env, seed=0, device="cpu")
    again.policy.reset()
    np.testing.assert_array_equal(again.policy(obs), actions[0])


@pytest.mark.parametrize(
    "spec, error, match",
    [
        ("nonsense", PolicySpecError, "expected a DP3 checkpoint path ending in '.pt', 'module:factory'"),
        ("sb3:FOO:model.zip", PolicySpecError, "unknown stable-baselines3 algorithm 'FOO'; expected one of .*'PPO'"),
        ("sb3:PPO", PolicySpecError, "'sb3:ALGO:path.zip'"),
        ("sb3:PPO:/no/such/model.zip", PolicySpecError, "no such model file"),
        ("model.zip", PolicySpecError, "write 'sb3:ALGO:model.zip'"),
        ("no_such_module_xyz:make", PolicySpecError, "cannot import module 'no_such_module_xyz'"),
        ("demogen_gym.learning.evaluation:no_such_factory", PolicySpecError, "has no callable 'no_such_factory'"),
        ("/no/such/ckpt.pt", CheckpointError, "no such checkpoint file"),
    ],
)
def test_bad_policy_strings_say_what_was_expected(spec, error, match, pick_env):
    with pytest.raises(error, match=match):
        load_policy(spec, pick_env)


def test_models_and_checkpoints_of_another_task_are_rejected(checkpoint, make_env, pick_env, tmp_path):
    with pytest.raises(CheckpointError, match="trained on 'DemoGen/PickCube-v0', but the task is 'DemoGen/BoxLid-v0'"):
        load_policy(str(checkpoint), make_env("DemoGen/BoxLid-v0"))
    from stable_baselines3 import PPO

    cartpole = gym.make("CartPole-v1")
    PPO("MlpPolicy", cartpole, n_steps=8, batch_size=8, device="cpu").save(tmp_path / "cartpole.zip")
    cartpole.close()
    with pytest.raises(PolicySpecError, match="trained on observations Box.*but 'DemoGen/PickCube-v0' gives Dict"):
        load_policy(f"sb3:PPO:{tmp_path / 'cartpole.zip'}", pick_env)


def test_evaluate_cli_reports_bad_policies(capsys):
    assert main(["--env", ENV, "--policy", "nonsense", "--episodes", "1", "--no-progress"]) == 2
    assert "'sb3:ALGO:path.zip'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--env", "DemoGen/NoSuchTask-v0", "--policy", "expert"])
    assert "unknown env id" in capsys.readouterr().err


def test_grid_mode_runs_every_cell_of_the_uniform_grid_and_maps_success_per_cell(pick_env, tmp_path):
    from demogen_gym.learning.evaluation import plot_success_map

    report = evaluate(
        ENV,
        "expert",
        seed=0,
        max_episode_steps=STEPS,
        progress=False,
        grid=3,
        report=tmp_path / "g.json",
        heatmap=tmp_path / "g.png",
    )
    cube = pick_env.unwrapped.workspace.range_of("cube")
    assert report.grid == 3 and report.episodes == 9 == len(report.results)
    # Exactly the 3 x 3 grid over the evaluation range, corners included, cell (i, j) = (x index, y index).
    xs, ys = np.linspace(cube.low[0], cube.high[0], 3), np.linspace(cube.low[1], cube.high[1], 3)
    for r in report.results:
        i, j = r.cell
        np.testing.assert_allclose(r.object_poses["cube"], cube.pose(xs[i], ys[j]))
    assert sorted(r.cell for r in report.results) == [(i, j) for i in range(3) for j in range(3)]
    rates = np.asarray(report.cell_success_rate)
    assert rates.shape == (3, 3)
    for r in report.results:
        assert rates[r.cell] == float(r.success)
    assert report.success_rate == rates.mean() >= 0.75
    saved = json.loads((tmp_path / "g.json").read_text())
    assert saved["grid"] == 3 and saved["cell_success_rate"] == report.cell_success_rate
    assert [tuple(r["cell"]) for r in saved["results"]] == [r.cell for r in report.results]
    assert (tmp_path / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # One panel per object plus the colour bar; the panel's cells are coloured by the per-cell rates.
    fig = plot_success_map(report, tmp_path / "again.png")
    assert len(fig.axes) == len(report.workspace) + 1 == 2
    np.testing.assert_array_equal(fig.axes[0].collections[0].get_array(), rates.T)  # rows along y


def test_grid_is_the_same_for_every_policy_and_puts_every_object_on_its_own_grid(make_env, tmp_path):
    from demogen_gym.learning.evaluation import grid_configurations, plot_success_map

    rand = evaluate(
        ENV, "demogen_gym.learning.evaluation:random_policy", seed=5, max_episode_steps=5, progress=False, grid=2
    )
    expert_cells = grid_configurations(make_env(ENV, workspace="evaluation"), 2)
    assert [r.object_poses for r in rand.results] == [
        {k: v.tolist() for k, v in poses.items()} for _, poses in expert_cells
    ]
    two = make_env("DemoGen/BoxLid-v0", workspace="evaluation")
    ws = two.unwrapped.workspace
    assert len(ws.objects) == 2
    for (i, j), poses in grid_configurations(two, 3):
        for o in ws.objects:  # every object at cell (i, j) of its own grid
            np.testing.assert_allclose(
                poses[o.name][:2], [np.linspace(o.low[0], o.high[0], 3)[i], np.linspace(o.low[1], o.high[1], 3)[j]]
            )
    # One panel per object: two for the two-object task, in grid mode (+ colour bar) and random mode.
    boxlid_grid = evaluate("DemoGen/BoxLid-v0", "random", seed=0, max_episode_steps=2, progress=False, grid=2)
    assert [r.cell for r in boxlid_grid.results] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert len(plot_success_map(boxlid_grid, tmp_path / "grid2.png").axes) == 3
    boxlid_random = evaluate("DemoGen/BoxLid-v0", "random", 2, seed=0, max_episode_steps=2, progress=False)
    assert boxlid_random.grid is None and all(r.cell is None for r in boxlid_random.results)
    assert len(plot_success_map(boxlid_random, tmp_path / "scatter.png").axes) == 2


@pytest.mark.parametrize("bad", ["0", "-1"])
def test_bad_grid_values_fail_in_one_line(bad, capsys):
    with pytest.raises(SystemExit) as err:
        main(["--env", ENV, "--policy", "random", "--grid", bad, "--no-progress"])
    assert err.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(f"--grid must be positive, got {bad}")
    with pytest.raises(ValueError, match=f"grid must be positive, got {bad}"):
        evaluate(ENV, "random", grid=int(bad), progress=False)


def test_grid_and_episodes_together_are_refused(capsys):
    with pytest.raises(SystemExit):
        main(["--env", ENV, "--policy", "random", "--grid", "3", "--episodes", "5"])
    assert "--grid 3 runs 9 episodes; drop --episodes" in capsys.readouterr().err
    with pytest.raises(ValueError, match="a 3 x 3 grid runs 9 episodes, got episodes=5"):
        evaluate(ENV, "random", episodes=5, grid=3, progress=False)
