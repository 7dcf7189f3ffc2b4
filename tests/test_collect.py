import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.experts.collect import collect
from demogen_gym.learning.visualize import key_frames, plot_episode

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("src") / "pick_cube.zarr"
    stats = collect("DemoGen/PickCube-v0", episodes=2, seed=0, out=out, progress=False)
    return out, stats


def test_collect_keeps_successes_and_metadata(source):
    path, stats = source
    ds = load_dataset(path)
    assert stats.kept == 2 and stats.tried >= 2 and ds.info.episodes_tried == stats.tried
    assert ds.num_episodes == 2 and list(ds.meta[keys.META_EPISODE_SEEDS]) == list(stats.seeds)
    ep = ds.episode(0)
    assert ep.point_cloud.shape[1:] == (512, 3) and ep.length == stats.lengths[0]
    assert ds.info.object_names == ("cube",) and ds.info.env_kwargs["point_labels"] is True
    assert ds.info.camera_intrinsics.shape == (3, 3) and ds.info.camera_extrinsics.shape == (4, 4)
    # The first frame's labels mark the cube, and the recorded initial pose is the reset pose.
    assert (ep.first_frame_labels == 1).sum() >= 5
    cube_pts = ep.point_cloud[0][ep.first_frame_labels == 1]
    assert np.linalg.norm(cube_pts.mean(0)[:2] - ep.initial_object_poses[0, :2]) < 0.02
    # The demo ends lifted: the last action closes the gripper above the start.
    assert ep.action[-1, 7] > 0 and ep.agent_pos[-1, 2] > ep.initial_object_poses[0, 2] + 0.03


def test_replaying_the_recorded_actions_reproduces_the_demo(source, make_env):
    path, _ = source
    ds = load_dataset(path)
    ep = ds.episode(0)
    env = make_env(ds.info.env_id, **ds.info.env_kwargs, terminate_on_success=False)
    obs, info = env.reset(seed=ep.seed)
    np.testing.assert_allclose(obs[keys.AGENT_POS], ep.agent_pos[0], atol=1e-6)
    successes = []
    for t in range(ep.length):
        np.testing.assert_allclose(obs[keys.POINT_CLOUD], ep.point_cloud[t], atol=1e-5)
        obs, _, _, _, info = env.step(ep.action[t])
        successes.append(info[keys.IS_SUCCESS])
    # Recording goes on 20 steps past the first success, and the task stays solved.
    first = successes.index(True)
    assert ep.length - 1 - first == 20 and all(successes[first:])


def test_picture_is_written(source, tmp_path):
    path, _ = source
    out = plot_episode(path, 0, tmp_path / "demo.png")
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ep = load_dataset(path).episode(0)
    frames = key_frames(ep, 4)
    assert frames[0] == 0 and frames[-1] == ep.length - 1 and len(frames) == 4


def test_cli_errors_are_clear(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "collect.py"),
            "--env",
            "DemoGen/Nope-v0",
            "--out",
            str(tmp_path / "x.zarr"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "'DemoGen/Nope-v0': unknown env id" in proc.stderr
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "visualize.py"),
            "--dataset",
            str(tmp_path / "x.zarr"),
            "--out",
            str(tmp_path / "x.png"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1 and "no such dataset" in proc.stderr
