"""Gymnasium interop (issue 36, item 5): spec JSON round trip, pickle, deepcopy, spawn-based vector envs.

For every registered ``DemoGen/*`` id, ``gym.make(EnvSpec.from_json(env.spec.to_json()))``
and ``pickle.loads(pickle.dumps(env))`` give an env whose observations after
``reset(seed=s)`` equal the original's bit for bit; ``copy.deepcopy`` does too (one id per
backend, and after the original has stepped). A pickled or copied env is a fresh env made
the same way (:mod:`demogen_gym.envs.rebuild`), which is what lets a spawn-based
:class:`gymnasium.vector.AsyncVectorEnv` ship one to its workers.
"""

import copy
import functools
import gc
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode
from demogen_gym.envs.registry import ENVS, backend_missing
from demogen_gym.envs.synthetic_env import register_synthetic_env

SEED = 3
SIM_IDS = [e.env_id for e in ENVS.values() if e.backend is not None]
# One id per backend for the costlier checks.
BACKEND_IDS = list({e.backend: e.env_id for e in reversed(ENVS.values()) if e.backend is not None}.values())


def _needs_backend(env_id):
    missing = backend_missing(env_id)
    return pytest.param(
        env_id, marks=pytest.mark.skipif(missing is not None, reason=f"{missing} is not installed"), id=env_id
    )


def _assert_same_obs(got, want):
    assert got.keys() == want.keys()
    for k in want:
        assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape, k
        assert got[k].tobytes() == want[k].tobytes(), k


def _hold(obs):
    """An action that holds the arm where it is (gripper open): moves nothing, valid everywhere."""
    a = np.asarray(obs[keys.AGENT_POS], np.float32).copy()
    if a.shape == (8,):
        a[-1] = -1.0
    return a


@pytest.fixture
def made():
    """Closes every env put in it at teardown (EGL needs the renderers closed)."""
    envs = []
    yield envs
    for env in envs:
        env.close()


@pytest.mark.parametrize("env_id", [_needs_backend(i) for i in SIM_IDS])
def test_spec_json_round_trip_and_pickle(env_id, made):
    env = gym.make(env_id)
    spec_json = env.spec.to_json()
    rebuilt = gym.make(EnvSpec.from_json(spec_json))
    shipped = pickle.loads(pickle.dumps(env))
    made += [env, rebuilt, shipped]
    assert rebuilt.spec.to_json() == shipped.spec.to_json() == spec_json
    assert str(rebuilt) == str(shipped) == str(env)  # the same wrapper chain
    assert rebuilt.observation_space == shipped.observation_space == env.observation_space
    want = env.reset(seed=SEED)[0]
    _assert_same_obs(rebuilt.reset(seed=SEED)[0], want)
    _assert_same_obs(shipped.reset(seed=SEED)[0], want)


def test_the_round_trip_check_sees_the_seed(made):
    # Guards the tests above: another seed places the objects elsewhere, so equal
    # observations there come from the rebuilt env, not from a seed-blind scene.
    env = gym.make("DemoGen/PickCube-v0")
    made.append(env)
    a, b = env.reset(seed=SEED)[0], env.reset(seed=SEED + 1)[0]
    assert not np.array_equal(a[keys.POINT_CLOUD], b[keys.POINT_CLOUD])


def test_non_default_kwargs_survive_the_json_round_trip(made):
    kwargs = {
        "num_points": 64,
        "rgb": True,
        "point_labels": True,
        "crop": ((-0.5, 0.3, 0.01), (0.5, 0.9, 0.4)),
        "camera": {"width": 96, "height": 80, "fovy": 50.0},
        "ranges": "generation",
    }
    env = gym.make("DemoGen/PickCube-v0", **kwargs)
    rebuilt = gym.make(EnvSpec.from_json(env.spec.to_json()))
    made += [env, rebuilt]
    crop = rebuilt.spec.additional_wrappers[1]
    assert crop.name == "CropPointCloud" and crop.kwargs == {"low": [-0.5, 0.3, 0.01], "high": [0.5, 0.9, 0.4]}
    assert rebuilt.unwrapped.camera == env.unwrapped.camera and env.unwrapped.camera.width == 96
    assert rebuilt.observation_space[keys.POINT_CLOUD].shape == (64, 6)
    _assert_same_obs(rebuilt.reset(seed=SEED)[0], env.reset(seed=SEED)[0])


