"""scripts/export.py: LeRobot v3, Minari, robomimic and DP3 files read back by their own readers."""

import json
import os

import gymnasium as gym
import h5py
import minari
import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.exceptions import DatasetError
from demogen_gym.interop.export import (
    DP3_KEYS,
    LEROBOT_ENV_STATE,
    LEROBOT_POINT_CLOUD,
    LEROBOT_STATE,
    export,
    lerobot_flat_cloud_names,
    main,
)

LENGTHS = (5, 7, 4)
N_POINTS = 16


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "src.zarr"
    rng = np.random.default_rng(0)
    info = DatasetInfo(
        env_id="DemoGen/PickCube-v0",
        env_kwargs={"point_labels": True, "rgb": True},
        object_names=("cube",),
        camera_intrinsics=np.eye(3),
        camera_extrinsics=np.eye(4),
        camera_resolution=(128, 128),
    )
    writer = DemoWriter.create(path, info)
    for i, t in enumerate(LENGTHS):
        writer.append(
            Episode(
                point_cloud=rng.normal(size=(t, N_POINTS, 6)).astype(np.float32),
                agent_pos=rng.normal(size=(t, 8)).astype(np.float32),
                action=rng.normal(size=(t, 8)).astype(np.float32),
                initial_object_poses=np.array([[0.0, 0.6, 0.02, 1, 0, 0, 0]]),
                first_frame_labels=rng.integers(0, 2, N_POINTS).astype(np.int32),
                seed=10 + i,
                point_labels=rng.integers(0, 2, (t, N_POINTS)).astype(np.int32),
            )
        )
    return load_dataset(path)


@pytest.fixture(scope="module")
def dataset_with_images(tmp_path_factory):
    path = tmp_path_factory.mktemp("export_img") / "src.zarr"
    rng = np.random.default_rng(1)
    info = DatasetInfo(
        env_id="DemoGen/PickCube-v0",
        env_kwargs={},
        object_names=("cube",),
        camera_intrinsics=np.eye(3),
        camera_extrinsics=np.eye(4),
        camera_resolution=(12, 10),
    )
    writer = DemoWriter.create(path, info)
    for t in LENGTHS:
        writer.append(
            Episode(
                point_cloud=rng.normal(size=(t, N_POINTS, 3)).astype(np.float32),
                agent_pos=rng.normal(size=(t, 8)).astype(np.float32),
                action=rng.normal(size=(t, 8)).astype(np.float32),
                initial_object_poses=np.array([[0.0, 0.6, 0.02, 1, 0, 0, 0]]),
                first_frame_labels=np.zeros(N_POINTS, np.int32),
                step_extras={"img": rng.integers(0, 256, (t, 10, 12, 3)).astype(np.uint8)},
            )
        )
    return load_dataset(path)


