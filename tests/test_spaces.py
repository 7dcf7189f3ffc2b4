"""The shared space builders, action parsing and the typed privileged state."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from gymnasium import spaces

from demogen_gym.data import keys
from demogen_gym.envs.privileged_state import PrivilegedState
from demogen_gym.envs.registry import ENVS, backend_missing, ids_of_backend, resolve
from demogen_gym.envs.spaces import action_space, observation_space, parse_action
from demogen_gym.exceptions import InvalidPoseError
from demogen_gym.geometry.camera import MAX_DEPTH
from demogen_gym.geometry.pose import AGENT_POS_HIGH, AGENT_POS_LOW


def test_observation_space_has_what_was_asked() -> None:
    plain = observation_space(4, 6)
    assert set(plain) == {keys.AGENT_POS, keys.DEPTH}
    assert plain[keys.DEPTH].shape == (4, 6) and plain[keys.DEPTH].high.max() == np.float32(MAX_DEPTH)
    np.testing.assert_array_equal(plain[keys.AGENT_POS].low, AGENT_POS_LOW.astype(np.float32))
    np.testing.assert_array_equal(plain[keys.AGENT_POS].high, AGENT_POS_HIGH.astype(np.float32))
    full = observation_space(4, 6, rgb=True, num_labels=3)
    assert full[keys.RGB].shape == (4, 6, 3) and full[keys.RGB].dtype == np.uint8
    assert full[keys.SEGMENTATION].dtype == np.int32 and full[keys.SEGMENTATION].high.max() == 3


def test_action_space_bounds_the_position_only() -> None:
    space = action_space((-0.5, 0.4, 0.0), (0.5, 1.0, 0.5))
    assert isinstance(space, spaces.Box) and space.shape == (8,) and space.dtype == np.float32
    np.testing.assert_array_equal(space.low, np.float32([-0.5, 0.4, 0.0, -1, -1, -1, -1, -1]))
    np.testing.assert_array_equal(space.high, np.float32([0.5, 1.0, 0.5, 1, 1, 1, 1, 1]))


def test_parse_action_normalises_keeps_and_clips() -> None:
    target = parse_action([0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 2.0, -4.0])
    np.testing.assert_array_equal(target.position, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(target.quat, [0.0, 0.0, 0.0, 1.0])
    assert target.gripper == -1.0
    keep = parse_action(np.float32([0.1, 0.2, 0.3, 0, 0, 0, 0, 0.5]))
    previous = np.array([0.0, 1.0, 0.0, 0.0])
    assert keep.quat is None and keep.orientation(previous) is previous and keep.gripper == 0.5


@pytest.mark.parametrize("bad", [[0.0] * 7, [0.0] * 7 + [np.nan]])
def test_parse_action_names_a_bad_action(bad: list[float]) -> None:
    with pytest.raises(InvalidPoseError, match="action"):
        parse_action(bad)


def test_privileged_state_is_a_read_only_record_and_mapping() -> None:
    state = PrivilegedState({"cube": np.zeros(7)}, np.arange(7.0), 0.5)
    assert state.ee_pose is state[keys.STATE_EE_POSE] and state[keys.OBJECT_POSES] is state.object_poses
    assert dict(state).keys() == {keys.OBJECT_POSES, keys.STATE_EE_POSE, keys.STATE_GRIPPER_OPENING}
    with pytest.raises(KeyError, match="no field 'handle_pos'"):
        state[keys.STATE_HANDLE_POS]
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.gripper_opening = 1.0  # type: ignore[misc]


def test_every_state_field_is_named_by_its_data_key() -> None:
    arms = ids_of_backend("metaworld") + ids_of_backend("robosuite")
    installed = [e for e in arms if backend_missing(e) is None]  # the tasks whose records import here
    fields = {f.name for env_id in installed for f in dataclasses.fields(resolve(ENVS[env_id].task).state_type)}
    state_keys = {getattr(keys, name) for name in dir(keys) if name.startswith("STATE_")} | {keys.OBJECT_POSES}
    assert fields <= state_keys, sorted(fields - state_keys)
    assert {keys.STATE_HANDLE_POS, keys.STATE_RING_HANDLE, keys.STATE_GRIP_TOP} <= fields


@pytest.mark.parametrize("env_id", ["DemoGen/DrawerClose-v0", "DemoGen/RobosuiteLift-v0"])
def test_env_state_is_the_task_state_type(env_id: str) -> None:
    pytest.importorskip(ENVS[env_id].backend)
    from demogen_gym.envs.factory import make_task_env

    env = make_task_env(env_id, labels=True, rgb=True)
    try:
        env.reset(seed=0)
        state = env.privileged_state()
        assert type(state) is env.task.state_type
        np.testing.assert_array_equal(state.ee_pose, env.ee_pose())
        assert state.object_poses.keys() == set(env.object_names)
        cam = env.camera
        assert env.observation_space == observation_space(cam.height, cam.width, True, len(env.object_names))
        assert env.action_space == action_space(env.task.reach_low, env.task.reach_high)
    finally:
        env.close()
