"""The robosuite backend: IK, the Panda task envs, their conventions and the Lift expert."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.envs.factory import point_cloud_stack
from demogen_gym.geometry.camera import backproject
from demogen_gym.geometry.pose import TOP_DOWN_QUAT, matrix_to_quat, quat_angle, quat_conjugate, quat_multiply, yaw_quat
from tests.conftest import check_env_without_warnings

pytest.importorskip("robosuite")
pytest.importorskip("mink")

from demogen_gym.envs.ik import PoseIK  # noqa: E402
from demogen_gym.envs.robosuite_env import (  # noqa: E402
    EE_FROM_SITE_QUAT,
    INFO_IK_ERROR,
    INFO_IK_ORIENTATION_ERROR,
    INFO_IK_REACHED,
    NUT_TABLE_TOP,
    RobosuiteLift,
    RobosuiteNutAssembly,
    RobosuiteStack,
    RobosuiteTaskEnv,
    register_robosuite_envs,
)
from demogen_gym.experts.robosuite_lift import RobosuiteLiftExpert  # noqa: E402
from demogen_gym.experts.robosuite_nut_assembly import RobosuiteNutAssemblyExpert  # noqa: E402
from demogen_gym.experts.robosuite_stack import RobosuiteStackExpert  # noqa: E402

# The grip site pointing down (the IK works on the site; the env's EE frame is turned from it).
SITE_TOP_DOWN = quat_multiply(TOP_DOWN_QUAT, quat_conjugate(EE_FROM_SITE_QUAT))
POS_TOL = 2e-3
ORI_TOL = np.deg2rad(1.0)


@pytest.fixture(scope="module")
def lift():
    env = RobosuiteTaskEnv(RobosuiteLift(), labels=True)
    yield env
    env.close()


def test_check_env_unwrapped_and_through_point_cloud_stack(lift):
    check_env_without_warnings(lift)
    crop = lift.task.crop
    wrapped = point_cloud_stack(lift, num_points=256, crop=(crop.low, crop.high))
    check_env_without_warnings(wrapped)
    obs, info = wrapped.reset(seed=0)
    assert obs[keys.POINT_CLOUD].shape == (256, 3) and obs[keys.POINT_CLOUD].dtype == np.float32
    assert np.all(obs[keys.POINT_CLOUD][:, 2] >= crop.low[2] - 1e-5)
    assert obs[keys.AGENT_POS].shape == (8,) and obs[keys.AGENT_POS].dtype == np.float32
    assert sorted(info[keys.OBJECT_POSES]) == ["cube"] and not info[keys.IS_SUCCESS]
    assert {INFO_IK_ERROR, INFO_IK_ORIENTATION_ERROR, INFO_IK_REACHED} <= set(info)


def test_depth_camera_sees_the_cube_where_it_is(lift):
    obs, info = lift.reset(seed=1)
    points = backproject(obs[keys.DEPTH], lift.camera_intrinsics, lift.camera_extrinsics)
    cube_points = points[obs[keys.SEGMENTATION].reshape(-1) == 1]
    cube = info[keys.OBJECT_POSES]["cube"][:3]
    assert len(cube_points) > 20
    # Every labelled point lies on the 4 cm cube's surface (within a pixel's slack).
    assert np.all(np.abs(cube_points - cube).max(axis=1) < 0.02 + 3e-3)
    table = points[(obs[keys.SEGMENTATION].reshape(-1) == 0) & (np.abs(points[:, :2]).max(axis=1) < 0.3)]
    assert abs(np.median(table[:, 2]) - 0.8) < 1e-3


def _fk_pose(model, qpos, ik):
    """EE pose of ``qpos`` computed from scratch, independently of the solver's own data."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    site = data.site(ik.frame)
    return np.concatenate([site.xpos, matrix_to_quat(site.xmat.reshape(3, 3))])


