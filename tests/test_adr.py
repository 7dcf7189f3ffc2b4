"""Disturbance resistance (ADR): moving objects mid-episode in the real sims, and ADR generation."""

import importlib.util

import numpy as np
import pytest

from demogen_gym import keys
from demogen_gym.exceptions import InvalidPoseError, UnknownObjectError, WorkspaceError

# (env id, object, x-y displacement): a free-jointed cube, two world-fixed bodies with jointed
# parts (the button box, the toaster with its lever), and robosuite's free-jointed cube.
MOVES = [
    ("DemoGen/PickCube-v0", "cube", (0.05, -0.04)),
    ("DemoGen/ButtonSmall-v0", "button", (0.05, -0.04)),
    ("DemoGen/HandlePress-v0", "toaster", (0.04, -0.03)),
    pytest.param(
        "DemoGen/RobosuiteLift-v0",
        "cube",
        (0.05, -0.04),
        marks=pytest.mark.skipif(importlib.util.find_spec("robosuite") is None, reason="robosuite not installed"),
    ),
]


def _hold(obs):
    """The action that keeps the EE where it is, gripper open."""
    return np.concatenate([obs[keys.AGENT_POS][:7], [-1.0]]).astype(np.float32)


def _object_centroid(obs):
    return obs[keys.POINT_CLOUD][obs[keys.POINT_LABELS] == 1].mean(axis=0)


@pytest.mark.parametrize(("env_id", "name", "shift"), MOVES)
def test_move_object_shows_the_object_at_its_new_place(env_id, name, shift, make_env):
    env = make_env(env_id, point_labels=True)
    obs, info = env.reset(seed=0)
    # Move towards the range's centre, so that the new pose is a valid reset pose too.
    centre = np.asarray(env.unwrapped.workspace.range_of(name).center)
    pose = info[keys.OBJECT_POSES][name]
    new = pose.copy()
    new[:2] += np.where(pose[:2] > centre, -1.0, 1.0) * np.abs(shift)
    before = _object_centroid(obs)
    env.unwrapped.move_object(name, new)
    obs, _, _, _, info = env.step(_hold(obs))
    np.testing.assert_allclose(info[keys.OBJECT_POSES][name][:2], new[:2], atol=1e-3)
    moved = _object_centroid(obs) - before
    np.testing.assert_allclose(moved[:2], new[:2] - pose[:2], atol=0.012)

    # The same cloud as an episode that starts there (same EE motion, same view of the object).
    fresh = make_env(env_id, point_labels=True)
    obs_f, _ = fresh.reset(seed=0, options={keys.OPT_OBJECT_POSES: {name: new}})
    obs_f, *_ = fresh.step(_hold(obs_f))
    np.testing.assert_allclose(_object_centroid(obs), _object_centroid(obs_f), atol=3e-3)

    # It stays there: velocities were zeroed, nothing flies off.
    for _ in range(5):
        obs, _, _, _, info = env.step(_hold(obs))
    np.testing.assert_allclose(info[keys.OBJECT_POSES][name][:3], new[:3], atol=2e-3)


def test_move_object_keeps_the_joints_of_a_fixed_object(make_env):
    env = make_env("DemoGen/ButtonSmall-v0")
    env.reset(seed=0)
    u = env.unwrapped
    button = u.model.body("button")
    j = int(u.model.jnt_qposadr[button.jntadr[0]])
    u.data.qpos[j] = -0.01  # pressed by 1 cm
    start = u.object_poses()["button"]
    new = start.copy()
    new[0] += 0.03
    u.move_object("button", new)
    assert u.data.qpos[j] == pytest.approx(-0.01)
    np.testing.assert_allclose(u.data.xpos[button.id] - u.data.xpos[u.model.body("box").id], [0, 0, -0.01], atol=0.2)
    np.testing.assert_allclose(u.object_poses()["button"], new, atol=1e-9)


@pytest.mark.parametrize(
    ("name", "pose", "error", "says"),
    [
        ("sphere", [0.0, 0.6, 0.02, 1, 0, 0, 0], UnknownObjectError, "'sphere'"),
        ("cube", [0.0, 0.6, 0.02, 1, 0, 0], InvalidPoseError, "7 finite numbers"),
        ("cube", [0.0, np.nan, 0.02, 1, 0, 0, 0], InvalidPoseError, "7 finite numbers"),
        ("cube", [0.0, 0.6, 0.02, 0, 0, 0, 0], InvalidPoseError, "zero norm"),
        ("cube", [2.0, 0.6, 0.02, 1, 0, 0, 0], WorkspaceError, "x = 2.0000 is off the table"),
        ("cube", [0.0, 0.6, -0.05, 1, 0, 0, 0], WorkspaceError, "z = -0.0500"),
    ],
)
def test_move_object_rejects_bad_input_in_one_line(name, pose, error, says, make_env):
    env = make_env("DemoGen/PickCube-v0")
    env.reset(seed=0)
    before = env.unwrapped.object_poses()["cube"]
    with pytest.raises(error) as caught:
        env.unwrapped.move_object(name, pose)
    assert says in str(caught.value) and "\n" not in str(caught.value)
    np.testing.assert_array_equal(env.unwrapped.object_poses()["cube"], before)
