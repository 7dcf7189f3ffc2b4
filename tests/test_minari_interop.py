"""Minari interop (issue 36, item 4), with minari 0.5.4 and gymnasium 1.4.0.

* ``scripts/export.py --format minari``: each episode's ``seed`` (or, where no seed gives
  its start, its reset ``options``) reproduces its start in ``recover_environment()``, whose
  spaces equal the dataset's; the object poses are in the step infos; author, code permalink
  and requirements are set; ids that would leave ``MINARI_DATASETS_PATH`` are refused.
* Minari's own ``DataCollector`` around a DemoGen env: ``create_dataset``, ``load_dataset``
  and ``recover_environment`` round trip, through jax 0.10.2's own ``jax.tree_util`` (which
  ``EpisodeBuffer.add_step_data`` imports; jax[cpu] is Minari's ``create`` extra and is in
  this package's ``export`` extra). Our export builds its ``EpisodeBuffer`` objects whole and
  never imports jax (tested).
"""

import subprocess
import sys
import warnings

import gymnasium as gym
import minari
import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.envs.registry import backend_missing
from demogen_gym.exceptions import DatasetError
from demogen_gym.interop.export import (
    MINARI_DEFAULT_AUTHOR,
    MINARI_INITIAL_OBJECT_POSES,
    MINARI_TARGET_OBJECT_POSES,
    export,
    main,
)

ENV_ID = "DemoGen/PickCube-v0"
KWARGS = {"num_points": 32, "point_labels": True}
STEPS = 3
pytestmark = pytest.mark.skipif(backend_missing(ENV_ID) is not None, reason="metaworld is not installed")


def _hold(obs):
    a = np.asarray(obs[keys.AGENT_POS], np.float32).copy()
    a[-1] = -1.0
    return a


def _record(env, seed, stored_seed, generated=False):
    """An episode recorded from ``env.reset(seed=seed)`` and ``STEPS`` holding steps, stored with ``stored_seed``."""
    obs, info = env.reset(seed=seed)
    initial = np.stack([info[keys.OBJECT_POSES][n] for n in env.unwrapped.object_names])
    clouds, agent, labels, actions = [], [], [], []
    for _ in range(STEPS):
        clouds.append(obs[keys.POINT_CLOUD])
        agent.append(obs[keys.AGENT_POS])
        labels.append(obs[keys.POINT_LABELS])
        actions.append(_hold(obs))
        obs, *_ = env.step(actions[-1])
    extras = {"target_object_poses": initial, "source_index": np.int64(0)} if generated else {}
    return Episode(
        point_cloud=np.stack(clouds),
        agent_pos=np.stack(agent),
        action=np.stack(actions),
        initial_object_poses=initial,
        first_frame_labels=labels[0],
        seed=stored_seed,
        point_labels=np.stack(labels),
        extras=extras,
    )


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """Collected: seeds 5, 6, and a stored seed (7) that is not its reset's (8); generated: two demos at targets."""
    env = gym.make(ENV_ID, **KWARGS)
    try:
        kinds = {
            "collected": [_record(env, 5, 5), _record(env, 6, 6), _record(env, 8, 7)],
            # seeds 0, 1: the generation index, not reset seeds
            "generated": [_record(env, 9, 0, generated=True), _record(env, 10, 1, generated=True)],
        }
        info = DatasetInfo(
            env_id=ENV_ID,
            env_kwargs=dict(KWARGS),
            object_names=env.unwrapped.object_names,
            camera_intrinsics=env.unwrapped.camera_intrinsics,
            camera_extrinsics=env.unwrapped.camera_extrinsics,
            camera_resolution=(env.unwrapped.camera.width, env.unwrapped.camera.height),
        )
    finally:
        env.close()
    out = {}
    for kind, episodes in kinds.items():
        path = tmp_path_factory.mktemp("minari_src") / f"{kind}.zarr"
        with DemoWriter.create(path, info) as writer:
            writer.append_many(episodes)
        out[kind] = load_dataset(path)
    return out


@pytest.fixture
def source(sources):
    return sources["collected"]


@pytest.fixture
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _metadata(loaded, i):
    return next(iter(loaded.storage.get_episode_metadata([i])))


