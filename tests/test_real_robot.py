"""RealRobotEnv through ReplayDriver: the sim's recorded episode played back as a real robot."""

import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, load_dataset
from demogen_gym.envs.factory import make_task_env, point_cloud_stack
from demogen_gym.envs.object_labels import check_boxes, labels_from_boxes, labels_from_masks
from demogen_gym.envs.real_robot import (
    INFO_DRIVER_ERROR,
    MAX_DEPTH,
    OPT_BOXES,
    OPT_MASKS,
    REAL_ROBOT_ENV_ID,
    DriverError,
    RealRobotEnv,
    RobotState,
    SafetyError,
    make_real_robot_env,
    register_real_robot_env,
)
from demogen_gym.envs.replay_driver import ReplayDriver, load_recording
from demogen_gym.envs.robot_driver import RGBDFrame, agent_pos_of, checked_depth, sanitise_depth
from demogen_gym.envs.spaces import action_space, observation_space
from demogen_gym.exceptions import DatasetError, InvalidPoseError, MissingKeyError, UnknownObjectError
from demogen_gym.experts.collect import record_episode
from demogen_gym.experts.sim_recording import record_sim_episode
from demogen_gym.geometry.pointcloud import Bounds
from tests.conftest import check_env_without_warnings

ENV_ID = "DemoGen/PickCube-v0"
SEED = 0


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = record_sim_episode(ENV_ID, SEED, tmp_path_factory.mktemp("rec") / "pick_cube.npz")
    return load_recording(path)


@pytest.fixture(scope="module")
def sim_clouds(recording):
    """The sim env's own point-cloud observations along the recorded episode (no DBSCAN)."""
    env = point_cloud_stack(
        make_task_env(ENV_ID, rgb=True, labels=True), 1024, recording.env_kwargs()["crop"], dbscan=False
    )
    try:
        obs, _ = env.reset(seed=SEED)
        out = [obs]
        for action in recording.actions:
            obs, *_ = env.step(action)
            out.append(obs)
    finally:
        env.close()
    return out


def _masks(recording):
    return {name: recording.first_segmentation == k for k, name in enumerate(recording.object_names, start=1)}


def _cube_box(recording, margin=0.005):
    # The cube (4 cm, any yaw) fits in a square of its half-diagonal; the box starts above
    # the table top (z = 0) so that no table point gets the label.
    x, y, z = recording.object_poses[0, 0, :3]
    r = 0.02 * np.sqrt(2) + margin
    return {"cube": ([x - r, y - r, 0.004], [x + r, y + r, z + 0.02 + margin])}


def _real(recording, driver=None, **kwargs):
    kw = {k: v for k, v in recording.env_kwargs().items() if k != "crop"}
    return RealRobotEnv(driver or ReplayDriver(recording), **kw, **kwargs)


def test_check_env_unwrapped_wrapped_and_registered(recording):
    env = _real(recording, boxes=_cube_box(recording), rgb=True)
    check_env_without_warnings(env)
    wrapped = make_real_robot_env(ReplayDriver(recording), **recording.env_kwargs(), boxes=_cube_box(recording))
    check_env_without_warnings(wrapped)
    obs, _ = wrapped.reset(seed=0)
    assert obs[keys.POINT_CLOUD].shape == (1024, 3) and obs[keys.POINT_LABELS].shape == (1024,)
    register_real_robot_env()
    register_real_robot_env()  # idempotent
    made = gym.make(REAL_ROBOT_ENV_ID, driver=ReplayDriver(recording), **recording.env_kwargs(), labels=False)
    check_env_without_warnings(made)
    # The spaces are the sim task env's: same keys, dtypes and bounds (agent_pos, depth, rgb, labels).
    sim = make_task_env(ENV_ID, rgb=True, labels=True)
    try:
        for key, space in sim.observation_space.spaces.items():
            assert env.observation_space[key] == space, key
        assert env.action_space == sim.action_space  # the recording's workspace is the sim's reachable box
    finally:
        sim.close()


