"""DemoGen/BimanualBasket-v0: two robosuite Pandas, 16-D absolute EE-pose actions, scripted expert."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.envs.registry import ENVS
from tests.conftest import check_env_without_warnings

pytest.importorskip("robosuite")
pytest.importorskip("mink")

from demogen_gym.data.layout import BIMANUAL  # noqa: E402
from demogen_gym.envs.bimanual_env import (  # noqa: E402 -- after the skips: needs robosuite and mink
    BASKET_SIZE,
    BASKET_Z,
    BIMANUAL_DIM,
    GOAL_XY,
    ITEM_HALF,
    WALL,
    BimanualBasket,
    BimanualBasketEnv,
    basket_success,
)
from demogen_gym.exceptions import InvalidPoseError, WorkspaceError  # noqa: E402
from demogen_gym.experts import make_expert  # noqa: E402

ENV_ID = "DemoGen/BimanualBasket-v0"


@pytest.fixture(scope="module")
def env():
    """One ``gym.make`` env for the module: building two Pandas costs seconds."""
    env = gym.make(ENV_ID, point_labels=True)
    yield env
    env.close()


@pytest.fixture
def task_env(env):
    """The unwrapped task env (raw depth observations)."""
    return env.unwrapped


def _hold(obs: dict) -> np.ndarray:
    """The action that keeps both arms where they are, grippers open."""
    a = obs[keys.AGENT_POS].astype(np.float64).copy()
    a[[7, 15]] = -1.0
    return a


def test_registered_with_the_table_limit_and_task_record():
    assert gym.registry[ENV_ID].max_episode_steps == ENVS[ENV_ID].max_episode_steps == BimanualBasket.max_episode_steps
    task = BimanualBasket()  # the constructor checks the record
    assert task.env_id == ENV_ID and task.object_names == ("basket", "item")
    # Datasets collected from it store the 16-D layout (collect reads these attributes).
    assert BimanualBasketEnv.action_layout == BimanualBasketEnv.agent_pos_layout == BIMANUAL
    assert [p.name for p in BIMANUAL.parts] == ["left_ee_pose", "left_gripper", "right_ee_pose", "right_gripper"]


def test_check_env_and_the_point_cloud_observation(env):
    assert isinstance(env.unwrapped, BimanualBasketEnv)
    check_env_without_warnings(env.unwrapped)
    check_env_without_warnings(env)
    obs, info = env.reset(seed=0)
    assert env.action_space.shape == (BIMANUAL_DIM,)
    assert obs[keys.AGENT_POS].shape == (16,) and obs[keys.AGENT_POS].dtype == np.float32
    assert obs[keys.POINT_CLOUD].shape == (512, 3)
    labels = obs[keys.POINT_LABELS]
    # Both objects and the robots are seen (0 robots, 1 basket, 2 item).
    assert {0, 1, 2} <= set(np.unique(labels).tolist())
    for k, name in enumerate(env.unwrapped.object_names, start=1):
        centre = obs[keys.POINT_CLOUD][labels == k].mean(axis=0)
        assert np.linalg.norm(centre[:2] - info[keys.OBJECT_POSES][name][:2]) < 0.05, name
    assert not info[keys.IS_SUCCESS]


def test_each_half_of_the_action_drives_its_own_arm(task_env):
    obs, _ = task_env.reset(seed=1)
    start = obs[keys.AGENT_POS].copy()
    action = _hold(obs)
    action[0] += 0.06  # the left arm's x only
    for _ in range(30):
        obs, _, _, _, info = task_env.step(action)
    moved = obs[keys.AGENT_POS] - start
    assert abs(moved[0] - 0.06) < 0.005  # left arm (the robot at y = +0.25) followed its target
    assert start[1] > 0.2 and np.linalg.norm(moved[8:11]) < 0.003  # the right arm stayed
    assert np.allclose(obs[keys.AGENT_POS][[7, 15]], 1.0, atol=0.05)  # both grippers open
    assert info["left_ik_reached"] and info["right_ik_reached"]


def test_gripper_commands_are_per_arm(task_env):
    obs, _ = task_env.reset(seed=2)
    action = _hold(obs)
    action[15] = 1.0  # close the right gripper only
    for _ in range(15):
        obs, *_ = task_env.step(action)
    assert obs[keys.AGENT_POS][7] > 0.9 and obs[keys.AGENT_POS][15] < 0.1


def test_reset_options_and_bad_input_fail_in_one_line(task_env):
    poses = {"basket": [0.08, -0.2, BASKET_Z, 1, 0, 0, 0], "item": [0.0, 0.25, 0.8 + ITEM_HALF, 1, 0, 0, 0]}
    _, info = task_env.reset(seed=3, options={keys.OPT_OBJECT_POSES: poses})
    for name, pose in poses.items():
        assert np.allclose(info[keys.OBJECT_POSES][name], pose, atol=1e-6)
    with pytest.raises(WorkspaceError, match="basket"):
        task_env.reset(seed=3, options={keys.OPT_OBJECT_POSES: {"basket": [0.3, 0.3, BASKET_Z, 1, 0, 0, 0]}})
    task_env.reset(seed=3)
    with pytest.raises(InvalidPoseError, match="16 entries") as err:
        task_env.step(np.zeros(8))
    assert "\n" not in str(err.value)
    with pytest.raises(InvalidPoseError, match="non-finite"):
        task_env.step(np.full(16, np.nan))


def test_success_needs_the_basket_at_the_goal_and_the_item_resting_inside():
    up = np.array([1.0, 0, 0, 0])
    basket = np.array([*GOAL_XY, BASKET_Z])
    on_floor = basket + [0.0, 0.0, -BASKET_SIZE[2] / 2 + WALL + ITEM_HALF]
    assert basket_success(basket, up, on_floor)
    assert not basket_success(basket + [0.05, 0, 0], up, on_floor + [0.05, 0, 0])  # basket off the goal
    assert not basket_success(basket, up, on_floor + [0.08, 0, 0])  # item beside the basket
    assert not basket_success(basket, up, on_floor + [0, 0, 0.06])  # item still held above it
    tilted = np.array([np.cos(0.2), np.sin(0.2), 0, 0])  # 23 degrees about x
    assert not basket_success(basket, tilted, on_floor)


def test_expert_succeeds_in_the_gym_loop(env):
    expert = make_expert(env)
    for seed in (7,):
        obs, _ = env.reset(seed=seed)
        expert.reset()
        for _ in range(env.spec.max_episode_steps):
            obs, _, terminated, truncated, info = env.step(expert(obs))
            if terminated or truncated:
                break
        assert info[keys.IS_SUCCESS], seed
        assert np.linalg.norm(info[keys.OBJECT_POSES]["basket"][:2] - GOAL_XY) < 0.03


def test_missing_robosuite_is_one_line_at_make():
    code = f"import sys; sys.modules['robosuite'] = None\nimport gymnasium as gym, demogen_gym\ngym.make('{ENV_ID}')\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "DependencyNotInstalled" in last and "install the robosuite extra" in last, last


# --- bimanual generation (#15.2) ---------------------------------------------------------


@pytest.fixture(scope="module")
def bimanual_source(tmp_path_factory):
    """One expert source of the task (seed 0) as the generation core reads it, with its labels."""
    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.experts.collect import collect
    from demogen_gym.generation.dataset_io import source_from_dataset

    path = tmp_path_factory.mktemp("bimanual") / "source.zarr"
    collect(ENV_ID, 1, 0, path, progress=False)
    ds = load_dataset(path)
    return path, source_from_dataset(ds, 0), ds.episode(0).point_labels


def _moved(poses: np.ndarray, k: int, d: tuple[float, float, float]) -> np.ndarray:
    target = poses.copy()
    target[k, :3] += d
    return target


def test_each_arm_is_parsed_against_its_own_object(bimanual_source):
    from demogen_gym.generation.bimanual import parse_bimanual

    _, source, labels = bimanual_source
    parsed = parse_bimanual(source, labels)
    views = {a.arm: a for a in parsed.arms}
    assert views["left"].view.object_names == ("item", "item@release")
    assert views["right"].view.object_names == ("basket", "basket@release")
    for arm in parsed.arms:  # grasp skill, carry motion, placing skill, in that order
        kinds = [(s.kind, s.obj) for s in arm.segments]
        assert kinds == [("motion", None), ("skill", 0), ("motion", None), ("skill", 1)], (arm.arm, kinds)
    # The two views partition every source cloud: each slot belongs to exactly one arm.
    n = source.point_clouds.shape[1]
    for t in range(0, source.length, 10):
        slots = np.concatenate([a.slots[t, : a.counts[t]] for a in parsed.arms])
        assert np.array_equal(np.sort(slots), np.arange(n)), t


def test_the_source_configuration_gives_the_source_back(bimanual_source):
    from demogen_gym.generation.bimanual import generate_bimanual_one, parse_bimanual

    _, source, labels = bimanual_source
    demo = generate_bimanual_one(parse_bimanual(source, labels), source.object_poses)
    assert demo.actions.shape == (source.length, BIMANUAL_DIM)
    np.testing.assert_array_equal(demo.actions, source.actions.astype(np.float32))
    np.testing.assert_allclose(demo.agent_pos, source.agent_pos, atol=1e-6)
    np.testing.assert_allclose(demo.point_clouds, source.point_clouds[..., :3], atol=1e-6)


@pytest.mark.parametrize(("moved", "still"), [("item", "basket"), ("basket", "item")])
def test_moving_one_object_changes_only_its_arm(bimanual_source, moved, still):
    from demogen_gym.generation.bimanual import generate_bimanual_one, parse_bimanual

    _, source, labels = bimanual_source
    parsed = parse_bimanual(source, labels)
    names = source.object_names
    k = names.index(moved)
    d = np.array([0.03, -0.04, 0.0])
    demo = generate_bimanual_one(parsed, _moved(source.object_poses, k, tuple(d)))
    arm = parsed.arms[int(parsed.owner[k])]
    other = parsed.arms[int(parsed.owner[names.index(still)])]
    cols = {a.arm: BIMANUAL.pose_part(a.arm).slice for a in parsed.arms}
    # The other arm's commands are the source's, bit for bit; this arm's grasp moves by d.
    np.testing.assert_array_equal(
        demo.actions[:, cols[other.arm]], source.actions[:, cols[other.arm]].astype(np.float32)
    )
    grasp = arm.segments[1]
    shift = (
        demo.actions[grasp.start : grasp.end, cols[arm.arm]][:, :3]
        - source.actions[grasp.start : grasp.end, cols[arm.arm]][:, :3]
    )
    np.testing.assert_allclose(shift, np.broadcast_to(d, shift.shape), atol=1e-5)
    # Its placing is where the source placed (the goal does not move).
    place = arm.segments[3]
    np.testing.assert_allclose(
        demo.actions[place.start :, cols[arm.arm]], source.actions[place.start :, cols[arm.arm]], atol=1e-5
    )
    # In the first frame (all to-do) the moved object's points are shifted by d, the other's are not.
    first = source.first_frame_labels
    np.testing.assert_allclose(
        demo.point_clouds[0][first == k + 1] - source.point_clouds[0][first == k + 1, :3],
        np.broadcast_to(d, (int(np.sum(first == k + 1)), 3)),
        atol=1e-5,
    )
    j = names.index(still) + 1
    np.testing.assert_allclose(demo.point_clouds[0][first == j], source.point_clouds[0][first == j, :3], atol=1e-6)


def test_bimanual_generation_refuses_a_single_arm_source_in_one_line(bimanual_source):
    from dataclasses import replace

    from demogen_gym.data.layout import SINGLE_ARM
    from demogen_gym.generation.bimanual import parse_bimanual
    from demogen_gym.generation.source import GenerationError

    _, source, labels = bimanual_source
    single = replace(
        source,
        actions=source.actions[:, :8],
        agent_pos=source.agent_pos[:, :8],
        action_layout=SINGLE_ARM,
        agent_pos_layout=SINGLE_ARM,
    )
    with pytest.raises(GenerationError, match="left and a right arm") as err:
        parse_bimanual(single, labels)
    assert "\n" not in str(err.value)
    with pytest.raises(GenerationError, match="point labels must be"):
        parse_bimanual(source, labels[:, :10])


def test_generate_cli_takes_the_bimanual_path(bimanual_source, tmp_path, capsys):
    from demogen_gym.cli.generate import main as generate_main
    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.generation.bimanual import generate_bimanual_one, parse_bimanual

    path, source, labels = bimanual_source
    out = tmp_path / "generated.zarr"
    assert generate_main(["--source", str(path), "--n", "2", "--mode", "random", "--seed", "0", "--out", str(out)]) == 0
    ds = load_dataset(out)
    assert ds.info.action_layout == ds.info.agent_pos_layout == BIMANUAL and ds.num_episodes == 2
    parsed = parse_bimanual(source, labels)
    for i in range(2):
        ep = ds.episode(i)
        demo = generate_bimanual_one(parsed, ds.meta[keys.META_TARGET_OBJECT_POSES][i])
        np.testing.assert_array_equal(ep.action, demo.actions)
        np.testing.assert_array_equal(ep.point_cloud, demo.point_clouds)
    # Single-arm options are refused in one line, naming them.
    config = tmp_path / "gen.toml"
    config.write_text("settle_steps = 3\n")
    capsys.readouterr()
    argv = ["--source", str(path), "--n", "1", "--config", str(config), "--out", str(tmp_path / "x.zarr")]
    assert generate_main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "settle_steps" in err[0] and "bimanual" in err[0], err


@pytest.mark.slow
def test_generated_demos_succeed_open_loop_in_the_simulator(bimanual_source, tmp_path):
    from demogen_gym.data.dataset import DemoWriter, load_dataset
    from demogen_gym.generation.bimanual import generate_bimanual_one, parse_bimanual
    from demogen_gym.generation.dataset_io import episode_from_generated, workspace_from_dataset
    from demogen_gym.generation.target_configurations import random_targets
    from demogen_gym.learning.validation import validate_dataset

    path, source, labels = bimanual_source
    ds = load_dataset(path)
    parsed = parse_bimanual(source, labels)
    out = tmp_path / "generated.zarr"
    with DemoWriter.create(out, ds.info, attrs={keys.ATTR_WORKSPACES: ds.attrs[keys.ATTR_WORKSPACES]}) as writer:
        for i, t in enumerate(random_targets(workspace_from_dataset(ds, "generation"), 3, seed=1)):
            writer.append(episode_from_generated(generate_bimanual_one(parsed, t), source.first_frame_labels, seed=i))
    report = validate_dataset(out, progress=False)
    assert report["successes"] == 3, report["per_episode"]


@pytest.mark.slow
def test_dp3_trains_on_generated_16d_demos_and_acts_in_the_env(bimanual_source, tmp_path):
    """train.py and evaluate.py on the 16-D layout: a tiny DP3 run end to end (no success asked)."""
    import json

    import torch

    from demogen_gym.cli.evaluate import main as evaluate_main
    from demogen_gym.cli.generate import main as generate_main
    from demogen_gym.cli.train import main as train_main

    path, _, _ = bimanual_source
    generated, run = tmp_path / "generated.zarr", tmp_path / "run"
    assert generate_main(["--source", str(path), "--n", "4", "--seed", "0", "--out", str(generated)]) == 0
    train = ["--dataset", str(generated), "--config", "cpu", "--obs-action-pairs", "256", "--out", str(run)]
    assert train_main([*train, "--no-progress"]) == 0
    config = torch.load(run / "ckpt.pt", map_location="cpu", weights_only=False)["config"]
    assert config["action_dim"] == config["agent_pos_dim"] == BIMANUAL_DIM  # sized from the dataset's layout
    report = tmp_path / "report.json"
    argv = ["--env", ENV_ID, "--policy", str(run / "ckpt.pt"), "--episodes", "1", "--report", str(report)]
    assert evaluate_main([*argv, "--no-progress", "--max-episode-steps", "20"]) == 0
    result = json.loads(report.read_text())
    assert result["env_id"] == ENV_ID and result["episodes"] == 1 and len(result["results"]) == 1
