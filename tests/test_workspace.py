import numpy as np
import pytest

from demogen_gym.exceptions import UnknownObjectError, WorkspaceError
from demogen_gym.geometry.pose import yaw_quat
from demogen_gym.geometry.workspace import ObjectRange, Workspace

A = ObjectRange("a", (0.0, 0.6), (0.2, 0.2), 0.02, radius=0.05)
B = ObjectRange("b", (0.05, 0.6), (0.2, 0.2), 0.02, radius=0.05)
WS = Workspace((A, B))


def test_samples_stay_in_range_and_never_overlap():
    rng = np.random.default_rng(0)
    for _ in range(200):
        poses = WS.sample(rng)
        for name, rng_ in (("a", A), ("b", B)):
            p = poses[name]
            assert np.all(p[:2] >= rng_.low - 1e-9) and np.all(p[:2] <= rng_.high + 1e-9)
            assert p[2] == 0.02
        assert np.linalg.norm(poses["a"][:2] - poses["b"][:2]) >= 0.1


def test_fixed_objects_keep_their_pose():
    rng = np.random.default_rng(1)
    fixed = {"a": [-0.1, 0.5, 0.02, 1, 0, 0, 0]}
    poses = WS.sample(rng, fixed=fixed)
    np.testing.assert_allclose(poses["a"], fixed["a"])


def test_out_of_range_names_object_value_and_range():
    with pytest.raises(
        WorkspaceError, match=r"object 'a': x = 0\.3000 is outside the allowed range \[-0\.1000, 0\.1000\]"
    ):
        WS.validate({"a": [0.3, 0.6, 0.02, 1, 0, 0, 0]})
    with pytest.raises(WorkspaceError, match="resting height"):
        WS.validate({"a": [0.0, 0.6, 0.2, 1, 0, 0, 0]})
    with pytest.raises(WorkspaceError, match="yaw"):
        WS.validate({"a": [0.0, 0.6, 0.02, *yaw_quat(0.5)]})


def test_tilted_orientation_is_rejected():
    with pytest.raises(WorkspaceError, match="tilted"):
        WS.validate({"a": [0.0, 0.6, 0.02, 0.9238795, 0.3826834, 0, 0]})


def test_unknown_object_and_overlap():
    with pytest.raises(UnknownObjectError, match=r"unknown object 'c'.*\['a', 'b'\]"):
        WS.validate({"c": [0, 0.6, 0.02, 1, 0, 0, 0]})
    with pytest.raises(WorkspaceError, match="overlap"):
        WS.validate({"a": [0.0, 0.6, 0.02, 1, 0, 0, 0], "b": [0.02, 0.6, 0.02, 1, 0, 0, 0]})


def test_yaw_range_sampling():
    r = ObjectRange("r", (0, 0), (0.1, 0.1), 0.0, yaw=(-0.5, 0.5))
    rng = np.random.default_rng(0)
    yaws = [r.yaw_of(r.sample(rng)[3:]) for _ in range(100)]
    assert -0.5 <= min(yaws) < -0.3 and 0.3 < max(yaws) <= 0.5


def test_impossible_workspace_fails_clearly():
    tight = Workspace((ObjectRange("a", (0, 0), (0, 0), 0.0), ObjectRange("b", (0, 0), (0, 0), 0.0)), max_tries=5)
    with pytest.raises(WorkspaceError, match="no non-overlapping placement"):
        tight.sample(np.random.default_rng(0))


def test_validate_leaves_the_callers_pose_untouched():
    # The returned pose has a unit quaternion; the array passed in keeps what the caller wrote.
    pose = np.array([0.0, 0.7, 0.02, 2.0, 0.0, 0.0, 0.0])
    out = ObjectRange("cube", (0.0, 0.7), (0.2, 0.2), z=0.02).validate(pose)
    assert pose[3] == 2.0 and out[3] == 1.0