def test_replay_reproduces_the_recorded_episode(recording):
    driver = ReplayDriver(recording)
    success = lambda frame, state: bool(recording.is_success[driver.index])  # noqa: E731
    env = _real(recording, driver=driver, rgb=True, labels=True, success_fn=success)
    obs, info = env.reset(seed=0, options={OPT_MASKS: _masks(recording)})
    assert not info[keys.IS_SUCCESS] and info[keys.OBJECT_POSES] == {}
    np.testing.assert_array_equal(obs[keys.SEGMENTATION], recording.first_segmentation)
    for t, action in enumerate(recording.actions):
        np.testing.assert_array_equal(obs[keys.DEPTH], recording.depth[t])
        np.testing.assert_array_equal(obs[keys.RGB], recording.rgb[t])
        # The pose convention is one: what the driver reports is agent_pos, bit for bit, and
        # equals what the sim itself observed.
        np.testing.assert_array_equal(obs[keys.AGENT_POS][:7], recording.ee_pose[t].astype(np.float32))
        np.testing.assert_array_equal(obs[keys.AGENT_POS], recording.agent_pos[t])
        obs, reward, terminated, truncated, info = env.step(action)
        assert not truncated and terminated == (t == recording.num_steps - 1)
        if t > 0:
            assert not obs[keys.SEGMENTATION].any()  # labels exist for the first frame only
    assert info[keys.IS_SUCCESS] and reward == 1.0
    np.testing.assert_array_equal(obs[keys.AGENT_POS], recording.agent_pos[-1])
    # What the driver was sent is the action: position and gripper as given, quaternion normalised.
    sent = driver.sent_targets
    assert sent.shape == (recording.num_steps, 8)
    np.testing.assert_array_equal(sent[:, :3], recording.actions[:, :3])
    np.testing.assert_array_equal(sent[:, 7], recording.actions[:, 7])
    np.testing.assert_allclose(sent[:, 3:7], recording.actions[:, 3:7], atol=1e-6)


def test_point_clouds_equal_the_sim_envs(recording, sim_clouds):
    env = point_cloud_stack(
        _real(recording, rgb=True, masks_fn=lambda frame: _masks(recording)),
        1024,
        recording.env_kwargs()["crop"],
        dbscan=False,
    )
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[keys.POINT_LABELS], sim_clouds[0][keys.POINT_LABELS])
    assert (obs[keys.POINT_LABELS] == 1).sum() >= 10
    for t, action in enumerate(recording.actions):
        np.testing.assert_array_equal(obs[keys.POINT_CLOUD], sim_clouds[t][keys.POINT_CLOUD])
        np.testing.assert_array_equal(obs[keys.AGENT_POS], sim_clouds[t][keys.AGENT_POS])
        obs, *_ = env.step(action)
    np.testing.assert_array_equal(obs[keys.POINT_CLOUD], sim_clouds[-1][keys.POINT_CLOUD])


def test_boxes_label_the_first_frame_like_the_sim(recording, sim_clouds):
    for env in (
        _real(recording, rgb=True, boxes=_cube_box(recording)),
        _real(recording, rgb=True, labels=True),  # boxes given at reset instead
    ):
        stack = point_cloud_stack(env, 1024, recording.env_kwargs()["crop"], dbscan=False)
        obs, _ = stack.reset(seed=0, options=None if env.boxes else {OPT_BOXES: _cube_box(recording)})
        np.testing.assert_array_equal(obs[keys.POINT_LABELS], sim_clouds[0][keys.POINT_LABELS])
    # A box beside the cube labels nothing of it.
    x0, y0, z0 = recording.object_poses[0, 0, :3]
    obs, _ = _real(recording, labels=True).reset(
        options={OPT_BOXES: {"cube": ([x0 + 0.1, y0, 0.004], [x0 + 0.15, y0 + 0.05, 0.05])}}
    )
    assert not obs[keys.SEGMENTATION][recording.first_segmentation == 1].any()