def test_lerobot_v3_round_trip(dataset, tmp_path):
    out = export(dataset.path, "lerobot", str(tmp_path / "le"), fps=20)  # the default point cloud feature
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(LENGTHS) and info["fps"] == 20
    assert info["features"][LEROBOT_ENV_STATE]["shape"] == [N_POINTS * 6]
    assert info["features"][LEROBOT_ENV_STATE]["names"] == lerobot_flat_cloud_names(N_POINTS, 6)
    assert {LEROBOT_STATE, "action", LEROBOT_ENV_STATE, "episode_index", "index"} <= set(info["features"])
    assert LEROBOT_POINT_CLOUD not in info["features"]
    data_file = out / info["data_path"].format(chunk_index=0, file_index=0)
    table = pq.read_table(data_file)
    assert set(table.column_names) == set(info["features"])
    assert "next.done" in info["features"] and "demogen.point_labels" in info["features"]
    state = np.array(table[LEROBOT_STATE].to_pylist(), np.float32)
    np.testing.assert_array_equal(state, dataset.data[keys.DATA_AGENT_POS])
    np.testing.assert_array_equal(np.array(table["action"].to_pylist(), np.float32), dataset.data[keys.DATA_ACTION])
    clouds = np.array(table[LEROBOT_ENV_STATE].to_pylist(), np.float32)
    np.testing.assert_array_equal(clouds.reshape(-1, N_POINTS, 6), dataset.data[keys.DATA_POINT_CLOUD])
    episode = np.array(table["episode_index"].to_pylist())
    np.testing.assert_array_equal(np.bincount(episode), LENGTHS)
    frame = np.array(table["frame_index"].to_pylist())
    np.testing.assert_allclose(np.array(table["timestamp"].to_pylist()), frame / 20, atol=1e-6)
    episodes = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e["length"] for e in episodes] == list(LENGTHS)
    assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in episodes] == [(0, 5), (5, 12), (12, 16)]
    assert episodes[1]["tasks"] == ["Pick cube."]
    np.testing.assert_allclose(episodes[1][f"stats/{LEROBOT_STATE}/mean"], state[5:12].mean(0), atol=1e-6)
    tasks = pq.read_table(out / "meta" / "tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": "Pick cube."}]
    stats = json.loads((out / "meta" / "stats.json").read_text())
    np.testing.assert_allclose(stats["action"]["max"], dataset.data[keys.DATA_ACTION].max(0), atol=1e-6)
    flat = dataset.data[keys.DATA_POINT_CLOUD].reshape(sum(LENGTHS), -1)
    np.testing.assert_allclose(stats[LEROBOT_ENV_STATE]["std"], flat.std(0), rtol=1e-5, atol=1e-6)
    with pytest.raises(DatasetError, match="already exists"):
        export(dataset.path, "lerobot", str(out))
    # The 2-D option: (N, C) with per-channel stats.
    points = export(dataset.path, "lerobot", str(tmp_path / "le2d"), fps=20, point_cloud_feature=LEROBOT_POINT_CLOUD)
    info = json.loads((points / "meta" / "info.json").read_text())
    assert info["features"][LEROBOT_POINT_CLOUD]["shape"] == [N_POINTS, 6] and LEROBOT_ENV_STATE not in info["features"]
    table = pq.read_table(points / info["data_path"].format(chunk_index=0, file_index=0))
    clouds = np.array(table[LEROBOT_POINT_CLOUD].to_pylist(), np.float32)
    np.testing.assert_array_equal(clouds, dataset.data[keys.DATA_POINT_CLOUD])
    stats = json.loads((points / "meta" / "stats.json").read_text())
    np.testing.assert_allclose(
        stats[LEROBOT_POINT_CLOUD]["std"], dataset.data[keys.DATA_POINT_CLOUD].std((0, 1)), rtol=1e-5
    )


