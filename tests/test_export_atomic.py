"""Exports are whole or absent: killed at spread moments (by fault injection), each format leaves nothing a reader
takes for an export, and the rerun completes it (issue 37 item 1)."""

import subprocess
import sys
import textwrap

import pytest

from demogen_gym.experts.collect import collect
from demogen_gym.interop import export as ex

# Where a kill lands, per format: the n-th call of a write the export makes (part of the output written), or
# the rename that publishes it (all of it written, none published).
KILL_AT = {
    "lerobot": ("pyarrow.parquet", "write_table", 2),
    "robomimic": ("h5py", "Group.create_dataset", 5),
    "dp3": ("zarr", "Group.create_array", 2),
    "minari": ("minari.dataset._storages.hdf5_storage", "HDF5Storage.update_episodes", 1),
}

KILLER = """
import importlib, os, sys
fmt, where, src, out = sys.argv[1:5]
from demogen_gym.interop import export as ex
def die(*args, **kwargs):
    os._exit(9)
if where == "publish":
    ex._publish = die
else:
    module, attr, nth = {kill_at}[fmt]
    owner = importlib.import_module(module)
    *path, name = attr.split(".")
    for part in path:
        owner = getattr(owner, part)
    real, calls = getattr(owner, name), []
    def counted(*args, **kwargs):
        calls.append(1)
        if len(calls) == nth:
            os._exit(9)
        return real(*args, **kwargs)
    setattr(owner, name, counted)
ex.export(src, fmt, out)
"""


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("atomic") / "src.zarr"
    collect("DemoGen/PickCube-v0", 2, 0, out, progress=False)
    return out


def _destination(fmt, root):
    places = {"lerobot": root / "lr", "robomimic": root / "rm.hdf5", "dp3": root / "dp3.zarr"}
    return places.get(fmt, "t/pick/src-v0")  # minari: a dataset id


def _published(fmt, dest, root):
    return (root / "minari" / dest) if fmt == "minari" else dest


@pytest.mark.parametrize("where", ["mid", "publish"])
@pytest.mark.parametrize("fmt", sorted(KILL_AT))
def test_a_killed_export_leaves_nothing_published_and_the_rerun_completes(fmt, where, source, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    dest = _destination(fmt, tmp_path)
    script = textwrap.dedent(KILLER.replace("{kill_at}", repr(KILL_AT)))
    proc = subprocess.run(
        [sys.executable, "-c", script, fmt, where, str(source), str(dest)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 9, proc.stderr[-2000:]
    final = _published(fmt, dest, tmp_path)
    assert not final.exists()  # no reader finds a half export at its name
    stale = list(final.parent.glob(f".{final.name}{ex.STAGING}*"))
    assert len(stale) == 1  # the killed export's staging, hidden beside it
    ex.export(source, fmt, str(dest))  # the rerun: not "already exists"
    assert final.exists() and not list(final.parent.glob(f".{final.name}{ex.STAGING}*"))
    if fmt == "minari":
        import minari

        assert minari.load_dataset("t/pick/src-v0").total_episodes == 2
    if fmt == "dp3":
        import zarr

        assert zarr.open_group(str(final), mode="r")["data/action"].shape[0] > 0
    if fmt == "lerobot":
        import json

        features = json.loads((final / "meta" / "info.json").read_text())["features"]
        # The default's flat (N * C,) cloud, which LeRobot's delete_episodes takes; not the 2-D option.
        assert ex.LEROBOT_DEFAULT_POINT_CLOUD_FEATURE == ex.LEROBOT_ENV_STATE
        assert len(features[ex.LEROBOT_ENV_STATE]["shape"]) == 1 and ex.LEROBOT_POINT_CLOUD not in features


def test_an_error_or_ctrl_c_mid_export_removes_the_staging(source, tmp_path, monkeypatch):
    import zarr

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(zarr.Group, "create_array", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ex.export(source, "dp3", str(tmp_path / "dp3.zarr"))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", sorted(KILL_AT))
def test_overwrite_replaces_an_export_whole_and_without_it_an_export_is_refused(fmt, source, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    dest = _destination(fmt, tmp_path)
    first = ex.export(source, fmt, str(dest))
    with pytest.raises(Exception, match="already exists"):
        ex.export(source, fmt, str(dest))
    again = ex.export(source, fmt, str(dest), overwrite=True)
    assert again == first and again.exists()
    assert not [p for p in again.parent.iterdir() if p.name.startswith(f".{again.name}.")]  # no staging left


def test_the_export_command_refuses_to_write_inside_its_dataset_and_ctrl_c_is_one_line(source, tmp_path):
    root = str(ex.__file__).rsplit("/demogen_gym/", 1)[0]
    base = [sys.executable, f"{root}/scripts/export.py", "--dataset", str(source), "--format", "dp3"]
    inside = subprocess.run([*base, "--out", str(source / "x.zarr")], capture_output=True, text=True, timeout=300)
    assert inside.returncode == 2 and "would overwrite the input --dataset" in inside.stderr
    assert "Traceback" not in inside.stderr and not (source / "x.zarr").exists()
    env = {**__import__("os").environ, "DEMOGEN_SIGINT_AT": "parsed"}
    stopped = subprocess.run(
        [*base, "--out", str(tmp_path / "y.zarr")], capture_output=True, text=True, timeout=300, env=env
    )
    assert stopped.returncode == 130 and stopped.stderr.strip().splitlines() == [
        "interrupted: nothing was exported (an export appears whole or not at all); rerun the command"
    ]
    assert list(tmp_path.iterdir()) == []