def test_out_of_workspace_targets_are_refused_and_nothing_is_sent(recording):
    driver = ReplayDriver(recording)
    env = _real(recording, driver=driver, max_translation=0.05)
    obs, _ = env.reset(seed=0)
    hold = np.r_[obs[keys.AGENT_POS][:7], -1.0].astype(np.float32)
    high = env.action_space.high
    for axis, value in ((0, high[0] + 0.01), (2, env.action_space.low[2] - 0.001)):
        bad = hold.copy()
        bad[axis] = value
        with pytest.raises(SafetyError, match=rf"{'xyz'[axis]} = .* outside the safety box low \[.*nothing was sent"):
            env.step(bad)
    far = hold.copy()
    far[1] += 0.08  # inside the box, but farther than max_translation from the EE
    with pytest.raises(SafetyError, match=r"0\.0800 m from the measured EE .* max_translation = 0\.05"):
        env.step(far)
    with pytest.raises(InvalidPoseError, match="non-finite"):
        env.step(np.r_[np.nan, hold[1:]])
    assert driver.sent_targets.shape == (0, 8) and driver.index == 0 and driver.stop_calls == 0
    # A refused target does not end the episode; a valid one is sent as given.
    env.step(hold)
    np.testing.assert_allclose(driver.sent_targets[0], hold, atol=1e-6)


class _CameraDropsOut(ReplayDriver):
    """A driver whose camera stops delivering frames at one step (what a loose USB cable does)."""

    def __init__(self, recording, fail_at):
        super().__init__(recording)
        self.fail_at = fail_at

    def read_frame(self):
        if self.index == self.fail_at:
            raise DriverError("camera disconnected")
        return super().read_frame()


def test_driver_error_stops_the_robot_and_truncates(recording):
    driver = _CameraDropsOut(recording, fail_at=5)
    env = _real(recording, driver=driver)
    obs, info = env.reset(seed=0, options={keys.OPT_OBJECT_POSES: recording.initial_object_poses()})
    for t in range(4):
        last, *_ = env.step(recording.actions[t])
    obs, reward, terminated, truncated, info = env.step(recording.actions[4])
    assert truncated and not terminated and reward == 0.0 and driver.stop_calls == 1
    assert info[INFO_DRIVER_ERROR] == "DriverError: camera disconnected" and not info[keys.IS_SUCCESS]
    for key in obs:  # the last observation read, not a made-up one
        np.testing.assert_array_equal(obs[key], last[key])
    with pytest.raises(ResetNeeded):
        env.step(recording.actions[5])
    assert len(driver.sent_targets) == 5
    # Running past the end of the replay is a driver error too; a reset starts over.
    driver.fail_at = None
    env.reset(seed=0)
    for action in recording.actions:
        env.step(action)
    *_, truncated, info = env.step(recording.actions[-1])
    assert truncated and "replay of pick_cube.npz ended" in info[INFO_DRIVER_ERROR] and driver.stop_calls == 2


def test_any_other_failure_stops_the_robot_and_propagates(recording):
    driver = ReplayDriver(recording)

    def crashing_estimator(frame, state):
        if driver.index == 3:
            raise KeyboardInterrupt  # the operator's Ctrl-C lands wherever the loop is
        return recording.initial_object_poses()

    env = _real(recording, driver=driver, pose_fn=crashing_estimator)
    _, info = env.reset(seed=0)
    assert sorted(info[keys.OBJECT_POSES]) == ["cube"]
    env.step(recording.actions[0])
    env.step(recording.actions[1])
    with pytest.raises(KeyboardInterrupt):
        env.step(recording.actions[2])
    assert driver.stop_calls == 1
    with pytest.raises(ResetNeeded):
        env.step(recording.actions[3])
    env.close()
    env.close()
    assert driver.stop_calls == 2  # close stops the robot, once


