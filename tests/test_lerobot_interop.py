"""LeRobot v3 export and import: what LeRobot's loader, editing tools and normalisers read.

Run by lerobot 0.4.4 itself (:func:`test_lerobot_dataset_reads_every_frame`):
``LeRobotDataset(root=...)`` reads every frame of both point-cloud layouts as the source's,
``dataset_tools.delete_episodes`` edits the default export (``observation.environment_state``,
the export as a user gets it, with no option) and the importer reads its output back as a
generation source, and ``delete_episodes``' stop on the 2-D option (``observation.point_cloud``)
is asserted, so that the option's documented limitation stays true. lerobot 0.4.4 pins
torch<2.11, so it cannot be installed into this venv (torch 2.13.0+cpu); scripts/setup.sh
installs it ``--no-deps`` with datasets 5.2.0, pandas, accelerate, av and torchvision 0.28.0
into ``VENV/interop-site`` (requirements/interop-tools.txt) and it runs in a subprocess
(tests/interop_tools.py); without that folder the test skips.

The other checks are LeRobot's own, reproduced from its source (huggingface/lerobot v0.4.4 to
v0.6.1, file and function named at each): the stats, the normalisation modes, the policy
feature types, the task table. By hand, in a throwaway venv (lerobot 0.4.4 forced beside torch
2.13.0+cpu with ``--no-deps``, datasets 4.8.5), all five ``NormalizationMode``s gave finite
values and ``compute_episode_stats`` / ``aggregate_stats`` matched the export's stats to 2.4e-8.
"""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, MissingKeyError
from demogen_gym.generation.dataset_io import sources_from_dataset
from demogen_gym.interop.export import (
    LEROBOT_DEFAULT_POINT_CLOUD_FEATURE,
    LEROBOT_DEMOGEN_META,
    LEROBOT_DONE,
    LEROBOT_ENV_STATE,
    LEROBOT_FIRST_FRAME_LABELS,
    LEROBOT_INITIAL_OBJECT_POSES,
    LEROBOT_POINT_CLOUD,
    LEROBOT_REWARD,
    LEROBOT_STATE,
    LEROBOT_SUCCESS,
    LEROBOT_TARGET_OBJECT_POSES,
    control_frequency,
    export_lerobot,
    lerobot_aggregate_stats,
    lerobot_feature_stats,
    lerobot_flat_cloud_names,
    lerobot_flat_cloud_shape,
    task_from_env_id,
)
from demogen_gym.interop.lerobot_import import import_lerobot, main, read_lerobot_frames
from tests.interop_tools import needs_tools, run_tool

LENGTHS = (5, 7, 4)
N_POINTS = 16
QUANTILES = ("q01", "q10", "q50", "q90", "q99")
# DatasetInfo (lerobot/datasets/utils.py, v0.6.1): its fields; from_dict drops any other key.
LEROBOT_INFO_FIELDS = {
    "codebase_version", "fps", "features", "total_episodes", "total_frames", "total_tasks", "chunks_size",
    "data_files_size_in_mb", "video_files_size_in_mb", "data_path", "video_path", "robot_type", "splits", "tools",
}  # fmt: skip
# lerobot/datasets/utils.py load_episodes / LeRobotDatasetMetadata: the episode columns the reader uses.
LEROBOT_EPISODE_COLUMNS = {
    "episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
    "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index",
}  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("lerobot") / "src.zarr"
    rng = np.random.default_rng(0)
    info = DatasetInfo(
        env_id="DemoGen/PickCube-v0",
        env_kwargs={"rgb": True},
        object_names=("cube", "plate"),
        camera_intrinsics=np.eye(3) * 2,
        camera_extrinsics=np.eye(4),
        camera_resolution=(128, 96),
    )
    writer = DemoWriter.create(path, info, attrs={keys.ATTR_MANUAL_SEGMENTS: [[1, 3], [3, 4]]})
    for i, t in enumerate(LENGTHS):
        writer.append(
            Episode(
                point_cloud=rng.normal(size=(t, N_POINTS, 6)).astype(np.float32),
                agent_pos=rng.normal(size=(t, 8)).astype(np.float32),
                action=rng.normal(size=(t, 8)).astype(np.float32),
                initial_object_poses=rng.normal(size=(2, 7)),
                first_frame_labels=rng.integers(0, 3, N_POINTS).astype(np.int32),
                seed=10 + i,
                point_labels=rng.integers(0, 3, (t, N_POINTS)).astype(np.int32),
                extras={"target_object_poses": rng.normal(size=(2, 7))},
            )
        )
    return load_dataset(path)


