"""DemoGen/AdroitRelocate-v0: the Adroit hand on gymnasium-robotics with hand-base pose + finger joint actions."""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import DependencyNotInstalled

from demogen_gym.data import keys
from demogen_gym.envs.registry import ENVS, require_backend
from demogen_gym.exceptions import InvalidPoseError, WorkspaceError
from tests.conftest import check_env_without_warnings

pytest.importorskip("gymnasium_robotics")

from demogen_gym.envs.adroit_env import (  # noqa: E402
    ACTION_SIZE,
    BASE_JOINTS,
    HAND_JOINTS,
    AdroitRelocate,
    AdroitRelocateEnv,
)
from demogen_gym.experts import make_expert  # noqa: E402
from demogen_gym.experts.adroit_relocate import POWER_GRASP  # noqa: E402

ENV_ID = AdroitRelocate.env_id


@pytest.fixture
def env():
    e = AdroitRelocateEnv(labels=True)
    yield e
    e.close()


def _rollout(env, expert, seed, options=None, limit=250):
    """Run the expert to success or the limit; return the actions and the last info."""
    obs, info = env.reset(seed=seed, options=options)
    expert.reset()
    actions = []
    for _ in range(limit):
        action = expert(obs)
        actions.append(action)
        obs, _, terminated, _, info = env.step(action)
        if terminated:
            break
    return np.array(actions), info


def test_registered_in_the_one_table_with_its_expert():
    entry = ENVS[ENV_ID]
    assert entry.backend == "gymnasium_robotics"
    assert entry.max_episode_steps == AdroitRelocate.max_episode_steps
    assert ENV_ID in gym.registry


def test_missing_gymnasium_robotics_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium_robotics", None)
    with pytest.raises(DependencyNotInstalled, match=r"gymnasium_robotics.*pip install demogen-gym\[robotics\]"):
        require_backend(ENV_ID)
    with pytest.raises(DependencyNotInstalled, match="robotics"):
        gym.make(ENV_ID)


def test_gym_make_observations_and_labels(make_env):
    env = make_env(ENV_ID, point_labels=True)
    obs, info = env.reset(seed=0)
    assert obs[keys.AGENT_POS].shape == (ACTION_SIZE,) == (31,)
    assert obs[keys.POINT_CLOUD].shape == (512, 3)
    assert env.action_space.shape == (31,)
    # The camera sees the hand (0), the ball (1) and the goal marker (2), all inside the crop.
    assert set(np.unique(obs[keys.POINT_LABELS])) == {0, 1, 2}
    assert env.unwrapped.object_names == ("ball", "goal")
    for k, name in enumerate(env.unwrapped.object_names, start=1):
        centre = obs[keys.POINT_CLOUD][obs[keys.POINT_LABELS] == k].mean(axis=0)
        # Surface points of a 3.5 cm ball seen from one side: their mean lies within a radius of its centre.
        assert np.linalg.norm(centre - info[keys.OBJECT_POSES][name][:3]) < 0.035


def test_ranges_pick_the_object_ranges_and_workspace_still_works(make_env):
    assert make_env(ENV_ID).unwrapped.workspace == AdroitRelocate.evaluation
    for kwargs in ({"ranges": "generation"}, {"workspace": "generation"}):
        assert make_env(ENV_ID, **kwargs).unwrapped.workspace == AdroitRelocate.generation
    with pytest.raises(TypeError, match="disagree"):
        make_env(ENV_ID, ranges="generation", workspace="evaluation")


def test_check_env_clean(make_env):
    check_env_without_warnings(AdroitRelocateEnv())
    check_env_without_warnings(make_env(ENV_ID))


def test_base_targets_invert_the_base_kinematics(env):
    """base_targets(ee_pose at joints q) == q over random configurations inside the joint ranges."""
    rng = np.random.default_rng(0)
    m = env.model
    ranges = np.array([m.jnt_range[m.joint(j).id] for j in BASE_JOINTS])
    adr = [m.joint(j).qposadr[0] for j in BASE_JOINTS]
    import mujoco

    for _ in range(20):
        q = rng.uniform(ranges[:, 0], ranges[:, 1])
        env.data.qpos[adr] = q
        env.data.qpos[[m.joint(j).qposadr[0] for j in HAND_JOINTS]] = rng.uniform(-0.3, 0.3, len(HAND_JOINTS))
        mujoco.mj_forward(m, env.data)
        np.testing.assert_allclose(env.base_targets(env.ee_pose()), q, atol=1e-9)


def test_hand_base_tracks_an_absolute_target(env):
    """A held target is reached within 2 mm and 0.01 rad; the finger joints reach their targets."""
    env.reset(seed=0)
    assert env.gripper_opening() == 1.0  # fingers extended
    start = env.ee_pose()
    target = start.copy()
    target[:3] += [0.05, 0.15, 0.05]
    fingers = POWER_GRASP * 0.5
    for _ in range(80):
        _, _, _, _, info = env.step(np.concatenate([target, fingers]))
    assert not info[keys.ACTION_CLIPPED]
    ee = env.ee_pose()
    assert np.linalg.norm(ee[:3] - target[:3]) < 0.002
    assert abs(abs(float(np.dot(ee[3:], target[3:]))) - 1.0) < 1e-4
    assert np.max(np.abs(env.hand_joints() - fingers)) < 0.05
    assert 0.5 < env.gripper_opening() < 0.9  # half-way to the power grasp


