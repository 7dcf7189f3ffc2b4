"""Orientation extension (#14.1): yaw limits, widened yaw ranges, reset checks without ranges."""

import gymnasium as gym
import numpy as np
import pytest

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.data import keys
from demogen_gym.exceptions import WorkspaceError
from demogen_gym.geometry.pose import quat_multiply, yaw_quat
from demogen_gym.geometry.workspace import ObjectRange, Workspace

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


def test_grid_covers_yaw_only_where_an_object_turns():
    from demogen_gym.generation.target_configurations import grid_targets, object_grid

    turned = WS.with_yaw({"a": (-0.8, 0.8)})
    grid = grid_targets(turned, 54)
    yaws_a = {round(turned.range_of("a").yaw_of(q), 6) for q in grid[:, 0, 3:]}
    yaws_b = {round(FIXED.yaw_of(q), 6) for q in grid[:, 1, 3:]}
    assert yaws_a == {-0.8, 0.0, 0.8} and yaws_b == {0.0}
    # Without yaw, object_grid is the evaluation grid at yaw 0, one pose per x-y cell.
    assert len(object_grid(turned.range_of("a"), 3)) == 9
    cells = object_grid(turned.range_of("a"), 3, yaw=True)
    assert len(cells) == 27 and np.allclose(cells[(1 * 3 + 2) * 3 + 0][:2], [0.0, 0.7])
    # A full turn leaves out its end, which is its start again.
    full = ObjectRange("c", (0, 0), (0.1, 0.1), 0.0, yaw=(-np.pi, np.pi))
    yaws = sorted({round(full.yaw_of(p[3:]), 6) for p in object_grid(full, 4, yaw=True)})
    assert np.allclose(yaws, [-np.pi, -np.pi / 2, 0.0, np.pi / 2])


def test_widen_yaw_from_the_config_in_degrees():
    from demogen_gym.exceptions import ConfigError
    from demogen_gym.generation.config_schema import validate_config
    from demogen_gym.generation.target_configurations import widen_yaw

    one = widen_yaw(WS, [-45, 45])  # one pair: every object that can turn
    assert np.allclose(one.range_of("a").yaw, np.radians([-45, 45])) and one.range_of("b").yaw == (0.0, 0.0)
    table = widen_yaw(WS, {"a": [0, 30]})
    assert np.allclose(table.range_of("a").yaw, np.radians([0, 30]))
    with pytest.raises(
        WorkspaceError, match=r"object_yaw: object 'a'.*exceeds.*\(yaw_limit as stored with src\.zarr\)"
    ):
        widen_yaw(WS, [-90, 90], "src.zarr")
    with pytest.raises(WorkspaceError, match="no object of \\['b'\\] can turn"):
        widen_yaw(Workspace((FIXED,)), [-10, 10])
    validate_config({"object_yaw": [-180, 180]})
    validate_config({"object_yaw": {"cube": [-30, 30]}})
    for bad in ([30, -30], [-200, 0], [0], {"cube": [1, 0]}, "wide"):
        with pytest.raises(ConfigError, match="object_yaw must be \\[lo, hi\\] degrees"):
            validate_config({"object_yaw": bad})


def test_generate_with_object_yaw_turns_the_targets_and_validation_replays_them(tmp_path):
    """generate.py's object_yaw: yawed targets, the widened range stored, replayed in the sim."""
    import zarr

    from demogen_gym.cli.generate import GenerateArgs, run_generation
    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.experts.collect import collect
    from demogen_gym.generation.dataset_io import workspace_from_dataset
    from demogen_gym.geometry.pose import quat_to_yaw
    from demogen_gym.learning.validation import validate_dataset

    src, out = tmp_path / "src.zarr", tmp_path / "gen.zarr"
    collect("DemoGen/PickCube-v0", 1, 0, src, progress=False)
    run_generation(GenerateArgs(str(src), 4, "grid", config={"object_yaw": [-40, 40]}), out, progress=False)
    yaws = np.degrees(quat_to_yaw(zarr.open(str(out), mode="r")[keys.META_TARGET_OBJECT_POSES][:, 0, 3:]))
    assert np.all(np.abs(yaws) <= 40 + 1e-6) and np.ptp(yaws) > 70  # the grid spans the yaw interval
    stored = workspace_from_dataset(load_dataset(out), "generation").range_of("cube")
    assert np.allclose(stored.yaw, np.radians([-40, 40]))
    report = validate_dataset(out, chamfer_every=0, progress=False)
    assert report["successes"] == 4
    with pytest.raises(WorkspaceError, match=r"no object of \['cube'\] can turn .*collected again"):
        # A source collected before its task had turnable objects stores yaw_limit = its yaw range.
        old = tmp_path / "old.zarr"
        collect("DemoGen/PickCube-v0", 1, 0, old, progress=False)
        root = zarr.open(str(old), mode="r+")
        spaces = dict(root.attrs[keys.ATTR_WORKSPACES])
        spaces["generation"] = [{k: v for k, v in o.items() if k != "yaw_limit"} for o in spaces["generation"]]
        root.attrs[keys.ATTR_WORKSPACES] = spaces
        run_generation(GenerateArgs(str(old), 2, config={"object_yaw": [-90, 90]}), tmp_path / "o.zarr", progress=False)


