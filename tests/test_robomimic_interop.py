"""robomimic export: the layout robomimic 0.3.0's readers take, reproduced from its source.

robomimic 0.3.0 installs beside torch 2.13.0+cpu (its torchvision import needs a stub: the
PyPI torchvision 0.28 wheel does not load beside the CPU torch); by hand, in a throwaway
venv, ``get_env_metadata_from_dataset``, ``get_shape_metadata_from_dataset``,
``SequenceDataset(load_next_obs=True, filter_by_attribute="train" / "valid")`` and
``robomimic/scripts/train.py`` with BC's default config (rollouts off, ``validate=True``
on ``mask/train`` / ``mask/valid``, one epoch) ran on an export and finished successfully.
CI does not install robomimic; the reads below are robomimic's (file and line named).
"""

import json

import h5py
import numpy as np
import pytest

from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.interop.export import export_robomimic, robomimic_split

OBS_KEYS = ("agent_pos", "point_cloud")
DATASET_KEYS = ("actions", "rewards", "dones")  # SequenceDataset's dataset_keys in robomimic's BC config


@pytest.fixture(scope="module")
def hdf5(tmp_path_factory):
    root = tmp_path_factory.mktemp("robomimic")
    rng = np.random.default_rng(3)
    info = DatasetInfo(
        env_id="DemoGen/PickCube-v0",
        env_kwargs={"rgb": True},
        object_names=("cube",),
        camera_intrinsics=np.eye(3),
        camera_extrinsics=np.eye(4),
        camera_resolution=(8, 8),
    )
    writer = DemoWriter.create(root / "src.zarr", info)
    for t in (6, 4, 5, 3, 7, 5, 4, 6, 5, 4, 3):
        writer.append(
            Episode(
                point_cloud=rng.normal(size=(t, 10, 3)).astype(np.float32),
                agent_pos=rng.normal(size=(t, 8)).astype(np.float32),
                action=rng.normal(size=(t, 8)).astype(np.float32),
                initial_object_poses=np.array([[0.0, 0.6, 0.02, 1, 0, 0, 0]]),
                first_frame_labels=np.zeros(10, np.int32),
            )
        )
    return export_robomimic(load_dataset(root / "src.zarr"), root / "demo.hdf5")


def sequence_dataset_reads(path, filter_by_attribute):
    """robomimic 0.3.0 ``SequenceDataset`` (utils/dataset.py) with load_next_obs=True: its hdf5 reads."""
    with h5py.File(path, "r") as f:
        demos = [e.decode("utf-8") for e in np.array(f[f"mask/{filter_by_attribute}"][:])]  # line 170
        inds = np.argsort([int(e[5:]) for e in demos])
        demos = [demos[i] for i in inds]
        total = 0
        for ep in demos:
            n = f[f"data/{ep}"].attrs["num_samples"]  # line 188
            obs = {k: f[f"data/{ep}/obs/{k}"][()] for k in OBS_KEYS}  # line 287
            next_obs = {k: f[f"data/{ep}/next_obs/{k}"][()] for k in OBS_KEYS}  # line 289
            data = {k: f[f"data/{ep}/{k}"][()].astype("float32") for k in DATASET_KEYS if k in f[f"data/{ep}"]}
            assert set(data) == set(DATASET_KEYS)
            for arr in (*obs.values(), *next_obs.values(), *data.values()):
                assert len(arr) == n
            total += int(n)
    return demos, total


def test_env_and_shape_metadata(hdf5):
    with h5py.File(hdf5, "r") as f:
        env_meta = json.loads(f["data"].attrs["env_args"])  # get_env_metadata_from_dataset
        demo = f[f"data/{next(iter(f['data'].keys()))}"]  # get_shape_metadata_from_dataset
        assert demo["actions"].shape[1] == 8
        assert {k: demo[f"obs/{k}"].shape[1:] for k in OBS_KEYS} == {"agent_pos": (8,), "point_cloud": (10, 3)}
    assert env_meta == {"env_name": "DemoGen/PickCube-v0", "type": 2, "env_kwargs": {"rgb": True}}


def test_sequence_dataset_train_and_valid(hdf5):
    train, n_train = sequence_dataset_reads(hdf5, "train")
    valid, n_valid = sequence_dataset_reads(hdf5, "valid")
    assert not set(train) & set(valid) and len(train) + len(valid) == 11 and valid == ["demo_10"]
    with h5py.File(hdf5, "r") as f:
        assert n_train + n_valid == f["data"].attrs["total"]


def test_split():
    assert robomimic_split(1) == ([0], [])
    assert robomimic_split(2) == ([0], [1])
    assert robomimic_split(20) == (list(range(18)), [18, 19])
    assert robomimic_split(5, 0.0) == (list(range(5)), [])
    with pytest.raises(ValueError, match="valid_ratio"):
        robomimic_split(5, 1.0)
