"""Automatic first-frame labels from one click per object, against the simulator's labels and through the real env."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
from benchmarks import auto_labels  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.envs.object_labels import labels_from_prompts, surface_clusters  # noqa: E402
from demogen_gym.envs.real_robot import make_real_robot_env  # noqa: E402
from demogen_gym.envs.sim_driver import SimDriver  # noqa: E402
from demogen_gym.geometry.pointcloud import Bounds  # noqa: E402


@pytest.mark.parametrize(
    "task",
    [
        "DemoGen/PickCube-v0",
        "DemoGen/StackCube-v0",
        "DemoGen/RobosuiteLift-v0",
        "DemoGen/HandlePress-v0",  # the toaster's lever is seen apart from its body: two clicks
        "DemoGen/BoxLid-v0",  # the box's floor lies 9 mm above the table
    ],
)
def test_one_click_per_visible_part_labels_it_as_the_simulator_does(task):
    record = auto_labels.measure(task, seeds=3)
    clean = [row for row in record["rows"] if row["depth"] == "clean"]
    assert len(clean) == 3 and all(row[n] >= auto_labels.GOAL for row in clean for n in record["objects"])
    noisy = [row for row in record["rows"] if row["depth"] == "noisy"]
    assert all(row[n] >= 0.7 for row in noisy for n in record["objects"])  # sensor faults cost, but label


def test_surfaces_split_at_depth_jumps_and_a_click_off_the_objects_or_two_on_one_is_refused():
    # A 40 x 40 image of a plane 1 m below a camera looking down, two 8 x 8 boxes on it.
    k = np.array([[40.0, 0, 20], [0, 40.0, 20], [0, 0, 1]])
    t = np.eye(4)
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera looking down (-z world), image y along -y world
    t[2, 3] = 1.0
    depth = np.full((40, 40), 1.0, np.float32)
    depth[5:13, 5:13] = 0.9
    depth[25:33, 25:33] = 0.9
    region = Bounds((-1, -1, -0.05), (1, 1, 0.5))
    from demogen_gym.geometry.camera import backproject

    points = backproject(depth, k, t).reshape(40, 40, 3)
    ids = surface_clusters(points, np.ones((40, 40), bool))
    assert len(np.unique(ids)) == 3  # the table and two boxes
    prompts = {"a": points[8, 8], "b": points[28, 28]}
    labels = labels_from_prompts(depth, k, t, prompts, ("a", "b"), region)
    assert (labels == 1).sum() == 64 and (labels == 2).sum() == 64 and labels[8, 8] == 1 and labels[28, 28] == 2
    with pytest.raises(ValueError, match="land on one surface"):
        labels_from_prompts(depth, k, t, {"a": points[8, 8], "b": points[9, 9]}, ("a", "b"), region)
    with pytest.raises(ValueError, match=r"prompt for 'b' at .* lies .* cm from every object point"):
        labels_from_prompts(depth, k, t, {"a": points[8, 8], "b": [5.0, 5.0, 0.1]}, ("a", "b"), region)
    with pytest.raises(ValueError, match="prompts"):
        labels_from_prompts(depth, k, t, {"a": points[8, 8]}, ("a", "b"), region)
    with pytest.raises(ValueError, match=r"prompt for 'a': expected one xyz point or an \(N, 3\) array"):
        labels_from_prompts(depth, k, t, {"a": np.zeros((2, 2)), "b": points[28, 28]}, ("a", "b"), region)
    # One object seen as two parts (the boxes): a click on each labels both; the region may start at the table.
    both = labels_from_prompts(depth, k, t, {"a": np.stack([points[8, 8], points[28, 28]])}, ("a",), region)
    assert (both == 1).sum() == 128
    at_table = Bounds((-1, -1, 0.0), (1, 1, 0.5))  # the table at z = 0 lies on its floor: still removed
    assert (labels_from_prompts(depth, k, t, prompts, ("a", "b"), at_table) == labels).all()


def test_the_operator_clicks_once_on_each_visible_part():
    from demogen_gym.envs.sim_driver import operator_clicks

    seg = np.zeros((20, 20), int)
    seg[2:8, 2:8] = 1  # a body of 36 pixels
    seg[12:14, 12:14] = 1  # a part of 4 pixels (10 %), apart from it
    seg[18, 0] = 1  # a stray pixel (2.5 %): no click
    points = np.dstack([*np.meshgrid(np.arange(20.0), np.arange(20.0), indexing="ij"), np.zeros((20, 20))]) * 0.01
    clicks = operator_clicks(seg, points, np.ones((20, 20), bool), 1)
    assert clicks.shape == (2, 3) and np.allclose(clicks[:, :2], [[0.04, 0.04], [0.12, 0.12]], atol=0.011)
    with pytest.raises(ValueError, match="no pixel"):
        operator_clicks(seg, points, np.zeros((20, 20), bool), 1)


def test_the_real_env_labels_its_first_frame_from_prompts():
    driver = SimDriver("DemoGen/PickCube-v0", seed=4)
    try:
        driver.reset()
        env = make_real_robot_env(driver, **driver.env_kwargs(), labels=True)
        # A click: the top centre of the cube where the operator placed it (read here off the scene).
        cube = np.asarray(driver.benchmark_state()["object_poses"]["cube"])[:3] + [0, 0, 0.02]
        driver.arrange(4)  # the same scene again
        obs, _ = env.reset(options={keys.OPT_PROMPTS: {"cube": cube}})
        assert set(np.unique(obs["point_labels"])) == {0, 1}
        near = np.linalg.norm(obs["point_cloud"] - cube, axis=1) < 0.03
        assert np.all(obs["point_labels"][near & (obs["point_cloud"][:, 2] > 0.005)] == 1)
        with pytest.raises(ValueError, match="give one of"):
            env.reset(options={keys.OPT_PROMPTS: {"cube": cube}, keys.OPT_BOXES: {"cube": ([0, 0, 0], [1, 1, 1])}})
        env.close()
    finally:
        driver.close()