@pytest.fixture(scope="module")
def exported(dataset, tmp_path_factory):
    """The export by point cloud feature: the default (no option given) and the 2-D option."""
    root = tmp_path_factory.mktemp("lerobot_out")
    return {
        LEROBOT_ENV_STATE: export_lerobot(dataset, root / "default", fps=80),
        LEROBOT_POINT_CLOUD: export_lerobot(
            dataset, root / "points", fps=80, task="Pick up the cube.", point_cloud_feature=LEROBOT_POINT_CLOUD
        ),
    }


def load_tasks(root):
    """LeRobot's ``load_tasks`` (io_utils): ``pd.read_parquet`` — the pandas index is the stored one."""
    table = pq.read_table(root / "meta" / "tasks.parquet")
    pandas_meta = json.loads(table.schema.metadata[b"pandas"])
    (index,) = pandas_meta["index_columns"]
    assert index == "task"  # load_tasks names the index "task"; a RangeIndex would make the task an int
    return dict(zip(table["task"].to_pylist(), table["task_index"].to_pylist(), strict=True))


def test_task_text_per_frame_and_after_editing(exported):
    for feature, task in ((LEROBOT_ENV_STATE, "Pick cube."), (LEROBOT_POINT_CLOUD, "Pick up the cube.")):
        root = exported[feature]
        tasks = load_tasks(root)
        assert tasks == {task: 0}
        by_index = {v: k for k, v in tasks.items()}
        # LeRobotDataset.__getitem__: item["task"] = meta.tasks.iloc[task_index].name
        frames = pq.read_table(root / "data" / "chunk-000" / "file-000.parquet")
        assert {by_index[i] for i in frames["task_index"].to_pylist()} == {task}
        # meta.get_task_index(task) (a None here was the bug); delete_episodes' task remapping
        # (dataset_tools._copy_and_reindex_data) maps every old index to a new one by its text.
        assert tasks.get(task) == 0
        episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
        assert LEROBOT_EPISODE_COLUMNS <= set(episodes.column_names)
        assert episodes["tasks"].to_pylist() == [[task]] * len(LENGTHS)


def test_task_from_env_id():
    assert task_from_env_id("DemoGen/PickCube-v0") == "Pick cube."
    assert task_from_env_id("DemoGen/RobosuiteNutAssembly-v0") == "Robosuite nut assembly."


def test_info_is_lerobot_dataset_info(exported, dataset):
    for feature in (LEROBOT_ENV_STATE, LEROBOT_POINT_CLOUD):
        info = json.loads((exported[feature] / "meta" / "info.json").read_text())
        assert set(info) <= LEROBOT_INFO_FIELDS  # nothing LeRobot drops with a warning
        assert info["codebase_version"] == "v3.0" and info["fps"] == 80 and isinstance(info["fps"], int)
        assert info["total_tasks"] == 1 and info["total_frames"] == sum(LENGTHS)
    flat = json.loads((exported[LEROBOT_ENV_STATE] / "meta" / "info.json").read_text())["features"]
    assert LEROBOT_POINT_CLOUD not in flat
    assert all(len(f["shape"]) == 1 for f in flat.values())  # LeRobot's delete_episodes needs 1-D features
    assert flat[LEROBOT_ENV_STATE]["shape"] == [N_POINTS * 6]
    assert flat[LEROBOT_INITIAL_OBJECT_POSES]["names"][:8] == [
        "cube.x", "cube.y", "cube.z", "cube.qw", "cube.qx", "cube.qy", "cube.qz", "plate.x",
    ]  # fmt: skip
    points = json.loads((exported[LEROBOT_POINT_CLOUD] / "meta" / "info.json").read_text())["features"]
    assert LEROBOT_ENV_STATE not in points
    assert points[LEROBOT_POINT_CLOUD] == {
        "dtype": "float32", "shape": [N_POINTS, 6], "names": ["points", ["x", "y", "z", "r", "g", "b"]],
    }  # fmt: skip
    assert all(len(f["shape"]) == 1 for k, f in points.items() if k != LEROBOT_POINT_CLOUD)


