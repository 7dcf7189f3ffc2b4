"""SimDriver: a live simulated task behind the driver protocol, closed loop through RealRobotEnv, and its faults."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import demogen_gym  # noqa: F401
from demogen_gym.envs.real_robot import make_real_robot_env
from demogen_gym.envs.robot_driver import RGBDFrame, RobotDriver, RobotState
from demogen_gym.envs.sim_driver import EDGE_JUMP_M, SensorFaults, SimDriver, noisy_depth
from demogen_gym.exceptions import ConfigError, DriverError
from demogen_gym.experts import make_expert


@pytest.mark.parametrize("env_id", ["DemoGen/PickCube-v0", "DemoGen/RobosuiteLift-v0"])
def test_the_scripted_expert_closes_the_loop_through_the_real_robot_env(env_id):
    driver = SimDriver(env_id, seed=3)
    try:
        assert isinstance(driver, RobotDriver)
        driver.reset()
        env = make_real_robot_env(driver, **driver.env_kwargs())
        # The operator's view (the simulator) moves the expert, as a person would see the scene;
        # the env only ever sees what the driver returns.
        expert = make_expert(driver.env, env_id)
        obs, _ = env.reset(seed=0)
        assert set(obs) == {"agent_pos", "point_cloud"} and obs["point_cloud"].shape == (1024, 3)
        success = False
        for _ in range(200):
            obs, _, terminated, truncated, info = env.step(expert(driver._obs))
            assert "fault" not in info or info["fault"] is None
            success = driver.benchmark_state()["is_success"]
            if success or terminated or truncated:
                break
        assert success
        frame, state = driver.read_frame(), driver.read_state()
        assert type(frame) is RGBDFrame and type(state) is RobotState  # nothing else crosses the protocol
        env.close()
    finally:
        driver.close()


def test_the_arranged_scene_is_the_next_reset_and_a_stopped_robot_takes_no_target():
    driver = SimDriver("DemoGen/PickCube-v0")
    try:
        with pytest.raises(DriverError, match="has not been reset"):
            driver.read_state()
        driver.arrange(7, {"cube": [0.05, 0.6, 0.02, 1, 0, 0, 0]})
        driver.reset()
        state = driver.benchmark_state()
        assert state["seed"] == 7 and np.allclose(state["object_poses"]["cube"][:2], [0.05, 0.6])
        driver.reset()
        assert driver.benchmark_state()["seed"] == 8  # the next seed, no arranged poses
        driver.stop()
        with pytest.raises(DriverError, match="stopped"):
            driver.send_target(driver.read_state().ee_pose, -1.0)
        driver.stop()  # safe to repeat
    finally:
        driver.close()


def _x_moves(faults, sends=6):
    """How far (m, along x) the EE has moved toward a target 5 cm away after each send."""
    driver = SimDriver("DemoGen/PickCube-v0", faults)
    try:
        driver.reset()
        start = driver.read_state().ee_pose.copy()
        target = start.copy()
        target[0] += 0.05
        moves = []
        for _ in range(sends):
            driver.send_target(target, -1.0)
            moves.append(float(driver.read_state().ee_pose[0] - start[0]))
        return np.array(moves), driver, target
    except BaseException:
        driver.close()
        raise


def test_latency_delays_every_target_by_its_periods_and_drops_repeat_frames():
    prompt, ref, _ = _x_moves(SensorFaults())
    ref.close()
    late, driver, target = _x_moves(SensorFaults(latency=3, drop=0.3, seed=1))
    try:
        assert np.abs(late[:3]).max() < 1.5e-3 and prompt[0] > 4e-3  # held for 3 periods; a prompt arm moves
        np.testing.assert_allclose(late[3:], prompt[:3], atol=2e-3)  # then the same motion, 3 periods late
        stamps = []
        for _ in range(200):
            driver.send_target(target, -1.0)
            stamps.append(driver.read_frame().timestamp)
        repeated = np.mean(np.diff(stamps) == 0)
        assert 0.2 < repeated < 0.4
    finally:
        driver.close()


def test_the_reported_camera_pose_is_off_by_exactly_the_calibration_error():
    clean = SimDriver("DemoGen/PickCube-v0")
    off = SimDriver("DemoGen/PickCube-v0", SensorFaults(extrinsic_mm=5.0, extrinsic_deg=1.0, seed=2))
    try:
        true, reported = clean.extrinsics, off.extrinsics
        error = np.linalg.inv(true) @ reported
        assert np.linalg.norm(error[:3, 3]) == pytest.approx(0.005, abs=1e-9)
        assert np.rad2deg(Rotation.from_matrix(error[:3, :3]).magnitude()) == pytest.approx(1.0, abs=1e-9)
        off.reset()
        assert np.array_equal(off.read_frame().extrinsics, reported)  # every frame carries the calibration
        np.testing.assert_array_equal(off.read_frame().depth, np.asarray(off._obs["depth"]))  # rendered true
    finally:
        clean.close()
        off.close()


def test_depth_noise_grows_with_the_square_of_the_depth_and_holes_and_flying_pixels_are_where_they_belong():
    rng = np.random.default_rng(0)
    depth = np.tile(np.linspace(0.5, 2.0, 200, dtype=np.float32), (200, 1))  # a slanted plane, 0.5 to 2 m
    noisy = noisy_depth(depth, SensorFaults(depth_noise=0.002), rng)
    near, far = (noisy - depth)[:, :20], (noisy - depth)[:, -20:]
    assert np.std(near) / np.std(far) == pytest.approx((0.57 / 1.93) ** 2, rel=0.15)
    assert np.std((noisy - depth) / depth**2) == pytest.approx(0.002, rel=0.05)
    holes = noisy_depth(depth, SensorFaults(missing=0.1), rng)
    assert np.mean(holes == 0) == pytest.approx(0.1, abs=0.01) and np.all(holes[holes > 0] == depth[holes > 0])
    step = np.full((100, 100), 1.5, np.float32)
    step[:, 50:] = 0.8  # an object's edge, 70 cm in front
    flown = noisy_depth(step, SensorFaults(flying=0.5), rng)
    changed = flown != step
    assert changed[:, [49, 50]].mean() == pytest.approx(0.5, abs=0.1) and not changed[:, :49].any()
    assert not changed[:, 51:].any() and np.all((flown[changed] > 0.8) & (flown[changed] < 1.5))
    assert EDGE_JUMP_M < 0.7


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"missing": 1.0}, "SensorFaults.missing must be a probability in"),
        ({"depth_noise": -0.01}, "SensorFaults.depth_noise must be a non-negative number"),
        ({"latency": 1.5}, "SensorFaults.latency must be a non-negative integer"),
        ({"drop": float("nan")}, "SensorFaults.drop must be a probability"),
    ],
)
def test_a_bad_fault_is_a_one_line_error(fault, message):
    with pytest.raises(ConfigError, match=message):
        SensorFaults(**fault)