class _Reports(ReplayDriver):
    """A driver that reports the recorded state through a transformation (how drivers get it wrong)."""

    def __init__(self, recording, ee=None, depth=None):
        super().__init__(recording)
        self.ee, self.depth = ee, depth

    def read_state(self):
        state = super().read_state()
        return RobotState(self.ee(state.ee_pose) if self.ee else state.ee_pose, state.gripper_opening)

    def read_frame(self):
        frame = super().read_frame()
        if self.depth is None:
            return frame
        return type(frame)(frame.rgb, self.depth(frame.depth), frame.intrinsics, frame.extrinsics, frame.timestamp)


def test_driver_data_is_checked_against_the_convention(recording):
    # -q is the same rotation as q: agent_pos carries the canonical one (w >= 0).
    env = _real(recording, driver=_Reports(recording, ee=lambda p: np.r_[p[:3], -p[3:]]))
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[keys.AGENT_POS], recording.agent_pos[0])
    # Sensor holes (0, NaN) become "no surface"; they are not points at the camera centre.
    holes = _Reports(recording, depth=lambda d: np.where(np.arange(d.size).reshape(d.shape) % 7 == 0, 0.0, d))
    obs, _ = _real(recording, driver=holes).reset(seed=0)
    assert obs[keys.DEPTH].min() > 0 and (obs[keys.DEPTH] == MAX_DEPTH).sum() > recording.depth.shape[1] ** 2 / 7
    for driver, match in (
        (_Reports(recording, ee=lambda p: np.r_[p[:3] * 1000, p[3:]]), "millimetres"),
        (_Reports(recording, ee=lambda p: np.r_[p[:3], p[4:], p[3]] * 2), "norm"),
        (_Reports(recording, depth=lambda d: (d * 1000).astype(np.uint16)), "float metres"),
        (_Reports(recording, depth=lambda d: d * 1000), "not millimetres"),
        (_Reports(recording, depth=lambda d: d[:, :-1]), r"image_size \(width, height\)"),
    ):
        env = _real(recording, driver=driver)
        with pytest.raises(DriverError, match=match):
            env.reset(seed=0)
        assert driver.stop_calls == 1


def test_bad_labels_and_options_are_named(recording):
    env = _real(recording, labels=True)
    with pytest.raises(ValueError, match="no masks_fn or boxes"):
        env.reset(seed=0)
    with pytest.raises(UnknownObjectError, match="unknown object 'teapot'"):
        env.reset(options={OPT_MASKS: {**_masks(recording), "teapot": recording.first_segmentation == 1}})
    with pytest.raises(ValueError, match=r"masks: missing for objects \['cube'\]"):
        env.reset(options={OPT_MASKS: {}})
    with pytest.raises(ValueError, match=r"mask of 'cube' is \(4, 4\), expected"):
        env.reset(options={OPT_MASKS: {"cube": np.ones((4, 4), bool)}})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"colour": "red"})
    with pytest.raises(ValueError, match="built without labels"):
        _real(recording).reset(options={OPT_MASKS: _masks(recording)})
    with pytest.raises(ValueError, match="either masks_fn or boxes"):
        _real(recording, masks_fn=_masks, boxes=_cube_box(recording))


def test_driver_strings_build_the_driver(recording):
    register_real_robot_env()
    kwargs = {**recording.env_kwargs(), "driver_kwargs": {"recording": str(recording.path)}, "labels": False}
    env = gym.make(REAL_ROBOT_ENV_ID, driver="demogen_gym.envs.replay_driver:ReplayDriver", **kwargs)
    assert isinstance(env.unwrapped.driver, ReplayDriver)
    with pytest.raises(ValueError, match="cannot load driver factory 'demogen_gym:NoSuchDriver'"):
        make_real_robot_env("demogen_gym:NoSuchDriver", **kwargs)
    with pytest.raises(ValueError, match="'module:factory'"):
        make_real_robot_env("ReplayDriver", **kwargs)
    with pytest.raises(ValueError, match="only used with a 'module:factory'"):
        make_real_robot_env(ReplayDriver(recording), **kwargs)
    with pytest.raises(TypeError, match=r"not a RobotDriver: it lacks \['read_frame'"):
        RealRobotEnv(object(), **{k: v for k, v in recording.env_kwargs().items() if k != "crop"})