def test_out_of_reach_target_is_clipped_and_reported(env):
    env.reset(seed=0)
    far = np.concatenate([[0.0, 0.4, 0.5], [1.0, 0, 0, 0], np.zeros(24)])
    _, _, _, _, info = env.step(far)
    assert info[keys.ACTION_CLIPPED]
    bent = np.concatenate([env.ee_pose(), np.full(24, 3.0)])
    _, _, _, _, info = env.step(bent)
    assert info[keys.ACTION_CLIPPED]


def test_bad_actions_fail_in_one_line(env):
    env.reset(seed=0)
    with pytest.raises(InvalidPoseError, match="31 finite numbers"):
        env.step(np.zeros(8))
    bad = np.zeros(31)
    bad[10] = np.nan
    with pytest.raises(InvalidPoseError, match="non-finite"):
        env.step(bad)


def test_reset_places_ball_and_goal_and_validates(env):
    _, info = env.reset(
        seed=0,
        options={"object_poses": {"ball": [0.05, 0.1, 0.035, 1, 0, 0, 0], "goal": [-0.05, 0.0, 0.18, 1, 0, 0, 0]}},
    )
    np.testing.assert_allclose(info[keys.OBJECT_POSES]["ball"][:3], [0.05, 0.1, 0.035], atol=1e-9)
    np.testing.assert_allclose(info[keys.OBJECT_POSES]["goal"][:3], [-0.05, 0.0, 0.18], atol=1e-9)
    with pytest.raises(WorkspaceError, match=r"'ball'.*x = 0\.3000"):
        env.reset(seed=0, options={"object_poses": {"ball": [0.3, 0.1, 0.035, 1, 0, 0, 0]}})


def test_expert_relocates_the_ball():
    env = AdroitRelocateEnv(ranges="generation")
    env.render_observations = False
    expert = make_expert(env, ENV_ID)
    try:
        for seed in range(3):
            _, info = _rollout(env, expert, seed)
            assert info[keys.IS_SUCCESS], seed
    finally:
        env.close()


def test_translated_base_pose_with_copied_fingers_replays_the_demo():
    """The paper's dexterous rule in the simulator: ball and goal moved by d, the source's base
    positions moved by d and its finger targets copied, the open-loop replay still succeeds."""
    env = AdroitRelocateEnv(terminate_on_success=False)
    env.render_observations = False
    expert = make_expert(env, ENV_ID)
    try:
        poses = {"ball": [0.0, 0.05, 0.035, 1, 0, 0, 0], "goal": [0.05, 0.1, 0.18, 1, 0, 0, 0]}
        source, info = _rollout(env, expert, 0, {"object_poses": poses}, limit=150)
        assert info[keys.IS_SUCCESS]
        d = np.array([-0.06, 0.04, 0.0])
        moved = {k: np.add(v, np.concatenate([d, np.zeros(4)])) for k, v in poses.items()}
        env.reset(seed=0, options={"object_poses": moved})
        adapted = source.copy()
        adapted[:, :3] += d
        for action in adapted:
            _, _, _, _, info = env.step(action)
        assert info[keys.IS_SUCCESS]
        # The fingers were copied, not moved: same joint targets as the source.
        np.testing.assert_array_equal(adapted[:, 7:], source[:, 7:])
    finally:
        env.close()


@pytest.fixture(scope="module")
def source_path(tmp_path_factory):
    """One expert source demo (seed 0) recorded by collect(), as scripts/collect.py does."""
    from demogen_gym.experts.collect import collect

    out = tmp_path_factory.mktemp("adroit") / "source.zarr"
    stats = collect(ENV_ID, episodes=1, seed=0, out=out, progress=False)
    assert stats.kept == 1
    return out


def test_collect_writes_a_31d_source_demo(source_path):
    from demogen_gym.data.dataset import load_dataset

    ds = load_dataset(source_path)
    episode = ds.episode(0)
    assert episode.action.shape[1] == episode.agent_pos.shape[1] == 31
    assert ds.info.action_layout == ds.info.agent_pos_layout == AdroitRelocateEnv.action_layout
    assert episode.point_cloud.shape[1:] == (512, 3)
    assert set(np.unique(episode.first_frame_labels)) == {0, 1, 2}


def test_generated_demos_move_the_base_copy_the_fingers_and_succeed_open_loop(source_path):
    """DemoGen on the hand: 6 random generation-range targets; in every skill frame the base
    position is the source's plus its object's translation, every frame's finger targets are
    a source frame's, and each demo replayed open-loop in the simulator relocates the ball."""
    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.generation import GenerationConfig, generate, random_targets
    from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset

    ds = load_dataset(source_path)
    (source,) = sources_from_dataset(ds)
    demos = generate([source], random_targets(workspace_from_dataset(ds), 6, seed=0), GenerationConfig(seed=0))
    names = ds.info.object_names
    env = AdroitRelocateEnv(ranges="generation", terminate_on_success=False)
    env.render_observations = False
    try:
        for demo in demos:
            np.testing.assert_array_equal(demo.actions[:, 7:], source.actions[demo.source_frame, 7:])
            skills = [s for s in demo.segments if s.kind == "skill"]
            assert [names[s.obj] for s in skills] == ["ball", "goal"]
            for seg in skills:
                shift = demo.target_poses[seg.obj, :3] - source.object_poses[seg.obj, :3]
                frames = np.arange(seg.start, seg.end)
                np.testing.assert_allclose(
                    demo.actions[frames, :3], source.actions[demo.source_frame[frames], :3] + shift, atol=1e-5
                )
            poses = {n: demo.target_poses[k] for k, n in enumerate(names)}
            env.reset(seed=0, options={"object_poses": poses})
            for action in demo.actions:
                _, _, _, _, info = env.step(action)
            assert info[keys.IS_SUCCESS], demo.target_poses[:, :3].tolist()
    finally:
        env.close()
