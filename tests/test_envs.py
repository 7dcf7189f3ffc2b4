import gymnasium as gym
import mujoco
import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.envs.tasks import TASKS, task_class
from demogen_gym.geometry.pose import quat_angle
from tests.conftest import ENV_IDS, check_env_without_warnings


def test_every_task_is_registered():
    assert sorted(TASKS) == ENV_IDS
    assert len(ENV_IDS) == 8


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_check_env_unwrapped_and_wrapped(env_id, make_env):
    env = make_env(env_id, point_labels=True)
    check_env_without_warnings(env.unwrapped)
    check_env_without_warnings(env)
    obs, info = env.reset(seed=0)
    n = len(env.unwrapped.object_names)
    assert obs[keys.POINT_CLOUD].shape == (512, 3) and obs[keys.POINT_CLOUD].dtype == np.float32
    assert obs[keys.AGENT_POS].shape == (8,) and obs[keys.AGENT_POS].dtype == np.float32
    assert obs[keys.POINT_LABELS].shape == (512,) and obs[keys.POINT_LABELS].max() <= n
    assert isinstance(info[keys.IS_SUCCESS], bool) and not info[keys.IS_SUCCESS]
    assert sorted(info[keys.OBJECT_POSES]) == sorted(env.unwrapped.object_names)
    assert env.spec.max_episode_steps == task_class(env_id).max_episode_steps


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reset_is_deterministic_and_poses_round_trip(env_id, make_env):
    env = make_env(env_id)
    action = env.action_space.sample()
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=3)
        obs2, *_, info2 = env.step(action)
        runs.append((obs, info, obs2, info2))
    (o1, i1, s1, j1), (o2, i2, s2, j2) = runs
    for key in o1:
        np.testing.assert_array_equal(o1[key], o2[key])
        np.testing.assert_array_equal(s1[key], s2[key])
    for name in i1[keys.OBJECT_POSES]:
        np.testing.assert_array_equal(i1[keys.OBJECT_POSES][name], i2[keys.OBJECT_POSES][name])
    # Poses reported at reset, fed back as options on another seed, come back unchanged.
    poses = {k: v.tolist() for k, v in i1[keys.OBJECT_POSES].items()}
    _, info = env.reset(seed=99, options={keys.OPT_OBJECT_POSES: poses})
    for name, pose in poses.items():
        np.testing.assert_allclose(info[keys.OBJECT_POSES][name], pose, atol=1e-6)
    # A different seed without options gives another configuration.
    _, other = env.reset(seed=4)
    assert any(not np.allclose(other[keys.OBJECT_POSES][n], poses[n]) for n in poses)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_bad_reset_options_are_named(env_id, make_env):
    env = make_env(env_id)
    names = env.unwrapped.object_names
    with pytest.raises(ValueError, match=r"unknown object 'teapot'"):
        env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"teapot": [0, 0.6, 0, 1, 0, 0, 0]}})
    rng = env.unwrapped.workspace.range_of(names[0])
    far = [rng.high[0] + 0.1, rng.center[1], rng.z, *rng.nominal_quat]
    with pytest.raises(ValueError, match=rf"object '{names[0]}': x = .* outside the allowed range"):
        env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {names[0]: far}})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(seed=0, options={"colour": "red"})