def test_minari_round_trip(dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    # Random clouds and agent_pos: no seed or pose option gives these starts, and the export says so.
    with pytest.warns(UserWarning, match="3 of 3 episodes .* do not start where"):
        export(dataset.path, "minari", "demogen/pick_cube/test-v0")
    loaded = minari.load_dataset("demogen/pick_cube/test-v0")
    assert [m.get("seed") for m in loaded.storage.get_episode_metadata(range(3))] == [None] * 3
    assert loaded.total_episodes == 3 and loaded.total_steps == sum(LENGTHS)
    spec = loaded.spec.env_spec
    assert spec.id == "DemoGen/PickCube-v0" and spec.kwargs["point_labels"] is True
    assert spec.entry_point == gym.spec("DemoGen/PickCube-v0").entry_point
    for i, ep in enumerate(loaded.iterate_episodes()):
        src = dataset.episode(i)
        np.testing.assert_array_equal(ep.actions, src.action)
        np.testing.assert_array_equal(ep.observations[keys.AGENT_POS][:-1], src.agent_pos)
        np.testing.assert_array_equal(ep.observations[keys.POINT_CLOUD][:-1], src.point_cloud)
        np.testing.assert_array_equal(ep.observations[keys.AGENT_POS][-1], src.agent_pos[-1])
        assert ep.terminations[-1] and not ep.terminations[:-1].any() and ep.rewards[-1] == 1.0
    with pytest.raises(DatasetError, match="already exists"):
        export(dataset.path, "minari", "demogen/pick_cube/test-v0")


def test_robomimic_round_trip(dataset, tmp_path):
    out = export(dataset.path, "robomimic", str(tmp_path / "demo.hdf5"))
    with h5py.File(out, "r") as f:
        assert f["data"].attrs["total"] == sum(LENGTHS)
        env_args = json.loads(f["data"].attrs["env_args"])
        assert env_args == {
            "env_name": "DemoGen/PickCube-v0",
            "type": 2,
            "env_kwargs": {"point_labels": True, "rgb": True},
        }
        assert sorted(f["data"]) == ["demo_0", "demo_1", "demo_2"]
        for i in range(3):
            g, src = f[f"data/demo_{i}"], dataset.episode(i)
            assert g.attrs["num_samples"] == src.length
            np.testing.assert_array_equal(g["actions"][:], src.action)
            np.testing.assert_array_equal(g["obs/agent_pos"][:], src.agent_pos)
            np.testing.assert_array_equal(g["obs/point_cloud"][:], src.point_cloud)
            np.testing.assert_array_equal(g["obs/point_labels"][:], src.point_labels)
            assert g["dones"][-1] == 1 and g["dones"][:-1].sum() == 0
            for key in ("agent_pos", "point_cloud", "point_labels"):  # the observation after each step
                np.testing.assert_array_equal(g[f"next_obs/{key}"][:-1], g[f"obs/{key}"][1:])
                np.testing.assert_array_equal(g[f"next_obs/{key}"][-1], g[f"obs/{key}"][-1])
        assert [s.decode() for s in f["mask/train"][:]] == ["demo_0", "demo_1"]
        assert [s.decode() for s in f["mask/valid"][:]] == ["demo_2"]


def test_cli(dataset, tmp_path, capsys):
    out = tmp_path / "cli.hdf5"
    assert main(["--dataset", str(dataset.path), "--format", "robomimic", "--out", str(out)]) == 0
    assert out.exists() and "robomimic ->" in capsys.readouterr().out
    assert main(["--dataset", str(dataset.path), "--format", "robomimic", "--out", str(out)]) == 1
    assert "already exists" in capsys.readouterr().err
    assert main(["--dataset", str(tmp_path / "none.zarr"), "--format", "lerobot", "--out", str(tmp_path / "x")]) == 1
    assert "no such dataset" in capsys.readouterr().err
    # --format lerobot with no --point-cloud-feature: the flat cloud LeRobot's editing tools take.
    for flag, feature in (
        ([], LEROBOT_ENV_STATE),
        (["--point-cloud-feature", LEROBOT_POINT_CLOUD], LEROBOT_POINT_CLOUD),
    ):
        le = tmp_path / f"le_{feature}"
        assert (
            main(["--dataset", str(dataset.path), "--format", "lerobot", "--out", str(le), "--fps", "20", *flag]) == 0
        )
        features = json.loads((le / "meta" / "info.json").read_text())["features"]
        assert {LEROBOT_ENV_STATE, LEROBOT_POINT_CLOUD} & set(features) == {feature}
    with pytest.raises(SystemExit):
        main(["--dataset", str(dataset.path), "--format", "parquet", "--out", "x"])


# numcodecs 0.11.0's codec registry (numcodecs.registry.codec_registry, read from that release
# installed on its own: msgpack absent), the ids DP3's pinned stack can decode.
NUMCODECS_0_11_CODECS = frozenset(
    {"adler32", "astype", "base64", "bitround", "blosc", "bz2", "categorize", "crc32", "delta"}
    | {"fixedscaleoffset", "gzip", "json2", "lz4", "lzma", "n5_wrapper", "packbits", "pickle"}
    | {"quantize", "shuffle", "vlen-array", "vlen-bytes", "vlen-utf8", "zlib", "zstd"}
)
NUMCODECS_0_11_BLOSC_CONFIG = {
    "id",
    "cname",
    "clevel",
    "shuffle",
    "blocksize",
}  # Blosc(cname, clevel, shuffle, blocksize)


def dp3_copy_from_path(zarr_path, keys):
    """DP3's ``ReplayBuffer.copy_from_path(zarr_path, keys=keys)`` (numpy backend), from its behaviour.

    It opens the zarr with ``zarr.open(path, "r")``, reads every member of ``meta/`` whole (a
    0-d one as an array), reads each ``data/<key>`` named in ``keys``, and the ReplayBuffer's
    constructor asserts ``meta/episode_ends`` exists and that every data array has
    ``episode_ends[-1]`` rows; it then prints each array's min and max.
    """
    group = zarr.open(os.path.expanduser(str(zarr_path)), mode="r")
    meta = {}
    for name, value in group["meta"].members():
        meta[name] = np.array(value) if len(value.shape) == 0 else value[:]
    data = {key: group["data"][key][:] for key in keys}
    assert "episode_ends" in meta
    for value in data.values():
        assert value.shape[0] == meta["episode_ends"][-1]
        float(value.min()), float(value.max())
    return {"meta": meta, "data": data}


def _codecs(out):
    """Every filter and compressor config in the ``.zarray`` files under ``out``."""
    found = []
    for zarray in out.rglob(".zarray"):
        meta = json.loads(zarray.read_text())
        found += [*(meta["filters"] or []), *([meta["compressor"]] if meta["compressor"] else [])]
    return found


def _assert_dp3_stack_reads(out):
    """Zarr format 2 throughout, and only codecs (and Blosc options) that numcodecs 0.11 has."""
    assert not list(out.rglob("zarr.json"))  # no zarr v3 metadata
    for zgroup in out.rglob(".zgroup"):
        assert json.loads(zgroup.read_text()) == {"zarr_format": 2}
    zarrays = list(out.rglob(".zarray"))
    assert zarrays and all(json.loads(z.read_text())["zarr_format"] == 2 for z in zarrays)
    codecs = _codecs(out)
    assert {c["id"] for c in codecs} <= NUMCODECS_0_11_CODECS
    for c in codecs:
        if c["id"] == "blosc":
            assert set(c) <= NUMCODECS_0_11_BLOSC_CONFIG and c["cname"] == "lz4", c


def test_dp3_copy_from_path_reads_the_export(dataset, tmp_path):
    out = export(dataset.path, "dp3", str(tmp_path / "dp3.zarr"))
    buffer = dp3_copy_from_path(out, keys=["state", "action", "point_cloud"])
    assert set(buffer["meta"]) == {"episode_ends"}
    np.testing.assert_array_equal(buffer["meta"]["episode_ends"], np.cumsum(LENGTHS))
    assert buffer["meta"]["episode_ends"].dtype == np.int64
    for name, key in DP3_KEYS.items():
        got, want = buffer["data"][name], np.asarray(dataset.data[key])
        assert got.dtype == want.dtype and got.shape == want.shape and got.tobytes() == want.tobytes(), name
    assert sorted(zarr.open(str(out), mode="r")["data"].array_keys()) == ["action", "point_cloud", "state"]  # no img
    _assert_dp3_stack_reads(out)
    # Guards the codec check: the package's own datasets carry Fletcher-32, which numcodecs 0.11 lacks.
    assert "fletcher32" in {c["id"] for c in _codecs(dataset.path)} - NUMCODECS_0_11_CODECS
    with pytest.raises(DatasetError, match="already exists"):
        export(dataset.path, "dp3", str(out))


def test_dp3_export_carries_images(dataset_with_images, tmp_path):
    out = export(dataset_with_images.path, "dp3", str(tmp_path / "dp3_img.zarr"))
    buffer = dp3_copy_from_path(out, keys=["state", "action", "point_cloud", "img"])
    want = np.asarray(dataset_with_images.data[f"{keys.DATA_GROUP}/img"])
    got = buffer["data"]["img"]
    assert got.dtype == np.uint8 and got.shape == (sum(LENGTHS), 10, 12, 3) and got.tobytes() == want.tobytes()
    _assert_dp3_stack_reads(out)


def test_dp3_cli(dataset, tmp_path, capsys):
    out = tmp_path / "cli_dp3.zarr"
    assert main(["--dataset", str(dataset.path), "--format", "dp3", "--out", str(out)]) == 0
    assert "dp3 ->" in capsys.readouterr().out
    assert dp3_copy_from_path(out, keys=["state"])["data"]["state"].shape == (sum(LENGTHS), 8)