@pytest.mark.parametrize(
    ("env_id", "joint", "done", "undone"),
    [
        # FaucetOpen: success once the handle is turned open (its target turns with the faucet).
        ("DemoGen/FaucetOpen-v0", "knob_Joint_1", np.pi / 2, 0.0),
        # DrawerClose: success once the drawer is shut (the reset leaves it pulled out).
        ("DemoGen/DrawerClose-v0", "goal_slidey", 0.0, -0.15),
    ],
)
def test_turned_fixed_objects_keep_their_success_test(env_id, joint, done, undone):
    env = gym.make(env_id).unwrapped
    try:
        env.render_observations = False
        obj = env.workspace.objects[0]
        for yaw in (obj.yaw_limit[0], 0.0, obj.yaw_limit[1]):
            pose = obj.pose(*obj.center, yaw)
            _, info = env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {obj.name: pose}, keys.OPT_CHECK_RANGE: False})
            assert abs(obj.yaw_of(info[keys.OBJECT_POSES][obj.name][3:]) - yaw) < 1e-6
            mw = env._mw
            for value, expected in ((undone, False), (done, True)):
                qpos = mw.data.qpos.copy()
                qpos[mw.model.joint(joint).qposadr[0]] = value
                mw.set_state(qpos, mw.data.qvel * 0)
                assert env.task.is_success(mw, -1.0) is expected, (yaw, value)
    finally:
        env.close()


def test_robosuite_lift_places_a_cube_turned_out_of_its_range():
    pytest.importorskip("robosuite")
    pytest.importorskip("mink")
    env = gym.make("DemoGen/RobosuiteLift-v0").unwrapped
    try:
        env.render_observations = False
        cube = env.workspace.range_of("cube")
        assert cube.yaw == (0.0, 0.0) and cube.yaw_limit == (-np.pi, np.pi)  # headline range unchanged
        pose = cube.pose(*cube.center, np.radians(135))
        with pytest.raises(WorkspaceError, match="yaw"):
            env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": pose}})
        _, info = env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": pose}, keys.OPT_CHECK_RANGE: False})
        assert abs(cube.yaw_of(info[keys.OBJECT_POSES]["cube"][3:]) - np.radians(135)) < 1e-6
    finally:
        env.close()


def test_pick_cube_expert_turns_the_hand_with_the_cube():
    from demogen_gym.experts import make_expert
    from demogen_gym.experts.pick_cube import grasp_quat
    from demogen_gym.geometry.pose import TOP_DOWN_QUAT, quat_angle

    assert grasp_quat(np.array([1.0, 0, 0, 0])) == TOP_DOWN_QUAT
    # A cube at 100 deg is the cube at 10 deg: the hand turns 10 deg, not 100.
    assert abs(np.degrees(quat_angle(grasp_quat(yaw_quat(np.radians(100))), TOP_DOWN_QUAT)) - 10) < 1e-6
    env = gym.make("DemoGen/PickCube-v0")
    try:
        expert, limit, base = make_expert(env), env.spec.max_episode_steps, env.unwrapped
        base.render_observations = False  # the expert reads the privileged state only
        cube = base.workspace.range_of("cube")
        # The unturned hand lifts a turned cube too (the closing fingers square it), so what
        # is checked is the hand's turn when the fingers close: the cube's, folded into 45 deg
        # (the arm is still up to ~10 deg off then: the mocap weld overshoots the turn).
        for yaw, turn in ((40, 40), (100, 10), (-135, 45)):
            pose = cube.pose(*cube.center, np.radians(yaw))
            obs, info = base.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": pose}, keys.OPT_CHECK_RANGE: False})
            expert.reset()
            at_close = None
            for _ in range(limit):
                action = expert(obs)
                if at_close is None and action[7] > 0:
                    np.testing.assert_allclose(action[3:7], grasp_quat(pose[3:]), atol=1e-6)
                    at_close = float(np.degrees(quat_angle(base.ee_pose()[3:], TOP_DOWN_QUAT)))
                obs, _, terminated, _, info = base.step(action)
                if terminated:
                    break
            assert info[keys.IS_SUCCESS], yaw
            assert abs(at_close - turn) < 12.0, (yaw, at_close)
    finally:
        env.close()