def test_the_real_env_has_the_sim_envs_spaces(recording):
    sim = make_task_env(ENV_ID, rgb=True, labels=True)
    try:
        real = _real(recording, boxes=_cube_box(recording), rgb=True)
        width, height = recording.image_size
        assert real.observation_space == sim.observation_space == observation_space(height, width, True, 1)
        assert real.action_space == sim.action_space == action_space(real.safety_box.low, real.safety_box.high)
    finally:
        sim.close()


def test_the_safety_box_keeps_its_deprecated_names(recording):
    kw = {k: v for k, v in recording.env_kwargs().items() if k not in ("crop", "safety_low", "safety_high")}
    low, high = recording.env_kwargs()["safety_low"], recording.env_kwargs()["safety_high"]
    with pytest.warns(DeprecationWarning) as caught:
        old = RealRobotEnv(ReplayDriver(recording), workspace_low=low, workspace_high=high, **kw)
    assert sorted(str(w.message) for w in caught) == [
        "workspace_high is deprecated, use safety_high",
        "workspace_low is deprecated, use safety_low",
    ]
    assert old.safety_box == Bounds(low, high) and old.action_space == _real(recording).action_space
    with pytest.warns(DeprecationWarning, match="use safety_box"):
        assert old.workspace == old.safety_box
    with pytest.raises(TypeError, match="not both"):
        RealRobotEnv(ReplayDriver(recording), safety_low=low, workspace_low=low, safety_high=high, **kw)
    with pytest.raises(TypeError, match=r"needs \['safety_high'\]"):
        RealRobotEnv(ReplayDriver(recording), safety_low=low, **kw)


def test_labels_from_masks_and_boxes_alone():
    names = ("cube", "plate")
    a = np.zeros((2, 3), bool)
    a[0, :2] = True
    b = np.zeros((2, 3), bool)
    b[0, 1:] = True
    np.testing.assert_array_equal(labels_from_masks({"cube": a, "plate": b}, names, (3, 2)), [[1, 2, 2], [0, 0, 0]])
    with pytest.raises(UnknownObjectError, match="masks: unknown object 'cup'"):
        labels_from_masks({"cube": a, "plate": b, "cup": a}, names, (3, 2))
    with pytest.raises(ValueError, match=r"boxes: missing for objects \['plate'\]"):
        check_boxes({"cube": ([0, 0, 0], [1, 1, 1])}, names)
    with pytest.raises(ValueError, match="box of 'cube' must be a Bounds"):
        check_boxes({"cube": [0, 0, 0], "plate": ([0, 0, 0], [1, 1, 1])}, names)
    # A camera at the origin looking down +z: the 2 x 2 image sees four points at z = 1.
    K = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    boxes = check_boxes({"cube": ([-1, -1, 0.5], [0, 0, 1.5]), "plate": ([0, 0, 0.5], [1, 1, 1.5])}, names)
    labels = labels_from_boxes(np.ones((2, 2), np.float32), K, np.eye(4), boxes, names)
    np.testing.assert_array_equal(labels, [[1, 0], [0, 2]])