@pytest.mark.parametrize(("kind", "seeds"), [("collected", [5, 6, None]), ("generated", [None, None])])
def test_export_reproduces_each_start_in_the_recovered_env(sources, minari_root, kind, seeds):
    source = sources[kind]
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # every start is reproduced: nothing to warn about
        export(source.path, "minari", f"demogen/pick_cube/{kind}-v0")
    loaded = minari.load_dataset(f"demogen/pick_cube/{kind}-v0")
    env = loaded.recover_environment()
    try:
        assert env.observation_space == loaded.observation_space
        assert env.action_space == loaded.action_space
        assert set(loaded.observation_space.spaces) == {keys.POINT_CLOUD, keys.AGENT_POS, keys.POINT_LABELS}
        metas = [_metadata(loaded, i) for i in range(len(seeds))]
        assert [m.get("seed") for m in metas] == seeds
        for m in metas:  # options exactly where there is no seed
            assert (m.get("options") is None) == (m.get("seed") is not None)
            if m.get("seed") is None:
                assert not m["options"][keys.OPT_CHECK_RANGE]  # hdf5 gives back a numpy bool
                assert set(m["options"][keys.OPT_OBJECT_POSES]) == set(source.info.object_names)
        for m, ep in zip(metas, loaded.iterate_episodes(), strict=True):
            src = source.episode(int(m["id"]))
            obs, info = env.reset(seed=m.get("seed"), options=m.get("options"))
            poses = np.stack([info[keys.OBJECT_POSES][n] for n in source.info.object_names])
            np.testing.assert_allclose(poses, src.initial_object_poses, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(obs[keys.AGENT_POS], ep.observations[keys.AGENT_POS][0])
            if m.get("seed") is not None:  # the whole first observation, cloud and labels included
                for k in obs:
                    np.testing.assert_array_equal(obs[k], ep.observations[k][0], err_msg=k)
            np.testing.assert_array_equal(ep.actions, src.action)
            np.testing.assert_array_equal(ep.observations[keys.POINT_LABELS][:-1], src.point_labels)
            # The object poses in the step infos: at reset on every row (and the targets of a generated demo).
            for k, name in enumerate(source.info.object_names):
                rows = ep.infos[MINARI_INITIAL_OBJECT_POSES][name]
                assert rows.shape == (STEPS + 1, 7)
                np.testing.assert_array_equal(rows, np.repeat(src.initial_object_poses[k][None], STEPS + 1, 0))
            assert (MINARI_TARGET_OBJECT_POSES in ep.infos) == ("target_object_poses" in src.extras)
            assert list(ep.infos[keys.IS_SUCCESS]) == [False] * STEPS + [True]
    finally:
        env.close()


def test_export_fills_the_metadata(source, minari_root):
    export(source.path, "minari", "demogen/pick_cube/meta-v0", author="A. Person", author_email="a@b.c")
    loaded = minari.load_dataset("demogen/pick_cube/meta-v0")
    meta = loaded.storage.metadata
    assert meta["author"] == {"A. Person"} and meta["author_email"] == {"a@b.c"}
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    if commit:  # running from a checkout
        assert commit in meta["code_permalink"]
    names = {r.split("==")[0] for r in meta["requirements"]}
    assert {"demogen-gym", "gymnasium", "numpy", "metaworld", "mujoco"} <= names
    assert f"gymnasium=={gym.__version__}" in meta["requirements"]
    assert "options" in meta["description"]
    export(source.path, "minari", "demogen/pick_cube/meta-v1")
    assert minari.load_dataset("demogen/pick_cube/meta-v1").storage.metadata["author"] == {MINARI_DEFAULT_AUTHOR}


@pytest.mark.parametrize(
    "dataset_id", ["../../escape/x-v0", "demogen/../../escape/x-v0", "/tmp/escape/x-v0", "a//b-v0", "no_version"]
)
def test_ids_that_leave_the_datasets_root_are_refused(source, minari_root, tmp_path, dataset_id, capsys):
    with pytest.raises(DatasetError) as err:
        export(source.path, "minari", dataset_id)
    assert "\n" not in str(err.value) and repr(dataset_id) in str(err.value)
    assert main(["--dataset", str(source.path), "--format", "minari", "--out", dataset_id]) == 1
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not (tmp_path / "escape").exists() and not list(minari_root.rglob("x-v0"))


def test_export_does_not_import_jax(source, minari_root):
    # jax is only for Minari's DataCollector: the export writes whole EpisodeBuffers (a fresh
    # process, since this one may already hold jax from the DataCollector test).
    code = (
        "import sys; from demogen_gym.interop.export import main; "
        f"assert main(['--dataset', {str(source.path)!r}, '--format', 'minari', '--out', 'demogen/nojax-v0']) == 0; "
        "assert 'jax' not in sys.modules, 'the Minari export imported jax'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    assert minari.load_dataset("demogen/nojax-v0").total_episodes == source.num_episodes


class _Infos(minari.StepDataCallback):
    """Records the object poses and success of each step (the env's reset info has no ``ee_target``)."""

    def __call__(self, env, **kwargs):
        data = super().__call__(env, **kwargs)
        data["info"] = {k: data["info"][k] for k in (keys.OBJECT_POSES, keys.IS_SUCCESS)}
        return data


def test_data_collector_round_trip(minari_root):
    env = minari.DataCollector(gym.make(ENV_ID, **KWARGS), record_infos=True, step_data_callback=_Infos)
    try:
        obs, _ = env.reset(seed=4)
        first = obs
        for _ in range(STEPS):
            obs, *_ = env.step(_hold(obs))
        env.create_dataset(
            "demogen/pick_cube/collector-v0",
            algorithm_name="hold",
            author="demogen-gym tests",
            author_email="tests@example.org",
            code_permalink="tests/test_minari_interop.py",
            description="DataCollector round trip",
        )
    finally:
        env.close()
    assert "jax.tree_util" in sys.modules  # add_step_data went through jax's own tree_map
    loaded = minari.load_dataset("demogen/pick_cube/collector-v0")
    assert loaded.total_episodes == 1 and loaded.total_steps == STEPS
    assert _metadata(loaded, 0)["seed"] == 4
    ep = next(loaded.iterate_episodes())
    assert ep.infos[keys.OBJECT_POSES]["cube"].shape == (STEPS + 1, 7)
    recovered = loaded.recover_environment()
    try:
        assert recovered.spec.kwargs == {"task": ENV_ID, **KWARGS}
        assert recovered.observation_space == loaded.observation_space
        assert recovered.action_space == loaded.action_space
        again, _ = recovered.reset(seed=4)
        for k in first:
            np.testing.assert_array_equal(again[k], ep.observations[k][0], err_msg=k)
            np.testing.assert_array_equal(again[k], first[k], err_msg=k)
    finally:
        recovered.close()
