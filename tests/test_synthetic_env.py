import dataclasses
import shutil
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.envs.synthetic_env import (
    INFO_EPISODE,
    INFO_EXPERT_ACTION,
    INFO_STEP_EXPERT_ACTION,
    OPT_EPISODE,
    SYNTHETIC_ENV_ID,
    SyntheticDemoEnv,
    register_synthetic_env,
)
from demogen_gym.exceptions import DatasetError, InvalidPoseError, MalformedDatasetError, MissingKeyError
from demogen_gym.geometry.pose import AGENT_POS_HIGH as _AGENT_HIGH
from demogen_gym.geometry.pose import AGENT_POS_LOW as _AGENT_LOW
from demogen_gym.geometry.pose import GRIPPER, QUAT
from tests.conftest import check_env_without_warnings

ABSENT_ID = "DemoGen/NotInstalledTask-v0"  # never registered: its spaces must come from the data
TASK_ID = "DemoGen/PickCube-v0"
needs_task = pytest.mark.skipif(TASK_ID not in gym.registry, reason="MetaWorld is not installed")
LENGTHS = (4, 1, 6)
DATA_LABELS = f"{keys.DATA_GROUP}/{keys.POINT_LABELS}"


@pytest.fixture(scope="module", autouse=True)
def registered():
    register_synthetic_env()


def make_info(env_id=ABSENT_ID, env_kwargs=None):
    return DatasetInfo(
        env_id=env_id,
        env_kwargs={"point_labels": True} if env_kwargs is None else env_kwargs,
        object_names=("cube", "plate"),
        camera_intrinsics=np.eye(3),
        camera_extrinsics=np.eye(4),
        camera_resolution=(64, 48),
    )


