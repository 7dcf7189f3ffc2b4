"""Orientation extension (#14.1): yaw limits, widened yaw ranges, reset checks without ranges."""

import gymnasium as gym
import numpy as np
import pytest

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym import keys
from demogen_gym.exceptions import WorkspaceError
from demogen_gym.pose import quat_multiply, yaw_quat
from demogen_gym.workspace import ObjectRange, Workspace

TURNABLE = ObjectRange("a", (0.0, 0.6), (0.2, 0.2), 0.02, radius=0.05, yaw_limit=(-1.0, 1.0))
FIXED = ObjectRange("b", (0.3, 0.6), (0.1, 0.1), 0.02, radius=0.05)
WS = Workspace((TURNABLE, FIXED))


def test_yaw_limit_defaults_to_yaw_and_survives_the_stored_form():
    assert FIXED.yaw_limit == (0.0, 0.0)
    assert Workspace.from_list(WS.to_list()) == WS
    # Datasets written before yaw_limit existed read back with the limit = the range.
    old = [{k: v for k, v in o.items() if k != "yaw_limit"} for o in WS.to_list()]
    assert Workspace.from_list(old).objects[1].yaw_limit == (0.0, 0.0)
    with pytest.raises(ValueError, match="outside its yaw_limit"):
        ObjectRange("c", (0, 0), (0.1, 0.1), 0.0, yaw=(-0.5, 0.5), yaw_limit=(-0.2, 0.2))


def test_with_yaw_widens_within_the_limit_only():
    wide = WS.with_yaw({"a": (-0.8, 0.8)})
    assert wide.range_of("a").yaw == (-0.8, 0.8) and wide.range_of("b") == FIXED
    rng = np.random.default_rng(0)
    yaws = [wide.range_of("a").yaw_of(wide.sample(rng)["a"][3:]) for _ in range(200)]
    assert -0.8 <= min(yaws) < -0.6 and 0.6 < max(yaws) <= 0.8
    with pytest.raises(WorkspaceError, match=r"object 'b': yaw interval \[-5\.7, 5\.7\] deg exceeds .* \[0\.0, 0\.0\]"):
        WS.with_yaw({"b": (-0.1, 0.1)})
    with pytest.raises(WorkspaceError, match="reversed"):
        WS.with_yaw({"a": (0.5, -0.5)})


def test_check_range_false_keeps_only_the_physical_checks():
    far_and_turned = {"a": [0.5, 0.9, 0.02, *yaw_quat(0.9)]}
    with pytest.raises(WorkspaceError, match="x = 0.5000 is outside the allowed range"):
        WS.validate(far_and_turned)
    out = WS.validate(far_and_turned, check_range=False)
    np.testing.assert_allclose(out["a"][:3], [0.5, 0.9, 0.02])
    with pytest.raises(WorkspaceError, match=r"yaw = 1\.2000 rad is outside the range the object can turn"):
        WS.validate({"a": [0.0, 0.6, 0.02, *yaw_quat(1.2)]}, check_range=False)
    with pytest.raises(WorkspaceError, match="resting height"):
        WS.validate({"a": [0.5, 0.9, 0.1, 1, 0, 0, 0]}, check_range=False)
    with pytest.raises(WorkspaceError, match="overlap"):
        WS.validate({"a": [0.3, 0.6, 0.02, 1, 0, 0, 0], "b": [0.3, 0.62, 0.02, 1, 0, 0, 0]}, check_range=False)


def test_env_reset_with_check_range_false_places_a_turned_cube_out_of_range():
    env = gym.make("DemoGen/PickCube-v0").unwrapped
    try:
        env.render_observations = False
        q = quat_multiply(yaw_quat(np.radians(135)), [1, 0, 0, 0])
        pose = [0.3, 0.6, 0.02, *q]  # x = 0.3 is outside the 40 cm evaluation range, yaw 135 deg too
        with pytest.raises(WorkspaceError, match="outside the allowed range"):
            env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": pose}})
        _, info = env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": pose}, keys.OPT_CHECK_RANGE: False})
        placed = info[keys.OBJECT_POSES]["cube"]
        np.testing.assert_allclose(placed[:3], pose[:3], atol=1e-6)
        assert abs(abs(np.dot(placed[3:], q)) - 1) < 1e-6
        with pytest.raises(ValueError, match="check_range' must be True or False"):
            env.reset(seed=0, options={keys.OPT_CHECK_RANGE: "no"})
    finally:
        env.close()
