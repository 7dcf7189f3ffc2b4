"""The dataset checker every command runs on its input datasets: each damage is one line naming key, row and what
was expected (issue 37 item 3)."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from demogen_gym.data.dataset import DemoWriter, check_dataset, load_dataset
from demogen_gym.exceptions import MalformedDatasetError
from demogen_gym.experts.collect import collect
from tests.test_dataset import as_earlier_layout

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("checker") / "src.zarr"
    collect("DemoGen/PickCube-v0", 1, 0, out, progress=False)
    return out


def _committed_as_is(path):
    """Record the edited chunks' digests, as if a writer had committed this content (else the load refuses
    the edited chunks before check_dataset sees them): the dataset loses its manifest, and the writer's
    resume gives it one of its chunks as they are."""
    DemoWriter.open(as_earlier_layout(path)).close()


def _retype(g):
    a = np.asarray(g["data/action"])
    del g["data/action"]
    g["data"].create_array("action", data=a.astype(np.int32))


def _edit(key, fn):
    def edit(g):
        a = np.asarray(g[key]).copy()
        fn(a)
        g[key][:] = a

    return edit


DAMAGE = {
    "int actions": (_retype, r"key 'data/action' must be float, got dtype int32"),
    "actions of 1e6 m": (_edit("data/action", lambda a: a.__setitem__((3, 0), 1e6)), r"row 3: .* lies over 10 m"),
    "a zero quaternion": (
        _edit("data/agent_pos", lambda a: a.__setitem__((5, slice(3, 7)), 0)),
        r"key 'data/agent_pos' row 5: the 'ee_pose' quaternion \[0.0, 0.0, 0.0, 0.0\] has norm 0",
    ),
    "labels past the objects": (
        _edit("meta/first_frame_point_labels", lambda a: a.__setitem__((0, slice(0, 3)), 7)),
        r"holds labels in \[0, 7\]; expected 0 \(not an object\) to 1",
    ),
    "no object labelled": (
        _edit("meta/first_frame_point_labels", lambda a: a.__setitem__(slice(None), 0)),
        r"episode 0: no point is labelled as an object",
    ),
    "object pose not unit": (
        _edit("meta/initial_object_poses", lambda a: a.__setitem__((0, 0, slice(3, 7)), 2.0)),
        r"key 'meta/initial_object_poses' episode 0 object 0: quaternion norm 4",
    ),
    "workspaces garbage": (
        lambda g: g.attrs.__setitem__("workspaces", {"generation": "garbage"}),
        r"root attribute 'workspaces'\['generation'\]: expected a list of object ranges",
    ),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_each_damage_is_one_line_naming_what_is_wrong(damage, source, tmp_path):
    edit, match = DAMAGE[damage]
    bad = tmp_path / "bad.zarr"
    shutil.copytree(source, bad)
    edit(zarr.open_group(str(bad), mode="r+"))
    _committed_as_is(bad)
    with pytest.raises(MalformedDatasetError, match=match) as err:
        check_dataset(load_dataset(bad))
    assert "\n" not in str(err.value) and str(bad) in str(err.value)


def test_the_clean_dataset_passes_and_the_commands_refuse_a_damaged_one_before_work(source, tmp_path):
    assert check_dataset(load_dataset(source)).num_episodes == 1
    bad = tmp_path / "bad.zarr"
    shutil.copytree(source, bad)
    _retype(zarr.open_group(str(bad), mode="r+"))
    _committed_as_is(bad)
    for cmd in (
        ["generate.py", "--source", str(bad), "--n", "2", "--out", str(tmp_path / "g.zarr")],
        ["train.py", "--dataset", str(bad), "--out", str(tmp_path / "run"), "--obs-action-pairs", "64"],
        ["export.py", "--dataset", str(bad), "--format", "dp3", "--out", str(tmp_path / "e.zarr")],
    ):
        script = [sys.executable, str(ROOT / "scripts" / cmd[0]), *cmd[1:]]
        proc = subprocess.run(script, capture_output=True, text=True)
        assert proc.returncode == 1 and proc.stderr.strip().splitlines() == [
            f"error: {bad}: key 'data/action' must be float, got dtype int32"
        ], (cmd[0], proc.stderr[-500:])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.zarr"]  # nothing was started