def random_episode(rng, t, n=32, cols=3, labels=True):
    quat = rng.normal(size=(t, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    cloud = rng.uniform(-0.5, 1.0, size=(t, n, cols))
    if cols == 6:
        cloud[..., 3:] = rng.uniform(0, 1, size=(t, n, 3))
    return Episode(
        point_cloud=cloud.astype(np.float32),
        agent_pos=np.concatenate([rng.uniform(-0.5, 0.5, (t, 3)), quat, rng.uniform(0, 1, (t, 1))], 1).astype(
            np.float32
        ),
        action=rng.normal(size=(t, 8)).astype(np.float32),
        initial_object_poses=rng.normal(size=(2, 7)),
        first_frame_labels=rng.integers(0, 3, n).astype(np.int32),
        seed=int(rng.integers(100)),
        point_labels=rng.integers(0, 3, (t, n)).astype(np.int32) if labels else None,
    )


def write_dataset(path, lengths=LENGTHS, info=None, seed=0, **episode_kwargs):
    rng = np.random.default_rng(seed)
    episodes = [random_episode(rng, t, **episode_kwargs) for t in lengths]
    writer = DemoWriter.create(path, info or make_info(), overwrite=True)
    for ep in episodes:
        writer.append(ep)
    return episodes


@pytest.fixture
def dataset(tmp_path):
    path = tmp_path / "replay.zarr"
    return path, write_dataset(path)


def assert_same_array(got, want):
    assert got.dtype == want.dtype and got.shape == want.shape
    assert got.tobytes() == want.tobytes()


def recorded_obs(ep, t, labels=True):
    obs = {keys.POINT_CLOUD: ep.point_cloud[t], keys.AGENT_POS: ep.agent_pos[t]}
    if labels:
        obs[keys.POINT_LABELS] = ep.point_labels[t]
    return obs


def replay_expert(env, episode):
    """Step episode ``episode`` with the expert actions; returns (observations, rewards, infos, reset info)."""
    obs, info = env.reset(seed=0, options={OPT_EPISODE: episode})
    observations, rewards, infos = [obs], [], []
    first = info
    terminated = False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(info[INFO_EXPERT_ACTION])
        assert truncated is False and isinstance(terminated, bool)
        observations.append(obs)
        rewards.append(reward)
        infos.append(info)
        assert len(rewards) <= 1000, "the replay never terminates"
    return observations, rewards, infos, first


def test_registration_is_idempotent(dataset):
    register_synthetic_env()
    spec = gym.spec(SYNTHETIC_ENV_ID)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered over
        register_synthetic_env()
    assert gym.spec(SYNTHETIC_ENV_ID) is spec
    assert spec.entry_point == "demogen_gym.envs.synthetic_env:SyntheticDemoEnv"
    assert spec.max_episode_steps is None
    env = gym.make(SYNTHETIC_ENV_ID, dataset=dataset[0])
    assert isinstance(env.unwrapped, SyntheticDemoEnv)
    env.close()


@pytest.mark.parametrize("variant", [{}, {"cols": 6}, {"labels": False}])
def test_check_env_passes(tmp_path, variant):
    path = tmp_path / "d.zarr"
    write_dataset(path, **variant)
    check_env_without_warnings(SyntheticDemoEnv(path), skip_render_check=True)
    # Through gym.make, with the spec that check_env needs to try every render mode.
    env = gym.make(SYNTHETIC_ENV_ID, dataset=path)
    check_env_without_warnings(env, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("through_make", [False, True])
def test_expert_actions_replay_the_recording_exactly(dataset, through_make):
    path, episodes = dataset
    env = gym.make(SYNTHETIC_ENV_ID, dataset=path) if through_make else SyntheticDemoEnv(path)
    for i, ep in enumerate(episodes):
        observations, rewards, infos, first = replay_expert(env, i)
        assert len(rewards) == ep.length
        assert first[INFO_EPISODE] == i and first[keys.IS_SUCCESS] is False
        assert_same_array(first[INFO_EXPERT_ACTION], ep.action[0])
        # Every step: reward exactly 0, the next recorded observation; the last one repeats.
        assert all(r == 0.0 and type(r) is float for r in rewards)
        for t, obs in enumerate(observations):
            assert sorted(obs) == sorted(env.observation_space.spaces)
            for key, want in recorded_obs(ep, min(t, ep.length - 1)).items():
                assert_same_array(obs[key], want)
        for t, info in enumerate(infos):
            assert_same_array(info[INFO_STEP_EXPERT_ACTION], ep.action[t])
            assert_same_array(info[INFO_EXPERT_ACTION], ep.action[min(t + 1, ep.length - 1)])
            assert info[INFO_EPISODE] == i
            assert info[keys.IS_SUCCESS] is (t == ep.length - 1)
        with pytest.raises(ResetNeeded, match=f"terminated after its {ep.length} recorded steps"):
            env.step(ep.action[-1])
    env.close()


def test_reward_is_minus_the_euclidean_distance_and_does_not_steer(dataset):
    path, episodes = dataset
    ep = episodes[0]
    env = SyntheticDemoEnv(path)
    _, info = env.reset(options={OPT_EPISODE: 0})
    delta = np.zeros(8)
    delta[[0, 7]] = 0.3, 0.4
    obs, reward, *_ = env.step(info[INFO_EXPERT_ACTION].astype(np.float64) + delta)
    assert reward == pytest.approx(-0.5, abs=1e-6)
    rng = np.random.default_rng(1)
    wild = rng.normal(size=8) * 10
    _, reward, *_ = env.step(wild)
    assert reward == pytest.approx(-np.linalg.norm(wild - ep.action[1].astype(np.float64)), rel=1e-12)
    # A replay: the observations follow the recording whatever the policy does.
    obs, *_ = env.step(np.zeros(8, np.float32))
    assert_same_array(obs[keys.POINT_CLOUD], ep.point_cloud[3])


def test_random_episodes_come_from_np_random(dataset):
    path, episodes = dataset
    env = SyntheticDemoEnv(path)
    drawn = [env.reset(seed=s)[1][INFO_EPISODE] for s in range(30)]
    assert drawn == [env.reset(seed=s)[1][INFO_EPISODE] for s in range(30)]
    assert set(drawn) == set(range(len(episodes)))
    other = SyntheticDemoEnv(path)
    a = [env.reset(seed=5)[1][INFO_EPISODE]] + [env.reset()[1][INFO_EPISODE] for _ in range(10)]
    b = [other.reset(seed=5)[1][INFO_EPISODE]] + [other.reset()[1][INFO_EPISODE] for _ in range(10)]
    assert a == b
    obs, info = env.reset(seed=3)
    assert_same_array(obs[keys.AGENT_POS], episodes[info[INFO_EPISODE]].agent_pos[0])


@pytest.mark.parametrize("episode", [3, -1, 10, 1.0, "0", True, np.float32(2)])
def test_bad_episode_option_names_value_and_count(dataset, episode):
    env = SyntheticDemoEnv(dataset[0])
    with pytest.raises(ValueError) as err:
        env.reset(options={OPT_EPISODE: episode})
    assert repr(episode) in str(err.value) and "3 episodes" in str(err.value)


def test_numpy_integer_episode_and_unknown_options(dataset):
    env = SyntheticDemoEnv(dataset[0])
    _, info = env.reset(options={OPT_EPISODE: np.int64(2)})
    assert info[INFO_EPISODE] == 2
    with pytest.raises(ValueError, match=r"unknown reset options \['colour'\]"):
        env.reset(options={"colour": "red"})


def test_step_order_is_enforced(dataset):
    env = SyntheticDemoEnv(dataset[0])
    with pytest.raises(ResetNeeded, match="before calling env.reset"):
        env.step(np.zeros(8))
    env.reset(options={OPT_EPISODE: 1})  # one recorded step
    *_, terminated, _, info = env.step(np.zeros(8))
    assert terminated and info[keys.IS_SUCCESS]
    with pytest.raises(ResetNeeded, match="episode 1 terminated after its 1 recorded steps"):
        env.step(np.zeros(8))
    env.reset(options={OPT_EPISODE: 1})  # a reset starts it over
    *_, terminated, _, _ = env.step(np.zeros(8))
    assert terminated


def test_bad_actions_are_rejected(dataset):
    env = SyntheticDemoEnv(dataset[0])
    env.reset(options={OPT_EPISODE: 0})
    with pytest.raises(InvalidPoseError, match="must have 8 entries"):
        env.step(np.zeros(7))
    with pytest.raises(InvalidPoseError, match="non-finite"):
        env.step(np.r_[np.zeros(7), np.nan])


def test_observations_and_infos_are_copies(dataset):
    path, episodes = dataset
    env = SyntheticDemoEnv(path)
    obs, info = env.reset(options={OPT_EPISODE: 0})
    obs[keys.POINT_CLOUD][:] = 7.0
    obs[keys.AGENT_POS][:] = 7.0
    info[INFO_EXPERT_ACTION][:] = 7.0
    obs, info = env.reset(options={OPT_EPISODE: 0})
    assert_same_array(obs[keys.POINT_CLOUD], episodes[0].point_cloud[0])
    assert_same_array(info[INFO_EXPERT_ACTION], episodes[0].action[0])
    assert_same_array(env.dataset.data[keys.DATA_AGENT_POS][0], episodes[0].agent_pos[0])


def test_a_loaded_dataset_is_accepted(dataset):
    path, episodes = dataset
    ds = load_dataset(path)
    for env in (SyntheticDemoEnv(ds), gym.make(SYNTHETIC_ENV_ID, dataset=ds)):
        obs, _ = env.reset(options={OPT_EPISODE: 2})
        assert_same_array(obs[keys.POINT_LABELS], episodes[2].point_labels[0])
    with pytest.raises(TypeError, match="path or a DemoDataset, got int"):
        SyntheticDemoEnv(3)


@pytest.mark.parametrize(
    ("kwargs", "labels", "has_labels_key"),
    [({"point_labels": True}, True, True), ({"point_labels": True}, False, False), ({}, True, False)],
)
def test_point_labels_only_when_asked_and_recorded(tmp_path, kwargs, labels, has_labels_key):
    path = tmp_path / "d.zarr"
    episodes = write_dataset(path, info=make_info(env_kwargs=kwargs), labels=labels)
    env = SyntheticDemoEnv(path)
    want = {keys.POINT_CLOUD, keys.AGENT_POS} | ({keys.POINT_LABELS} if has_labels_key else set())
    assert set(env.observation_space.spaces) == want
    obs, _ = env.reset(options={OPT_EPISODE: 0})
    assert set(obs) == want and obs in env.observation_space
    if has_labels_key:
        assert env.observation_space[keys.POINT_LABELS] == gym.spaces.Box(0, 2, (32,), np.int32)
        assert_same_array(obs[keys.POINT_LABELS], episodes[0].point_labels[0])


@pytest.mark.parametrize("cols", [3, 6])
def test_spaces_from_the_data_when_the_task_is_not_installed(tmp_path, cols):
    path = tmp_path / "d.zarr"
    episodes = write_dataset(path, cols=cols)
    env = SyntheticDemoEnv(path)
    assert env.spaces_source == "data"
    assert env.observation_space[keys.AGENT_POS] == gym.spaces.Box(_AGENT_LOW, _AGENT_HIGH, dtype=np.float32)
    cloud = env.observation_space[keys.POINT_CLOUD]
    assert cloud.shape == (32, cols) and cloud.dtype == np.float32
    assert np.all(np.isfinite(cloud.low)) and np.all(np.isfinite(cloud.high))
    points = np.concatenate([ep.point_cloud for ep in episodes])
    assert np.all(cloud.low[:, :3] < points[..., :3].min()) and np.all(cloud.high[:, :3] > points[..., :3].max())
    if cols == 6:
        assert np.all(cloud.low[:, 3:] == 0) and np.all(cloud.high[:, 3:] == 1)
    actions = np.concatenate([ep.action for ep in episodes])
    space = env.action_space
    assert space.shape == (8,) and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert all(space.contains(a) for a in actions)
    for part in (QUAT, GRIPPER):
        assert np.all(space.low[part] <= -1) and np.all(space.high[part] >= 1)


def test_agent_pos_bounds_do_not_need_mujoco(tmp_path, monkeypatch):
    path = tmp_path / "d.zarr"
    write_dataset(path)
    monkeypatch.setitem(sys.modules, "demogen_gym.envs.metaworld_env", None)  # makes its import fail
    env = SyntheticDemoEnv(path)
    assert env.observation_space[keys.AGENT_POS] == gym.spaces.Box(_AGENT_LOW, _AGENT_HIGH, dtype=np.float32)
    check_env_without_warnings(env, skip_render_check=True)


def test_bad_dataset_inputs_name_file_and_key(tmp_path):
    with pytest.raises(DatasetError, match=r"nowhere\.zarr: no such dataset"):
        SyntheticDemoEnv(tmp_path / "nowhere.zarr")
    path = tmp_path / "d.zarr"
    write_dataset(path)
    shutil.rmtree(path / "data" / "action")
    with pytest.raises(MissingKeyError, match=r"d\.zarr: missing key 'data/action'"):
        gym.make(SYNTHETIC_ENV_ID, dataset=path)
    empty = tmp_path / "empty.zarr"
    DemoWriter.create(empty, make_info()).close()
    # A dataset created but never appended to is valid and empty (the state a run killed
    # before its first commit leaves): the env says so.
    with pytest.raises(DatasetError, match=r"empty\.zarr: has no episodes"):
        SyntheticDemoEnv(empty)


def test_a_dataset_without_episodes_is_rejected(dataset):
    ds = load_dataset(dataset[0])
    data = {k: v[:0] for k, v in ds.data.items()}
    meta = {k: v[:0] for k, v in ds.meta.items()}
    empty = dataclasses.replace(ds, data=data, meta=meta, episode_ends=ds.episode_ends[:0])
    with pytest.raises(DatasetError, match=r"replay\.zarr: has no episodes"):
        SyntheticDemoEnv(empty)


def test_observations_outside_the_space_are_rejected(tmp_path):
    path = tmp_path / "d.zarr"
    rng = np.random.default_rng(0)
    good, bad = random_episode(rng, 3), random_episode(rng, 4)
    agent = bad.agent_pos.copy()
    agent[2, 7] = 1.5  # a gripper opening beyond fully open
    writer = DemoWriter.create(path, make_info())
    writer.append(good)
    writer.append(Episode(**{**bad.__dict__, "agent_pos": agent}))
    with pytest.raises(
        MalformedDatasetError, match=r"'data/agent_pos' leaves the observation space .*episode 1, step 2"
    ):
        SyntheticDemoEnv(path)


def test_render_draws_the_current_cloud(tmp_path):
    for variant in ({}, {"cols": 6}, {"labels": False}):
        path = tmp_path / f"d{len(variant)}{variant.get('cols', 3)}.zarr"
        write_dataset(path, **variant)
        env = SyntheticDemoEnv(path, render_mode="rgb_array")
        assert env.render().max() == 0  # nothing to draw before a reset
        env.reset(options={OPT_EPISODE: 0})
        first = env.render()
        assert first.shape == (240, 240, 3) and first.dtype == np.uint8
        # 32 points, each a 2x2 splat (some may overlap).
        assert 16 < first.any(axis=2).sum() <= 4 * 32
        if variant.get("cols") == 6:  # the highest point is drawn on top, in its own colour
            cloud = load_dataset(path).data[keys.DATA_POINT_CLOUD][0]
            top = (cloud[np.argmax(cloud[:, 2]), 3:] * 255).astype(np.uint8)
            assert np.any(np.all(first == top, axis=2))
        env.step(np.zeros(8))
        assert not np.array_equal(env.render(), first)
    assert SyntheticDemoEnv(path).render() is None
    with pytest.raises(ValueError, match="render_mode must be one of"):
        SyntheticDemoEnv(path, render_mode="human")


# --- a real source demo of the task -----------------------------------------------------


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    from demogen_gym.experts.collect import collect

    out = tmp_path_factory.mktemp("synthetic_src") / "pick_cube.zarr"
    collect(TASK_ID, episodes=1, seed=0, out=out, progress=False)
    return out


@needs_task
def test_spaces_equal_the_task_envs_and_replay_is_exact(source, make_env):
    ds = load_dataset(source)
    task = make_env(ds.info.env_id, **ds.info.env_kwargs)
    env = gym.make(SYNTHETIC_ENV_ID, dataset=source)
    assert env.unwrapped.spaces_source == "task_env"
    assert env.observation_space == task.observation_space
    assert env.action_space == task.action_space
    assert set(env.observation_space.spaces) == {keys.POINT_CLOUD, keys.AGENT_POS, keys.POINT_LABELS}
    check_env_without_warnings(env.unwrapped, skip_render_check=True)
    check_env_without_warnings(env, skip_render_check=False)
    ep = ds.episode(0)
    observations, rewards, infos, _ = replay_expert(env, 0)
    assert len(rewards) == ep.length and all(r == 0.0 for r in rewards) and infos[-1][keys.IS_SUCCESS]
    for t, obs in enumerate(observations):
        for key, want in recorded_obs(ep, min(t, ep.length - 1)).items():
            assert_same_array(obs[key], want)
    env.close()


@needs_task
def test_generated_dataset_replays_with_the_task_spaces_minus_labels(source, tmp_path, make_env):
    """Generated datasets copy the source's kwargs (point_labels=True) but record no per-step labels."""
    from demogen_gym.cli.generate import GenerateArgs, run_generation

    out = tmp_path / "generated.zarr"
    run_generation(GenerateArgs(str(source), n=2, seed=0), out, progress=False)
    ds = load_dataset(out)
    assert ds.info.env_kwargs.get("point_labels") and DATA_LABELS not in ds.data
    env = SyntheticDemoEnv(ds)
    task = make_env(ds.info.env_id, **ds.info.env_kwargs)
    assert set(env.observation_space.spaces) == {keys.POINT_CLOUD, keys.AGENT_POS}
    for key in (keys.POINT_CLOUD, keys.AGENT_POS):
        assert env.observation_space[key] == task.observation_space[key]
    assert env.action_space == task.action_space
    for i in range(ds.num_episodes):
        ep = ds.episode(i)
        observations, rewards, infos, _ = replay_expert(env, i)
        assert len(rewards) == ep.length and all(r == 0.0 for r in rewards) and infos[-1][keys.IS_SUCCESS]
        for t, obs in enumerate(observations):
            assert set(obs) == {keys.POINT_CLOUD, keys.AGENT_POS}
            for key, want in recorded_obs(ep, min(t, ep.length - 1), labels=False).items():
                assert_same_array(obs[key], want)


@needs_task
def test_data_that_does_not_fit_the_task_is_rejected(tmp_path):
    path = tmp_path / "d.zarr"
    write_dataset(path, lengths=(2,), n=64, info=make_info(TASK_ID, {}))
    with pytest.raises(MalformedDatasetError, match=rf"'data/point_cloud' has rows of shape \(64, 3\) but {TASK_ID}"):
        SyntheticDemoEnv(path)
    write_dataset(path, lengths=(2,), info=make_info(TASK_ID, {"zoom": 2}))
    with pytest.raises(
        DatasetError, match=r"d\.zarr: cannot build 'DemoGen/PickCube-v0' with root attribute 'env_kwargs'"
    ):
        SyntheticDemoEnv(path)
