"""One EE-pose convention across MetaWorld's Sawyer, robosuite's Panda and the real-robot env.

The same absolute target quaternion must give the same gripper attitude in every backend's
world frame, read back from the simulator's own bodies: the EE frame's x axis is the
approach direction (wrist towards fingertips) and its y axis the fingers' closing axis, and
``agent_pos`` reports the pose that was commanded. Positions differ between backends only
because their tables stand at different heights (MetaWorld z = 0, robosuite z = 0.8).
"""

import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.envs.factory import make_task_env
from demogen_gym.envs.real_robot import RealRobotEnv, RGBDFrame, RobotState
from demogen_gym.geometry.pose import TOP_DOWN_QUAT, quat_angle, quat_multiply, quat_to_matrix, yaw_quat

ORI_TOL = np.deg2rad(1.0)
# The yawed attitude every backend is asked for: fingers down, turned 0.4 rad about world z.
TARGET_QUAT = quat_multiply(yaw_quat(0.4), TOP_DOWN_QUAT)
# MetaWorld's hand hangs from a mocap weld, which sags 3.8 mm under the arm's weight
# (measured at steady state, any yaw); the Panda's IK + PD tracking settles within 0.1 mm.
POS_TOL = {"metaworld": 5e-3, "robosuite": 2e-3}
# (env builder, reachable target position, finger bodies, wrist body) per simulator.
SIMS = {
    "metaworld": (lambda: make_task_env("DemoGen/PickCube-v0"), (0.0, 0.6, 0.15), ("leftpad", "rightpad"), "hand"),
    "robosuite": (
        lambda: _robosuite_env(),
        (0.0, 0.0, 1.0),
        ("gripper0_right_leftfinger", "gripper0_right_rightfinger"),
        "robot0_link7",
    ),
}


def _robosuite_env():
    pytest.importorskip("robosuite")
    pytest.importorskip("mink")
    from demogen_gym.envs.robosuite_env import RobosuiteLift, RobosuiteTaskEnv

    return RobosuiteTaskEnv(RobosuiteLift())


def _settle(env, target, steps=60):
    action = np.concatenate([target, [-1.0]]).astype(np.float32)
    for _ in range(steps):
        obs, *_ = env.step(action)
    return obs


def _gripper_axes_in_ee_frame(env, ee_quat, fingers, wrist):
    """Approach and finger axes measured from the simulator's bodies, expressed in the EE frame."""
    R = quat_to_matrix(ee_quat)
    ee = env.ee_pose()[:3]
    approach = ee - env.data.body(wrist).xpos
    across = env.data.body(fingers[0]).xpos - env.data.body(fingers[1]).xpos
    return R.T @ (approach / np.linalg.norm(approach)), R.T @ (across / np.linalg.norm(across))


@pytest.mark.parametrize("backend", sorted(SIMS))
def test_same_target_quaternion_means_the_same_gripper_attitude(backend):
    make, position, fingers, wrist = SIMS[backend]
    env = make()
    try:
        env.reset(seed=0)
        target = np.concatenate([position, TARGET_QUAT])
        obs = _settle(env, target)
        ee = obs[keys.AGENT_POS]
        assert np.linalg.norm(ee[:3] - target[:3]) < POS_TOL[backend]
        assert quat_angle(ee[3:7], TARGET_QUAT) < ORI_TOL
        approach, across = _gripper_axes_in_ee_frame(env, ee[3:7], fingers, wrist)
        # EE x = approach, EE y = closing axis (the two fingers are mirror images, so the
        # sign of "left minus right" is each robot's naming, not the convention).
        assert approach @ [1.0, 0.0, 0.0] > np.cos(ORI_TOL)
        assert abs(across @ [0.0, 1.0, 0.0]) > np.cos(ORI_TOL)
        # ... which in the world frame is: fingers pointing down, closing along yaw 0.4.
        R = quat_to_matrix(TARGET_QUAT)
        assert R[:, 0] @ [0.0, 0.0, -1.0] > np.cos(ORI_TOL)
        np.testing.assert_allclose(R[:, 1], [-np.sin(0.4), np.cos(0.4), 0.0], atol=1e-9)
    finally:
        env.close()


class SimArmDriver:
    """A :class:`~demogen_gym.envs.real_robot.RobotDriver` whose "arm" and "camera" are a sim task env.

    Stands in for hardware: the real env sees measured poses and depth frames exactly as a
    driver delivers them, and forwards targets unchanged.
    """

    def __init__(self, env):
        self.env = env
        self.sent = []
        self.env.reset(seed=0)

    def read_frame(self):
        obs = self.env._observe()
        return RGBDFrame(
            np.zeros((*obs[keys.DEPTH].shape, 3), np.uint8),
            obs[keys.DEPTH],
            self.env.camera_intrinsics,
            self.env.camera_extrinsics,
            0.05 * len(self.sent),  # the capture time advances with every target, as a camera's clock
        )

    def read_state(self):
        return RobotState(self.env.ee_pose(), self.env.gripper_opening())

    def send_target(self, ee_pose, gripper):
        self.sent.append(np.array(ee_pose))
        self.env.step(np.concatenate([ee_pose, [gripper]]).astype(np.float32))

    def stop(self):
        pass

    def reset(self):
        self.env.reset(seed=0)


@pytest.mark.parametrize("backend", sorted(SIMS))
def test_real_env_passes_the_convention_through_unchanged(backend):
    make, position, _, _ = SIMS[backend]
    sim = make()
    try:
        driver = SimArmDriver(sim)
        low = np.asarray(position) - 0.3
        high = np.asarray(position) + 0.3
        real = RealRobotEnv(
            driver,
            object_names=sim.object_names,
            safety_low=low,
            safety_high=high,
            image_size=(sim.camera.height, sim.camera.width),
        )
        real.reset(seed=0)
        target = np.concatenate([position, TARGET_QUAT])
        obs = _settle(real, target)
        # Targets go to the arm as given, and the EE pose comes back as measured: the real
        # env adds no frame change of its own, so a target means what it means in the sim.
        np.testing.assert_allclose(driver.sent[-1], target, atol=1e-6)
        np.testing.assert_allclose(obs[keys.AGENT_POS][:7], sim.ee_pose(), atol=1e-6)
        assert np.linalg.norm(obs[keys.AGENT_POS][:3] - target[:3]) < POS_TOL[backend]
        assert quat_angle(obs[keys.AGENT_POS][3:7], TARGET_QUAT) < ORI_TOL
        real.close()
    finally:
        sim.close()