def test_ik_reaches_reachable_targets_and_reports_unreachable_ones(lift):
    lift.reset(seed=0)
    ik = lift.ik
    rng = np.random.default_rng(0)
    for _ in range(10):
        quat = quat_multiply(yaw_quat(rng.uniform(-0.8, 0.8)), SITE_TOP_DOWN)
        target = np.concatenate([rng.uniform([-0.2, -0.25, 0.83], [0.2, 0.25, 1.1]), quat])
        result = ik.solve(lift.data, target)
        assert result.reached, (target, result)
        qpos = lift.data.qpos.copy()
        qpos[ik.qpos_addresses] = result.joint_targets
        pose = _fk_pose(lift.model, qpos, ik)
        assert np.linalg.norm(pose[:3] - target[:3]) < POS_TOL
        assert quat_angle(pose[3:], target[3:]) < ORI_TOL
        lo, hi = lift.model.jnt_range[[lift.model.joint(j).id for j in ik.joints]].T
        assert np.all((result.joint_targets >= lo) & (result.joint_targets <= hi))
    far = ik.solve(lift.data, np.concatenate([[2.0, 0.0, 1.0], SITE_TOP_DOWN]))
    assert not far.reached and far.position_error > 1.0
    assert far.iterations == ik.max_iterations


def test_ik_moves_only_the_controlled_joints():
    xml = """<mujoco><worldbody><body name="l1"><joint name="j1" axis="0 0 1" range="-170 170"/>
      <geom type="capsule" size=".02" fromto="0 0 0 .3 0 0"/><body name="l2" pos=".3 0 0">
      <joint name="j2" axis="0 0 1" range="-170 170"/><geom type="capsule" size=".02" fromto="0 0 0 .3 0 0"/>
      <body name="l3" pos=".3 0 0"><joint name="j3" axis="0 0 1" range="-170 170"/>
      <geom type="capsule" size=".02" fromto="0 0 0 .1 0 0"/><body name="tip" pos=".1 0 0"/>
      </body></body></body></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    data.qpos[:] = [0.3, 0.4, 0.5]
    ik = PoseIK(model, "tip", "body", ["j1", "j2"], orientation_cost=0.0)
    result = ik.solve(data, [0.2, 0.4, 0.0, 1.0, 0.0, 0.0, 0.0])
    assert result.reached and result.position_error < 1e-3
    qpos = np.array([*result.joint_targets, 0.5])
    check = mujoco.MjData(model)
    check.qpos[:] = qpos
    mujoco.mj_kinematics(model, check)
    np.testing.assert_allclose(check.body("tip").xpos, [0.2, 0.4, 0.0], atol=1e-3)
    with pytest.raises(ValueError, match="no joint named 'nope'"):
        PoseIK(model, "tip", "body", ["nope"])


def test_commanded_target_is_reached_in_the_world_frame(lift):
    obs, _ = lift.reset(seed=0)
    # agent_pos is the EE frame's world pose, w-first quaternion: the grip site turned by
    # EE_FROM_SITE_QUAT, computed here from the simulator's site matrix.
    site = lift.data.site("gripper0_right_grip_site")
    np.testing.assert_allclose(obs[keys.AGENT_POS][:3], site.xpos, atol=1e-6)
    site_quat = matrix_to_quat(site.xmat.reshape(3, 3))
    assert quat_angle(obs[keys.AGENT_POS][3:7], quat_multiply(site_quat, EE_FROM_SITE_QUAT)) < 1e-5
    assert obs[keys.AGENT_POS][3] >= 0.0
    quat = quat_multiply(yaw_quat(0.5), TOP_DOWN_QUAT)
    target = np.concatenate([obs[keys.AGENT_POS][:3] + [0.08, -0.1, -0.12], quat])
    action = np.concatenate([target, [-1.0]]).astype(np.float32)
    for _ in range(30):
        obs, _, _, _, info = lift.step(action)
    assert info[INFO_IK_REACHED] and info[INFO_IK_ERROR] < 1e-3
    ee = obs[keys.AGENT_POS]
    assert np.linalg.norm(ee[:3] - target[:3]) < POS_TOL
    assert quat_angle(ee[3:7], target[3:]) < ORI_TOL
    assert ee[7] > 0.95  # commanded open
    # TOP_DOWN_QUAT means what it means on MetaWorld's Sawyer: fingers pointing down (the
    # site's z axis), closing along world y.
    lift.step(np.concatenate([target[:3], TOP_DOWN_QUAT, [-1.0]]))
    for _ in range(20):
        obs, *_ = lift.step(np.concatenate([target[:3], TOP_DOWN_QUAT, [-1.0]]))
    assert quat_angle(obs[keys.AGENT_POS][3:7], TOP_DOWN_QUAT) < ORI_TOL
    approach = lift.data.site("gripper0_right_grip_site").xmat.reshape(3, 3)[:, 2]
    assert approach @ np.array([0.0, 0.0, -1.0]) > np.cos(ORI_TOL)
    fingers = lift.data.body("gripper0_right_leftfinger").xpos - lift.data.body("gripper0_right_rightfinger").xpos
    assert abs(fingers[1]) / np.linalg.norm(fingers) > 0.999


def test_unreachable_action_is_reported(lift):
    lift.reset(seed=0)
    # Inside the action box (so not clipped) but pointing the gripper straight up at the
    # table edge: the Panda cannot get there.
    up = quat_multiply([0.0, 1.0, 0.0, 0.0], TOP_DOWN_QUAT)
    _, _, _, _, info = lift.step(np.array([0.35, 0.35, 0.8, *up, -1.0], np.float32))
    assert not info[keys.ACTION_CLIPPED]
    assert not info[INFO_IK_REACHED] and info[INFO_IK_ORIENTATION_ERROR] > ORI_TOL
    _, _, _, _, info = lift.step(np.array([3.0, 0.0, 1.0, *TOP_DOWN_QUAT, -1.0], np.float32))
    assert info[keys.ACTION_CLIPPED]


def test_object_poses_round_trip_and_bad_options_are_named(lift):
    _, info = lift.reset(seed=3)
    poses = {k: v.tolist() for k, v in info[keys.OBJECT_POSES].items()}
    _, again = lift.reset(seed=99, options={keys.OPT_OBJECT_POSES: poses})
    for name, pose in poses.items():
        np.testing.assert_allclose(again[keys.OBJECT_POSES][name], pose, atol=1e-6)
    _, other = lift.reset(seed=4)
    assert not np.allclose(other[keys.OBJECT_POSES]["cube"], poses["cube"])
    with pytest.raises(ValueError, match=r"unknown object 'teapot'"):
        lift.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"teapot": [0, 0, 0.82, 1, 0, 0, 0]}})
    with pytest.raises(ValueError, match=r"object 'cube': x = .* outside the allowed range"):
        lift.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": [0.5, 0, 0.82, 1, 0, 0, 0]}})


def test_reset_is_deterministic(lift):
    runs = []
    for _ in range(2):
        obs, _ = lift.reset(seed=5)
        obs2, *_ = lift.step(np.concatenate([obs[keys.AGENT_POS][:7], [1.0]]))
        runs.append((obs, obs2))
    for a, b in zip(runs[0], runs[1], strict=True):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


def _run_expert(env, expert, seeds, workspace):
    """Expert rollouts without rendering (the expert reads privileged state only)."""
    env.render_observations = False
    try:
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            expert.reset()
            for _ in range(env.task.max_episode_steps):
                obs, _, terminated, _, info = env.step(expert(obs))
                if terminated:
                    break
            assert info[keys.IS_SUCCESS], (workspace, seed)
    finally:
        env.render_observations = True


def test_lift_expert_succeeds(lift):
    _run_expert(lift, RobosuiteLiftExpert(lift), range(3), "evaluation")


def test_stack_env_places_both_cubes_and_its_expert_succeeds():
    env = RobosuiteTaskEnv(RobosuiteStack(), labels=True)
    try:
        check_env_without_warnings(env)
        obs, info = env.reset(seed=0)
        assert sorted(info[keys.OBJECT_POSES]) == ["cube_a", "cube_b"]
        assert set(np.unique(obs[keys.SEGMENTATION])) == {0, 1, 2}
        poses = {k: v.tolist() for k, v in info[keys.OBJECT_POSES].items()}
        _, again = env.reset(seed=1, options={keys.OPT_OBJECT_POSES: poses})
        for name, pose in poses.items():
            np.testing.assert_allclose(again[keys.OBJECT_POSES][name], pose, atol=1e-6)
        assert not again[keys.IS_SUCCESS]
        _run_expert(env, RobosuiteStackExpert(env), range(2), "evaluation")
    finally:
        env.close()


def test_nut_assembly_moves_the_world_fixed_peg_and_its_expert_threads_the_nut():
    env = RobosuiteTaskEnv(RobosuiteNutAssembly(), labels=True)
    try:
        check_env_without_warnings(env)
        obs, info = env.reset(seed=0)
        assert sorted(info[keys.OBJECT_POSES]) == ["nut", "peg"]
        assert set(np.unique(obs[keys.SEGMENTATION])) == {0, 1, 2}
        poses = {k: v.tolist() for k, v in info[keys.OBJECT_POSES].items()}
        poses["peg"][:2] = [0.10, -0.05]  # the peg has no joint: placed through the model
        poses["nut"] = RobosuiteNutAssembly.evaluation.objects[0].pose(-0.05, 0.12, 0.3).tolist()
        _, again = env.reset(seed=1, options={keys.OPT_OBJECT_POSES: poses})
        for name, pose in poses.items():
            np.testing.assert_allclose(again[keys.OBJECT_POSES][name], pose, atol=1e-6)
        # The depth camera sees the peg where it was put: its points are above the table
        # top around the commanded axis (the peg is 3.2 cm square).
        view = env._observe()
        pts = backproject(view[keys.DEPTH], env.camera_intrinsics, env.camera_extrinsics)
        seg = view[keys.SEGMENTATION].reshape(-1)
        peg = pts.reshape(-1, 3)[seg == 2]
        assert len(peg) > 20
        assert np.all(np.abs(peg[:, :2] - [0.10, -0.05]) < 0.017 + 0.004)
        assert peg[:, 2].min() > NUT_TABLE_TOP - 1e-3
        # robosuite's round peg is gone from the scene.
        assert env.data.body("peg2").xpos[2] < 0.0
        assert not again[keys.IS_SUCCESS]
        _run_expert(env, RobosuiteNutAssemblyExpert(env), range(3), "evaluation")
    finally:
        env.close()


def test_registration_is_idempotent_and_makes_the_wrapped_env():
    register_robosuite_envs()
    register_robosuite_envs()
    spec = gym.spec("DemoGen/RobosuiteLift-v0")
    assert spec.max_episode_steps == RobosuiteLift.max_episode_steps
    assert "DemoGen/RobosuiteStack-v0" in gym.registry
    assert "DemoGen/RobosuiteNutAssembly-v0" in gym.registry
    nut = gym.make("DemoGen/RobosuiteNutAssembly-v0", num_points=128, point_labels=True)
    try:
        check_env_without_warnings(nut)
        obs, _ = nut.reset(seed=0)
        assert obs[keys.POINT_CLOUD].shape == (128, 3) and set(np.unique(obs[keys.POINT_LABELS])) <= {0, 1, 2}
    finally:
        nut.close()
    env = gym.make("DemoGen/RobosuiteLift-v0", num_points=128, point_labels=True)
    try:
        obs, _ = env.reset(seed=0)
        assert obs[keys.POINT_CLOUD].shape == (128, 3) and obs[keys.POINT_LABELS].max() == 1
        assert isinstance(env.unwrapped, RobosuiteTaskEnv)
    finally:
        env.close()