def test_driver_reports_are_held_to_the_convention_alone():
    pose = np.array([0.1, 0.5, 0.2, -1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(agent_pos_of(RobotState(pose, 1.02)), np.float32([0.1, 0.5, 0.2, 1, 0, 0, 0, 1]))
    with pytest.raises(DriverError, match="norm 2.0000, not 1"):
        agent_pos_of(RobotState(pose * 2, 0.5))
    with pytest.raises(DriverError, match="millimetres"):
        agent_pos_of(RobotState(np.r_[100.0, 500.0, 200.0, pose[3:]], 0.5))
    np.testing.assert_array_equal(sanitise_depth([[0.0, np.nan], [np.inf, 0.5]]), [[MAX_DEPTH] * 2, [MAX_DEPTH, 0.5]])
    K, T = np.eye(3), np.eye(4)
    holes = RGBDFrame(np.zeros((1, 2, 3), np.uint8), np.full((1, 2), np.nan, np.float32), K, T, 0.0)
    with pytest.raises(DriverError, match="no valid pixel"):
        checked_depth(holes, RobotState(pose, 0.5), (2, 1), K, T)
    moved = RGBDFrame(holes.rgb, np.ones((1, 2), np.float32), K, 2 * T, 0.0)
    with pytest.raises(DriverError, match="camera must stay fixed"):
        checked_depth(moved, RobotState(pose, 0.5), (2, 1), K, T)


def test_the_split_modules_are_the_ones_re_exported():
    from demogen_gym.envs import object_labels, real_robot, robot_driver

    assert real_robot.RobotDriver is robot_driver.RobotDriver and real_robot.RGBDFrame is robot_driver.RGBDFrame
    assert real_robot.ObjectBoxes is object_labels.ObjectBoxes
    assert all(hasattr(real_robot, name) for name in real_robot.__all__)


def test_collection_runs_unchanged_on_the_real_env(recording, sim_clouds, tmp_path):
    # Everything JSON-serialisable, so the dataset records how to rebuild the env.
    kwargs = {
        **recording.env_kwargs(),
        "driver": "demogen_gym.envs.replay_driver:ReplayDriver",
        "driver_kwargs": {"recording": str(recording.path)},
        "boxes": {k: [list(map(float, lo)), list(map(float, hi))] for k, (lo, hi) in _cube_box(recording).items()},
        "rgb": True,
        "dbscan": False,
    }
    register_real_robot_env()
    env = gym.make(REAL_ROBOT_ENV_ID, max_episode_steps=recording.num_steps, **kwargs)
    actions = iter(recording.actions)  # the expert's recorded actions, as the policy
    poses = {k: v.tolist() for k, v in recording.initial_object_poses().items()}
    episode, success = record_episode(env, lambda obs: next(actions), SEED, options={keys.OPT_OBJECT_POSES: poses})
    assert not success  # without a success_fn the operator judges
    np.testing.assert_array_equal(episode.action, recording.actions)
    np.testing.assert_array_equal(episode.agent_pos, recording.agent_pos[:-1])
    np.testing.assert_array_equal(episode.point_cloud, np.stack([o[keys.POINT_CLOUD] for o in sim_clouds[:-1]]))
    np.testing.assert_array_equal(episode.first_frame_labels, sim_clouds[0][keys.POINT_LABELS])
    np.testing.assert_allclose(episode.initial_object_poses, recording.object_poses[0])
    base = env.unwrapped
    info = DatasetInfo(
        env_id=REAL_ROBOT_ENV_ID,
        env_kwargs={k: list(v) if isinstance(v, tuple) else v for k, v in kwargs.items()},
        object_names=base.object_names,
        camera_intrinsics=base.camera_intrinsics,
        camera_extrinsics=base.camera_extrinsics,
        camera_resolution=base.image_size,
    )
    writer = DemoWriter.create(tmp_path / "real.zarr", info)
    writer.append(episode)
    stored = load_dataset(tmp_path / "real.zarr").episode(0)
    np.testing.assert_array_equal(stored.point_cloud, episode.point_cloud)
    np.testing.assert_array_equal(stored.action, episode.action)


def test_recording_files(recording, tmp_path):
    assert recording.env_id == ENV_ID and recording.seed == SEED and recording.object_names == ("cube",)
    assert recording.is_success[-1] and not recording.is_success[:-1].any()
    assert recording.depth.dtype == np.float32 and recording.rgb.dtype == np.uint8
    assert os.path.getsize(recording.path) < 4_000_000
    assert sorted(os.listdir(recording.path.parent)) == ["pick_cube.npz"]  # the temporary file is gone
    with pytest.raises(ValueError, match="read-only"):
        recording.depth[0, 0, 0] = 0.0
    # The episode ends lifted: the EE pose is the sim's EE (fingertips), above the cube's start.
    assert recording.ee_pose[-1, 2] > recording.object_poses[0, 0, 2] + 0.03
    with pytest.raises(DatasetError, match="no such recording"):
        load_recording(tmp_path / "nope.npz")
    with np.load(recording.path) as npz:
        arrays = {k: npz[k] for k in npz.files if k != "actions"}
    np.savez(tmp_path / "partial.npz", **arrays)
    with pytest.raises(MissingKeyError, match="no 'actions'"):
        load_recording(tmp_path / "partial.npz")


class _FrameFault(ReplayDriver):
    """A camera that delivers one bad frame at one step: all-NaN depth, or depth far behind the workspace."""

    def __init__(self, recording, fail_at, kind):
        super().__init__(recording)
        self.fail_at, self.kind, self.reads = fail_at, kind, 0

    def read_frame(self):
        frame = super().read_frame()
        self.reads += 1
        if self.reads == self.fail_at:
            import dataclasses

            depth = np.full_like(frame.depth, np.nan) if self.kind == "nan" else np.full_like(frame.depth, 0.05)
            frame = dataclasses.replace(frame, depth=depth)
        return frame


@pytest.mark.parametrize("kind", ["nan", "empty-crop"])
def test_a_fault_in_any_layer_of_the_stack_stops_the_robot_and_ends_the_episode(recording, kind):
    """An all-NaN frame (the camera) or a cloud the crop empties (a wrapper's RuntimeError) mid-episode."""
    driver = _FrameFault(recording, fail_at=None, kind=kind)
    env = make_real_robot_env(driver, **recording.env_kwargs(), boxes=_cube_box(recording), dbscan=False)
    env.reset(seed=0, options={keys.OPT_OBJECT_POSES: recording.initial_object_poses()})
    driver.fail_at = driver.reads + 4  # the frame read by the 4th step
    for t in range(3):
        last, *_ = env.step(recording.actions[t])
    obs, reward, terminated, truncated, info = env.step(recording.actions[3])
    assert truncated and not terminated and reward == 0.0 and driver.stop_calls == 1, info
    assert INFO_DRIVER_ERROR in info and info[INFO_DRIVER_ERROR]
    for key in obs:  # the last good observation
        np.testing.assert_array_equal(obs[key], last[key])
    sent = len(driver.sent_targets)
    with pytest.raises(ResetNeeded):
        env.step(recording.actions[4])
    assert len(driver.sent_targets) == sent  # no new target after the fault
    env.reset(seed=0)
    env.step(recording.actions[0])  # a reset starts a new episode


def test_sim_env_refuses_a_step_after_the_episode_terminated(make_env):
    from demogen_gym.experts import make_expert

    env = make_env("DemoGen/PickCube-v0")
    expert = make_expert(env, "DemoGen/PickCube-v0")
    obs, _ = env.reset(seed=0)
    expert.reset()
    for _ in range(300):
        obs, _, terminated, truncated, _ = env.step(expert(obs))
        if terminated or truncated:
            break
    assert terminated
    with pytest.raises(ResetNeeded):
        env.step(expert(obs))
    env.reset(seed=1)
    env.step(expert(env.reset(seed=1)[0]))


class _Clock(ReplayDriver):
    """A driver whose frame ``i`` of an episode (1 at reset) carries the timestamp ``stamp(i)`` and, from frame
    ``bad_at`` on, the depth ``depth(d)``."""

    def __init__(self, recording, stamp=None, depth=None, bad_at=3, restart=True):
        super().__init__(recording)
        self.stamp, self.depth, self.bad_at, self.restart, self.episodes = stamp, depth, bad_at, restart, 0

    def reset(self):
        super().reset()
        self.episodes += 1

    def read_frame(self):
        frame = super().read_frame()
        i = self.index + 1 if self.restart else 1000 * self.episodes + self.index + 1
        stamp = self.stamp(i) if self.stamp else frame.timestamp
        depth = frame.depth
        if self.depth is not None and self.index >= self.bad_at:
            depth = self.depth(depth)
        return RGBDFrame(frame.rgb, depth, frame.intrinsics, frame.extrinsics, stamp)


@pytest.mark.parametrize(
    ("stamp", "steps_ok", "match"),
    [
        (lambda i: 0.1 * min(i, 3), 7, "no new camera frame for 6 reads"),  # frozen after frame 3: 5 stale allowed
        (lambda i: 0.1 * i if i != 4 else 0.05, 2, "older than the last frame's"),  # the clock runs back
        (lambda i: 0.1 * i if i != 4 else float("nan"), 2, "finite capture time"),
    ],
    ids=["frozen", "backwards", "nan"],
)
def test_a_stale_backward_or_unstamped_frame_stops_the_robot(recording, stamp, steps_ok, match):
    driver = _Clock(recording, stamp=stamp)
    env = _real(recording, driver=driver)
    env.reset(seed=0)
    stale = []
    for t in range(steps_ok):
        *_, truncated, info = env.step(recording.actions[t])
        assert not truncated, info.get(INFO_DRIVER_ERROR)
        stale.append(info[keys.INFO_STALE_FRAMES])
    *_, truncated, info = env.step(recording.actions[steps_ok])
    assert truncated and match in info[INFO_DRIVER_ERROR] and driver.stop_calls == 1
    if steps_ok > 2:  # the frozen stream: each step said how many reads in a row brought nothing new
        assert stale == [0, 0, 1, 2, 3, 4, 5]


def test_a_reset_may_restart_the_drivers_clock(recording):
    driver = _Clock(recording, stamp=lambda i: 0.1 * i)  # every reset starts the clock at 0.1 s again
    env = _real(recording, driver=driver)
    for _ in range(2):
        env.reset(seed=0)
        for t in range(3):
            *_, truncated, info = env.step(recording.actions[t])
            assert not truncated and info[keys.INFO_STALE_FRAMES] == 0


@pytest.mark.parametrize(
    ("depth", "match"),
    [
        (
            lambda d: np.where(np.arange(d.size).reshape(d.shape) % 10 == 0, d, np.nan),
            "of its pixels (min_valid_depth = 20%)",
        ),
        (lambda d: d * 1000, "depth in millimetres"),
    ],
    ids=["mostly-nan", "millimetres"],
)
def test_depth_that_is_mostly_holes_or_in_millimetres_mid_episode_stops_the_robot(recording, depth, match):
    driver = _Clock(recording, depth=depth, bad_at=3)
    env = _real(recording, driver=driver, min_valid_depth=0.2)
    env.reset(seed=0)
    for t in range(2):
        *_, truncated, _ = env.step(recording.actions[t])
        assert not truncated
    *_, truncated, info = env.step(recording.actions[2])
    assert truncated and match in info[INFO_DRIVER_ERROR] and driver.stop_calls == 1
    with pytest.raises(ValueError, match="min_valid_depth must be a fraction"):
        _real(recording, min_valid_depth=1.5)
    with pytest.raises(ValueError, match="max_stale_frames must be a non-negative integer"):
        _real(recording, max_stale_frames=-1)
