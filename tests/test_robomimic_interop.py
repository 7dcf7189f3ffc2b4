"""robomimic export, read and trained on by robomimic 0.3.0 itself.

robomimic 0.3.0 (with torchvision 0.28.0 and tensorboardX 2.6.5), installed ``--no-deps`` by
scripts/setup.sh into ``VENV/interop-site`` (requirements/interop-tools.txt), runs beside this
venv's torch 2.13.0+cpu and numpy in subprocesses (tests/interop_tools.py, which says why
torchvision needs two op schemas declared and is kept off other processes' paths):

* ``robomimic.utils.file_utils.get_env_metadata_from_dataset`` and
  ``get_shape_metadata_from_dataset``;
* ``robomimic.utils.dataset.SequenceDataset`` with its defaults (``load_next_obs=True``) on
  ``mask/train`` and ``mask/valid``: every item is the source's step (``next_obs`` the next
  step's observation, the last step's its own);
* ``robomimic/scripts/train.py`` with ``config_factory("bc")`` (tiny: one epoch of 5 steps,
  CPU, validation on, rollouts off), and its checkpoint through ``policy_from_checkpoint``.

Without ``VENV/interop-site`` (a venv not made by scripts/setup.sh) those tests skip.
"""

import json

import numpy as np
import pytest

from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.interop.export import export_robomimic, robomimic_split
from tests.interop_tools import needs_tools, run_tool

LENGTHS = (6, 4, 5, 3, 7, 5, 4, 6, 5, 4, 3)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("robomimic_src")
    rng = np.random.default_rng(3)
    info = DatasetInfo(
        env_id="DemoGen/PickCube-v0",
        env_kwargs={"rgb": True},
        object_names=("cube",),
        camera_intrinsics=np.eye(3),
        camera_extrinsics=np.eye(4),
        camera_resolution=(8, 8),
    )
    with DemoWriter.create(root / "src.zarr", info) as writer:
        for t in LENGTHS:
            writer.append(
                Episode(
                    point_cloud=rng.normal(size=(t, 10, 3)).astype(np.float32),
                    agent_pos=rng.normal(size=(t, 8)).astype(np.float32),
                    action=rng.normal(size=(t, 8)).astype(np.float32),
                    initial_object_poses=np.array([[0.0, 0.6, 0.02, 1, 0, 0, 0]]),
                    first_frame_labels=np.zeros(10, np.int32),
                    point_labels=rng.integers(0, 2, size=(t, 10)).astype(np.int32),
                )
            )
    return load_dataset(root / "src.zarr")


@pytest.fixture(scope="module")
def read(source, tmp_path_factory):
    """What robomimic reads from the export: the child's ``read`` (metadata, items per mask, BC config)."""
    out = tmp_path_factory.mktemp("robomimic")
    hdf5 = export_robomimic(source, out / "demo.hdf5")
    run_tool("robomimic-read", hdf5, out)
    masks = {m: dict(np.load(out / f"{m}.npz")) for m in ("train", "valid")}
    return json.loads((out / "read.json").read_text()), masks, out


@needs_tools
def test_file_utils_metadata(read):
    report, _, _ = read
    assert report["robomimic"] == "0.3.0"
    assert report["env_meta"] == {"env_name": "DemoGen/PickCube-v0", "type": 2, "env_kwargs": {"rgb": True}}
    assert report["ac_dim"] == 8
    assert report["all_shapes"] == {"agent_pos": [8], "point_cloud": [10, 3], "point_labels": [10]}


@needs_tools
def test_sequence_dataset_gives_every_step(source, read):
    report, masks, _ = read
    train, valid = robomimic_split(source.num_episodes)
    assert report["demos"] == {"train": [f"demo_{i}" for i in train], "valid": [f"demo_{i}" for i in valid]}
    assert report["demos"]["valid"] == ["demo_10"]
    for mask, episodes in (("train", train), ("valid", valid)):
        eps = [source.episode(i) for i in episodes]
        got = masks[mask]
        np.testing.assert_array_equal(got["actions"], np.concatenate([e.action for e in eps]))
        last = np.concatenate([np.arange(e.length) == e.length - 1 for e in eps])
        np.testing.assert_array_equal(got["rewards"], last.astype(np.float32))
        np.testing.assert_array_equal(got["dones"], last.astype(np.float32))
        for key, values in (
            ("agent_pos", [e.agent_pos for e in eps]),
            ("point_cloud", [e.point_cloud for e in eps]),
            ("point_labels", [e.point_labels for e in eps]),
        ):
            np.testing.assert_array_equal(got[f"obs/{key}"], np.concatenate(values), err_msg=key)
            following = np.concatenate([np.concatenate([v[1:], v[-1:]]) for v in values])
            np.testing.assert_array_equal(got[f"next_obs/{key}"], following, err_msg=key)


@needs_tools
def test_bc_trains_one_epoch_and_its_checkpoint_acts(read):
    _, _, out = read
    stdout = run_tool("robomimic-train", out / "bc.json", out)
    # train.py's main catches any error and prints it; success is this line.
    assert "finished run successfully!" in stdout, stdout[-3000:]
    assert "Validation Epoch 1" in stdout
    policy = json.loads((out / "policy.json").read_text())
    assert policy["checkpoints"] == ["model_epoch_1.pth"]
    assert policy["action_shape"] == [8]
    assert policy["env_meta"]["env_name"] == "DemoGen/PickCube-v0"


def test_split():
    assert robomimic_split(1) == ([0], [])
    assert robomimic_split(2) == ([0], [1])
    assert robomimic_split(20) == (list(range(18)), [18, 19])
    assert robomimic_split(5, 0.0) == (list(range(5)), [])
    with pytest.raises(ValueError, match="valid_ratio"):
        robomimic_split(5, 1.0)