@pytest.mark.parametrize("env_id", [_needs_backend(i) for i in BACKEND_IDS])
def test_deepcopy_is_a_fresh_env_made_the_same_way(env_id, made):
    env = gym.make(env_id)
    made.append(env)
    obs = env.reset(seed=SEED)[0]
    env.step(_hold(obs))  # the copy is made mid-episode: it must not matter
    clone = copy.deepcopy(env)
    made.append(clone)
    assert clone.unwrapped is not env.unwrapped and clone.unwrapped.model is not env.unwrapped.model
    assert clone.spec.to_json() == env.spec.to_json()
    got, want = clone.reset(seed=SEED)[0], env.reset(seed=SEED)[0]
    _assert_same_obs(got, want)
    action = _hold(want)
    _assert_same_obs(clone.step(action)[0], env.step(action)[0])
    # Dropping the copy frees its own simulator and renderer, not the original's.
    made.remove(clone)
    clone.close()
    del clone
    gc.collect()
    assert env.step(action)[0][keys.POINT_CLOUD].shape == want[keys.POINT_CLOUD].shape


def _synthetic_dataset(path):
    rng = np.random.default_rng(0)
    info = DatasetInfo(
        env_id="DemoGen/NotInstalledTask-v0",  # never registered: the spaces come from the data
        env_kwargs={},
        object_names=("cube",),
        camera_intrinsics=np.eye(3),
        camera_extrinsics=np.eye(4),
        camera_resolution=(64, 48),
    )
    writer = DemoWriter.create(path, info)
    for t in (3, 5):
        quat = rng.normal(size=(t, 4))
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        agent_pos = np.concatenate([rng.uniform(-0.5, 0.5, (t, 3)), quat, rng.uniform(0, 1, (t, 1))], 1)
        writer.append(
            Episode(
                point_cloud=rng.uniform(-0.5, 1.0, (t, 16, 3)).astype(np.float32),
                agent_pos=agent_pos.astype(np.float32),
                action=agent_pos.astype(np.float32),
                initial_object_poses=np.array([[0.0, 0.6, 0.02, 1, 0, 0, 0]]),
                first_frame_labels=np.zeros(16, np.int32),
            )
        )
    return str(path)


def _round_trips(env):
    """The env rebuilt from its spec's JSON, unpickled and deep-copied."""
    return [gym.make(EnvSpec.from_json(env.spec.to_json())), pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]


def test_the_synthetic_env_round_trips(tmp_path, made):
    register_synthetic_env()
    env = gym.make(keys.SYNTHETIC_ENV_ID, dataset=_synthetic_dataset(tmp_path / "replay.zarr"))
    others = _round_trips(env)
    made += [env, *others]
    want = env.reset(seed=SEED)[0]
    for other in others:
        _assert_same_obs(other.reset(seed=SEED)[0], want)


@pytest.mark.skipif(backend_missing("DemoGen/PickCube-v0") is not None, reason="MetaWorld is not installed")
def test_the_real_robot_env_with_a_driver_string_round_trips(tmp_path, made):
    from demogen_gym.envs.real_robot import register_real_robot_env
    from demogen_gym.envs.replay_driver import load_recording
    from demogen_gym.experts.sim_recording import record_sim_episode

    register_real_robot_env()
    recording = load_recording(record_sim_episode("DemoGen/PickCube-v0", 0, tmp_path / "rec.npz"))
    env = gym.make(
        keys.REAL_ROBOT_ENV_ID,
        driver="demogen_gym.envs.replay_driver:ReplayDriver",  # a string keeps the spec JSON-serialisable
        driver_kwargs={"recording": str(recording.path)},
        **recording.env_kwargs(),
        labels=False,
    )
    others = _round_trips(env)
    made += [env, *others]
    want = env.reset(seed=0)[0]
    for other in others:
        _assert_same_obs(other.reset(seed=0)[0], want)


@pytest.mark.skipif(backend_missing("DemoGen/PickCube-v0") is not None, reason="MetaWorld is not installed")
def test_spawn_async_vector_env_ships_pickled_envs(made):
    env_id, seeds = "DemoGen/PickCube-v0", [SEED, SEED + 4]
    env = gym.make(env_id)
    made.append(env)
    want = [env.reset(seed=s)[0] for s in seeds]
    # Each worker (a fresh interpreter: spawn, not fork) unpickles the env itself.
    ship = functools.partial(pickle.loads, pickle.dumps(env))
    vec = gym.vector.AsyncVectorEnv([ship, ship], context="spawn")
    try:
        vec.reset_async(seed=seeds)
        obs, _ = vec.reset_wait(timeout=180)
    finally:
        vec.close(terminate=True)
    for i, single in enumerate(want):
        _assert_same_obs({k: v[i] for k, v in obs.items()}, single)