def test_the_default_is_the_flat_cloud_whose_names_give_its_shape(exported, dataset):
    """The default export (no option) writes ``(N * C,)`` point-major, and its names alone give ``(N, C)``."""
    assert LEROBOT_DEFAULT_POINT_CLOUD_FEATURE == LEROBOT_ENV_STATE
    root = exported[LEROBOT_ENV_STATE]  # exported with no point_cloud_feature
    feature = json.loads((root / "meta" / "info.json").read_text())["features"][LEROBOT_ENV_STATE]
    assert feature["dtype"] == "float32" and feature["shape"] == [N_POINTS * 6]
    names = feature["names"]
    assert names[:7] == ["point_0.x", "point_0.y", "point_0.z", "point_0.r", "point_0.g", "point_0.b", "point_1.x"]
    assert names[-1] == f"point_{N_POINTS - 1}.b" and names == lerobot_flat_cloud_names(N_POINTS, 6)
    # What a policy does: C is the number of point_0 names, N the rest; a C-order reshape.
    c = sum(name.startswith("point_0.") for name in names)
    assert (feature["shape"][0] // c, c) == lerobot_flat_cloud_shape(names) == (N_POINTS, 6)
    _, cols = read_lerobot_frames(root)
    np.testing.assert_array_equal(cols[LEROBOT_ENV_STATE].reshape(-1, N_POINTS, c), dataset.data[keys.DATA_POINT_CLOUD])
    side = json.loads((root / "meta" / LEROBOT_DEMOGEN_META).read_text())
    assert side["point_cloud_feature"] == LEROBOT_ENV_STATE and side["point_cloud_shape"] == [N_POINTS, 6]
    assert lerobot_flat_cloud_shape(lerobot_flat_cloud_names(5, 3)) == (5, 3)
    # Names in another order or form give no shape rather than a wrong one.
    channel_major = [f"point_{i}.{ch}" for ch in "xyz" for i in range(5)]
    for names in (channel_major, lerobot_flat_cloud_names(5, 3)[:-1], ["a", "b", "c"], None, [], [["points"]]):
        assert lerobot_flat_cloud_shape(names) is None, names
    with pytest.raises(ValueError, match="3 or 6 channels"):
        lerobot_flat_cloud_names(5, 4)


def policy_feature_types(features):
    """LeRobot's ``dataset_to_policy_features`` (utils/feature_utils.py): the type of each input."""
    types = {}
    for key, ft in features.items():
        if ft["dtype"] in ("image", "video"):
            types[key] = "VISUAL"
        elif key == "observation.environment_state":
            types[key] = "ENV"
        elif key.startswith("observation"):
            types[key] = "STATE"
        elif key.startswith("action"):
            types[key] = "ACTION"
    return types


def test_policy_features(exported):
    flat = json.loads((exported[LEROBOT_ENV_STATE] / "meta" / "info.json").read_text())["features"]
    # ACT / Diffusion's validate_features: "at least one image or the environment state".
    assert policy_feature_types(flat) == {LEROBOT_STATE: "STATE", "action": "ACTION", LEROBOT_ENV_STATE: "ENV"}


def normalise(x, stats, mode, eps=1e-8):
    """LeRobot's ``_NormalizationMixin._apply_transform`` (processor/normalize_processor.py), forward."""
    if mode == "IDENTITY":
        return x
    if mode == "MEAN_STD":
        return (x - stats["mean"]) / (stats["std"] + eps)
    lo, hi = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"), "QUANTILE10": ("q10", "q90")}[mode]
    if lo not in stats or hi not in stats:
        raise ValueError(f"{mode} normalization mode requires {lo} and {hi} stats")
    denom = stats[hi] - stats[lo]
    denom = np.where(denom == 0, eps, denom)
    return 2 * (x - stats[lo]) / denom - 1


@pytest.mark.parametrize("mode", ["MIN_MAX", "MEAN_STD", "IDENTITY", "QUANTILES", "QUANTILE10"])
def test_every_normalisation_mode(exported, mode):
    root = exported[LEROBOT_ENV_STATE]
    stats = {
        k: {s: np.asarray(v) for s, v in d.items()}
        for k, d in json.loads((root / "meta/stats.json").read_text()).items()
    }
    _, cols = read_lerobot_frames(root)
    for key in (LEROBOT_STATE, "action", LEROBOT_ENV_STATE):
        out = normalise(cols[key].astype(np.float64), stats[key], mode)
        assert np.isfinite(out).all() and out.shape == cols[key].shape
        if mode in ("MIN_MAX",):
            assert out.min() >= -1 - 1e-6 and out.max() <= 1 + 1e-6


@pytest.mark.parametrize("feature", [LEROBOT_ENV_STATE, LEROBOT_POINT_CLOUD])
def test_stats_cover_every_feature(exported, feature):
    root = exported[feature]
    stats = json.loads((root / "meta" / "stats.json").read_text())
    info = json.loads((root / "meta" / "info.json").read_text())
    assert set(stats) == set(info["features"])
    for key, s in stats.items():
        assert set(s) == {"min", "max", "mean", "std", "count", *QUANTILES}, key
        assert s["count"] == [sum(LENGTHS)]  # aggregate_stats' _assert_type_and_shape: count is (1,)
        assert all(np.ndim(v) == 1 for v in s.values()), key


def test_stats_are_lerobots(exported, dataset):
    cloud = dataset.data[keys.DATA_POINT_CLOUD]
    # The default's flat cloud: per entry (point i, channel j) over the frames.
    flat = json.loads((exported[LEROBOT_ENV_STATE] / "meta" / "stats.json").read_text())[LEROBOT_ENV_STATE]
    assert len(flat["mean"]) == N_POINTS * 6
    np.testing.assert_allclose(flat["mean"], cloud.reshape(len(cloud), -1).mean(0), rtol=1e-5, atol=1e-6)
    root = exported[LEROBOT_POINT_CLOUD]
    stats = json.loads((root / "meta" / "stats.json").read_text())
    # The 2-D option's: per channel over every point of every frame, as RunningQuantileStats reshapes (-1, C).
    assert len(stats[LEROBOT_POINT_CLOUD]["q50"]) == 6
    episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    first = cloud[: LENGTHS[0]].reshape(-1, 6)
    q = np.asarray(episodes[0][f"stats/{LEROBOT_POINT_CLOUD}/q99"])
    width = (first.max(0) - first.min(0)) / 5000  # one histogram bin
    # In the bin of the ceil(0.99 n)-th smallest value (a histogram quantile, not np.quantile's).
    kth = np.sort(first, axis=0)[int(np.ceil(0.99 * len(first))) - 1]
    assert np.all(np.abs(q - kth) <= width + 1e-6)
    np.testing.assert_allclose(episodes[0][f"stats/{LEROBOT_POINT_CLOUD}/mean"], first.mean(0), rtol=1e-5)
    # stats.json: the writer's fold of the episodes' stats.
    folded = lerobot_feature_stats(np.asarray(dataset.data[keys.DATA_ACTION][: LENGTHS[0]]))
    for s, e in ((5, 12), (12, 16)):
        folded = lerobot_aggregate_stats(folded, lerobot_feature_stats(np.asarray(dataset.data[keys.DATA_ACTION][s:e])))
    for stat, value in folded.items():
        np.testing.assert_allclose(stats["action"][stat], value, rtol=1e-6, err_msg=stat)


def test_fewer_than_two_frames_take_the_mean():
    stats = lerobot_feature_stats(np.array([[1.0, 2.0]], np.float32))  # _compute_basic_stats
    assert stats["q01"].tolist() == stats["mean"].tolist() == [1.0, 2.0] and stats["count"].tolist() == [1]


def test_next_columns_and_object_poses(exported, dataset):
    _, cols = read_lerobot_frames(exported[LEROBOT_ENV_STATE])
    ends = np.cumsum(LENGTHS) - 1
    for key in (LEROBOT_REWARD, LEROBOT_DONE, LEROBOT_SUCCESS):
        assert np.flatnonzero(cols[key]).tolist() == ends.tolist(), key
    assert cols[LEROBOT_DONE].dtype == np.bool_
    poses = cols[LEROBOT_INITIAL_OBJECT_POSES].reshape(-1, 2, 7)
    np.testing.assert_array_equal(poses[[0, 5, 12]], dataset.meta[keys.META_INITIAL_OBJECT_POSES])
    np.testing.assert_array_equal(
        cols[LEROBOT_TARGET_OBJECT_POSES].reshape(-1, 2, 7)[[0, 5, 12]], dataset.meta[keys.META_TARGET_OBJECT_POSES]
    )
    np.testing.assert_array_equal(
        cols[LEROBOT_FIRST_FRAME_LABELS][[0, 5, 12]], dataset.meta[keys.META_FIRST_FRAME_LABELS]
    )
    np.testing.assert_array_equal(cols[LEROBOT_ENV_STATE].reshape(-1, N_POINTS, 6), dataset.data[keys.DATA_POINT_CLOUD])
    _, cols = read_lerobot_frames(exported[LEROBOT_POINT_CLOUD])
    np.testing.assert_array_equal(cols[LEROBOT_POINT_CLOUD], dataset.data[keys.DATA_POINT_CLOUD])


def test_fps_is_the_envs_control_frequency(dataset, tmp_path):
    import gymnasium as gym

    env = gym.make("DemoGen/PickCube-v0")
    try:
        mw = env.unwrapped._mw  # MetaWorld: a control step is frame_skip physics steps
        hz = 1.0 / (mw.model.opt.timestep * mw.frame_skip)
    finally:
        env.close()
    assert control_frequency("DemoGen/PickCube-v0") == pytest.approx(hz) == 80
    out = export_lerobot(dataset, tmp_path / "default_fps")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 80 and info["features"][LEROBOT_ENV_STATE]["shape"] == [N_POINTS * 6]
    with pytest.raises(DatasetError, match="give the frame rate"):
        control_frequency("DemoGen/NoSuchEnv-v0")


@pytest.mark.parametrize("feature", [LEROBOT_POINT_CLOUD, LEROBOT_ENV_STATE])
def test_import_round_trip_is_a_generation_source(exported, dataset, tmp_path, feature):
    out = import_lerobot(exported[feature], tmp_path / "back.zarr")
    back = load_dataset(out)
    for key in (keys.DATA_POINT_CLOUD, keys.DATA_AGENT_POS, keys.DATA_ACTION, "data/point_labels"):
        np.testing.assert_array_equal(back.data[key], dataset.data[key], err_msg=key)
    for key in dataset.meta:
        np.testing.assert_array_equal(back.meta[key], dataset.meta[key], err_msg=key)
    assert back.info.object_names == dataset.info.object_names and back.info.env_kwargs == {"rgb": True}
    np.testing.assert_array_equal(back.info.camera_intrinsics, dataset.info.camera_intrinsics)
    assert back.attrs[keys.ATTR_MANUAL_SEGMENTS] == [[1, 3], [3, 4]]
    assert len(sources_from_dataset(back)) == len(LENGTHS)


def test_import_without_the_side_file(exported, tmp_path):
    """After LeRobot's editing tools (which do not copy meta/demogen.json): names from the features."""
    import shutil

    root = tmp_path / "edited"
    shutil.copytree(exported[LEROBOT_ENV_STATE], root)
    (root / "meta" / LEROBOT_DEMOGEN_META).unlink()
    back = load_dataset(import_lerobot(root, tmp_path / "edited.zarr"))
    assert back.info.env_id == "DemoGen/PickCube-v0" and back.info.object_names == ("cube", "plate")
    assert back.data[keys.DATA_POINT_CLOUD].shape == (sum(LENGTHS), N_POINTS, 6)
    assert (back.meta[keys.META_EPISODE_SEEDS] == -1).all()
    # Names that do not say the shape, with no side file to fall back on: refused, not guessed.
    info = json.loads((root / "meta" / "info.json").read_text())
    info["features"][LEROBOT_ENV_STATE]["names"] = [f"v{k}" for k in range(N_POINTS * 6)]
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(MalformedDatasetError, match="is not a point cloud of this package's export"):
        import_lerobot(root, tmp_path / "unnamed.zarr")


def test_import_reads_the_flat_shape_from_the_side_file_and_refuses_a_disagreement(exported, tmp_path):
    import shutil

    root = tmp_path / "renamed"
    shutil.copytree(exported[LEROBOT_ENV_STATE], root)
    info = json.loads((root / "meta" / "info.json").read_text())
    info["features"][LEROBOT_ENV_STATE]["names"] = None  # lost: meta/demogen.json's point_cloud_shape serves
    (root / "meta" / "info.json").write_text(json.dumps(info))
    back = load_dataset(import_lerobot(root, tmp_path / "side.zarr"))
    assert back.data[keys.DATA_POINT_CLOUD].shape == (sum(LENGTHS), N_POINTS, 6)
    side = json.loads((root / "meta" / LEROBOT_DEMOGEN_META).read_text())
    info["features"][LEROBOT_ENV_STATE]["names"] = lerobot_flat_cloud_names(N_POINTS * 2, 3)  # same width
    (root / "meta" / "info.json").write_text(json.dumps(info))
    assert side["point_cloud_shape"] == [N_POINTS, 6]
    with pytest.raises(MalformedDatasetError, match=r"names give a \(32, 3\) cloud"):
        import_lerobot(root, tmp_path / "disagree.zarr")


def test_import_refuses_what_the_generator_cannot_use(exported, tmp_path, capsys):
    import shutil

    root = tmp_path / "no_poses"
    shutil.copytree(exported[LEROBOT_ENV_STATE], root)
    info = json.loads((root / "meta" / "info.json").read_text())
    del info["features"][LEROBOT_INITIAL_OBJECT_POSES]
    (root / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(MissingKeyError, match="initial_object_poses"):
        import_lerobot(root, tmp_path / "x.zarr")
    assert main(["--lerobot", str(tmp_path / "none"), "--out", str(tmp_path / "y.zarr")]) == 1
    assert "not a LeRobot dataset" in capsys.readouterr().err


@needs_tools
@pytest.mark.parametrize(
    ("feature", "task"), [(LEROBOT_ENV_STATE, "Pick cube."), (LEROBOT_POINT_CLOUD, "Pick up the cube.")]
)
def test_lerobot_dataset_reads_every_frame(exported, dataset, tmp_path, feature, task):
    """lerobot 0.4.4's own ``LeRobotDataset`` and ``delete_episodes`` (tests/interop_tools.py).

    On the default export both pass, and what ``delete_episodes`` wrote (no ``meta/demogen.json``)
    imports back as a generation source; on the 2-D option ``delete_episodes`` stops, as documented.
    """
    run_tool("lerobot", exported[feature], tmp_path)
    report = json.loads((tmp_path / "lerobot.json").read_text())
    got = dict(np.load(tmp_path / "lerobot.npz"))
    n = sum(LENGTHS)
    assert report["lerobot"] == "0.4.4"
    assert (report["num_episodes"], report["num_frames"], report["fps"]) == (len(LENGTHS), n, 80)
    assert report["tasks"] == [task] and report["strings"]["task"] == [task] * n
    data, meta = dataset.data, dataset.meta
    np.testing.assert_array_equal(got[LEROBOT_STATE], data[keys.DATA_AGENT_POS])
    np.testing.assert_array_equal(got["action"], data[keys.DATA_ACTION])
    np.testing.assert_array_equal(got[feature].reshape(n, N_POINTS, 6), data[keys.DATA_POINT_CLOUD])
    np.testing.assert_array_equal(got["demogen.point_labels"], data["data/point_labels"])
    episode = np.repeat(np.arange(len(LENGTHS)), LENGTHS)
    np.testing.assert_array_equal(got[LEROBOT_FIRST_FRAME_LABELS], meta[keys.META_FIRST_FRAME_LABELS][episode])
    poses = got[LEROBOT_INITIAL_OBJECT_POSES].reshape(n, 2, 7)
    np.testing.assert_allclose(poses, meta[keys.META_INITIAL_OBJECT_POSES][episode], rtol=1e-6)  # float32
    np.testing.assert_array_equal(got["episode_index"], episode)
    np.testing.assert_array_equal(got["frame_index"], np.concatenate([np.arange(t) for t in LENGTHS]))
    np.testing.assert_array_equal(got["index"], np.arange(n))
    np.testing.assert_allclose(got["timestamp"], got["frame_index"] / 80, atol=1e-6)
    last = np.isin(np.arange(n), np.cumsum(LENGTHS) - 1)
    for key in (LEROBOT_REWARD, LEROBOT_DONE, LEROBOT_SUCCESS):
        np.testing.assert_array_equal(got[key].astype(bool), last, err_msg=key)
    deleted = json.loads((tmp_path / "deleted.json").read_text())
    if feature == LEROBOT_POINT_CLOUD:
        # The option's documented limitation: a 2-D feature stops delete_episodes in pyarrow
        # (datasets' Array2D cannot take pandas' per-point arrays; it stops on one LeRobot's own
        # writer made too). The reason the default is observation.environment_state.
        assert deleted == {"error": "ArrowInvalid"}
        return
    keep = np.isin(episode, [0, 2])
    assert deleted["num_episodes"] == 2 and deleted["tasks"] == [task] * int(keep.sum())
    assert deleted["episode_index"] == [0] * LENGTHS[0] + [1] * LENGTHS[2]
    np.testing.assert_array_equal(np.asarray(deleted["state"], np.float32), data[keys.DATA_AGENT_POS][keep])
    # LeRobot's edit keeps info.json (the cloud's names) and drops meta/demogen.json; the importer
    # reads what it wrote back into a source the generator takes.
    assert not (tmp_path / "deleted" / "meta" / LEROBOT_DEMOGEN_META).exists()
    back = load_dataset(import_lerobot(tmp_path / "deleted", tmp_path / "deleted.zarr"))
    assert back.num_episodes == 2 and back.info.object_names == dataset.info.object_names
    np.testing.assert_array_equal(back.data[keys.DATA_POINT_CLOUD], data[keys.DATA_POINT_CLOUD][keep])
    np.testing.assert_array_equal(back.data[keys.DATA_ACTION], data[keys.DATA_ACTION][keep])
    np.testing.assert_array_equal(
        back.meta[keys.META_INITIAL_OBJECT_POSES], meta[keys.META_INITIAL_OBJECT_POSES][[0, 2]]
    )
    assert len(sources_from_dataset(back)) == 2