def _object_boxes(env):
    """World AABB corners of each object's geoms, from MuJoCo's own geom AABBs."""
    base = env.unwrapped
    model, data = base.model, base.data
    table = base._renderer._geom_labels
    boxes = {}
    for k in range(1, len(base.object_names) + 1):
        corners = []
        for g in np.flatnonzero(table == k):
            if model.geom_rgba[g, 3] == 0:
                continue
            centre, half = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
            signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
            local = centre + signs * half
            corners.append(local @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
        pts = np.concatenate(corners)
        boxes[k] = (pts.min(0), pts.max(0))
    return boxes


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_point_cloud_geometry_matches_simulator(env_id, make_env):
    env = make_env(env_id, point_labels=True)
    obs, info = env.reset(seed=1)
    pc, labels = obs[keys.POINT_CLOUD], obs[keys.POINT_LABELS]
    crop = env.unwrapped.task.crop
    assert np.all(pc >= np.asarray(crop.low) - 1e-5) and np.all(pc <= np.asarray(crop.high) + 1e-5)
    for k, (lo, hi) in _object_boxes(env).items():
        pts = pc[labels == k]
        assert len(pts) >= 5, f"object {k} has only {len(pts)} points"
        # Every labelled point lies on its object: inside the object's geometry box (+ a pixel).
        assert np.all(pts >= lo - 0.01) and np.all(pts <= hi + 0.01)
    # Close the fingers where the hand is: the fingertip points must then surround the EE.
    hold = np.r_[obs[keys.AGENT_POS][:7], 1.0].astype(np.float32)
    for _ in range(10):
        obs, *_ = env.step(hold)
    ee, robot = obs[keys.AGENT_POS][:3], obs[keys.POINT_CLOUD][obs[keys.POINT_LABELS] == 0]
    near = robot[np.linalg.norm(robot[:, :2] - ee[:2], axis=1) < 0.05]
    assert len(near) > 0 and np.min(np.linalg.norm(near - ee, axis=1)) < 0.035
    # The EE is the fingertip centre: the lowest gripper points sit at its height.
    assert abs(near[:, 2].min() - ee[2]) < 0.015, (near[:, 2].min(), ee[2])


@pytest.mark.parametrize("env_id", ENV_IDS[:1])
def test_absolute_ee_targets_are_tracked_and_clipped(env_id, make_env):
    env = make_env(env_id)
    obs, _ = env.reset(seed=0)
    target = obs[keys.AGENT_POS][:7].copy()
    target[:3] += np.array([0.05, 0.05, -0.03], np.float32)
    for _ in range(30):
        obs, *_, info = env.step(np.r_[target, -1.0].astype(np.float32))
    np.testing.assert_allclose(obs[keys.AGENT_POS][:3], target[:3], atol=0.01)
    assert quat_angle(obs[keys.AGENT_POS][3:7], target[3:7]) < np.deg2rad(3)
    assert not info[keys.ACTION_CLIPPED]
    high = env.unwrapped.action_space.high
    _, *_, info = env.step(np.r_[high[:3] + 0.3, target[3:7], -1.0].astype(np.float32))
    assert info[keys.ACTION_CLIPPED]
    np.testing.assert_allclose(info[keys.EE_TARGET][:3], high[:3], atol=1e-6)


def test_rgb_points_and_generation_workspace(make_env):
    env = make_env("DemoGen/PickCube-v0", rgb=True, workspace="generation")
    obs, _ = env.reset(seed=0)
    assert obs[keys.POINT_CLOUD].shape == (512, 6)
    assert obs[keys.POINT_CLOUD][:, 3:].min() >= 0 and obs[keys.POINT_CLOUD][:, 3:].max() <= 1
    evaluation = task_class("DemoGen/PickCube-v0").evaluation.range_of("cube")
    outside = 0
    for s in range(20):
        _, info = env.reset(seed=s)
        xy = info[keys.OBJECT_POSES]["cube"][:2]
        outside += bool(np.any(xy < evaluation.low) or np.any(xy > evaluation.high))
    assert outside > 0


def test_bad_env_kwargs_are_explained():
    with pytest.raises(ValueError, match="workspace must be 'evaluation' or 'generation'"):
        gym.make("DemoGen/PickCube-v0", workspace="everywhere")
    with pytest.raises(TypeError, match="bad camera options"):
        gym.make("DemoGen/PickCube-v0", camera={"zoom": 2})


def test_mujoco_version_is_the_pinned_one():
    assert mujoco.__version__ == "3.3.0"


def _visible_bodies(env):
    """Bodies whose geoms the task camera sees, from MuJoCo's own segmentation render."""
    from demogen_gym.envs.mujoco_task_env import CAMERA_NAME

    renderer = mujoco.Renderer(env.model, env.camera.height, env.camera.width)
    try:
        renderer.enable_segmentation_rendering()
        renderer.update_scene(env.data, camera=CAMERA_NAME)
        geoms = np.unique(renderer.render()[..., 0])
    finally:
        renderer.close()
    return {env.model.body(int(env.model.geom_bodyid[g])).name for g in geoms if g >= 0}


def test_camera_sees_only_the_robot_parts_rigid_with_the_ee():
    from demogen_gym.envs.factory import make_task_env

    hidden = make_task_env("DemoGen/PickCube-v0")
    shown = make_task_env("DemoGen/PickCube-v0", show_arm=True)
    try:
        for env in (hidden, shown):
            env.reset(seed=0)
        arm = {"right_l4", "right_l5"}
        gripper = {"right_l6", "right_hand", "leftpad", "rightpad", "obj"}
        assert gripper <= _visible_bodies(hidden) and not arm & _visible_bodies(hidden)
        assert arm <= _visible_bodies(shown)
        # Hiding is for the camera only: the physics of the two envs is the same.
        action = np.array([0.05, 0.55, 0.1, *hidden.ee_pose()[3:7], 1.0], np.float32)
        for _ in range(10):
            hidden.step(action)
            shown.step(action)
        np.testing.assert_array_equal(hidden.data.qpos, shown.data.qpos)
    finally:
        hidden.close()
        shown.close()
