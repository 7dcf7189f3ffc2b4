"""Disturbance resistance (ADR): moving objects mid-episode in the real sims, and ADR generation."""

import importlib.util
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

from demogen_gym.cli.generate import GenerateArgs, run_generation
from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.exceptions import ConfigError, GenerationError, InvalidPoseError, UnknownObjectError, WorkspaceError
from demogen_gym.experts.collect import collect
from demogen_gym.generation import GenerationConfig, random_targets
from demogen_gym.generation.adr import AdrConfig, adr_config_from_table, disturbance_rows
from demogen_gym.generation.config_schema import validate_config
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset
from demogen_gym.generation.pipeline import generate_batch, parse_source
from demogen_gym.learning.validation import validate_dataset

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


# --- ADR generation -----------------------------------------------------------------


@pytest.fixture(scope="module")
def pick_source(tmp_path_factory):
    path = tmp_path_factory.mktemp("adr") / "pick_src.zarr"
    collect("DemoGen/PickCube-v0", episodes=1, seed=0, out=path, progress=False)
    return path


def _adr_demos(path, n, adr):
    ds = load_dataset(path)
    ws = workspace_from_dataset(ds)
    cfg = GenerationConfig(parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]), adr=replace(adr, workspace=ws))
    parsed = [parse_source(s, cfg) for s in sources_from_dataset(ds)]
    targets = random_targets(ws, n, 0)
    plain = list(generate_batch(parsed, targets, GenerationConfig(parse_threshold=cfg.parse_threshold)))
    return parsed[0], targets, plain, list(generate_batch(parsed, targets, cfg))


def test_disturbed_demo_shows_the_object_moved_from_its_frame_on(pick_source):
    adr = AdrConfig(disturbances=2, radius=0.05, hold_steps=4)
    parsed, targets, plain, demos = _adr_demos(pick_source, 4, adr)
    group = parsed.analysis.group
    src_xy = parsed.source.object_poses[0, :2]
    for target, base, demo in zip(targets, plain, demos, strict=True):
        rows = demo.disturbances
        assert rows.shape == (2, 9) and rows[0, 0] < rows[1, 0]
        np.testing.assert_array_equal(demo.target_poses, target)
        # Up to the first disturbance the demo is the plain one (the clouds up to the batched
        # synthesis' float32 rounding).
        f0 = int(rows[0, 0])
        np.testing.assert_array_equal(demo.actions[:f0], base.actions[:f0])
        np.testing.assert_allclose(demo.point_clouds[:f0], base.point_clouds[:f0], atol=1e-6)
        before = target[0]
        for f, obj, *pose in rows:
            f, pose = int(f), np.asarray(pose)
            assert obj == 0 and 0.025 - 1e-9 <= np.linalg.norm(pose[:2] - before[:2]) <= 0.05 + 1e-9
            np.testing.assert_allclose(pose[2:], before[2:])  # on the table, same orientation
            # The object's points are the source's moved to its pose before frame f, to its new
            # pose from frame f on (a pure translation here) ...
            for t, now in ((f - 1, before), (f, pose)):
                s = demo.source_frame[t]
                mine = group[s] == 1
                moved = demo.point_clouds[t][mine, :2] - parsed.source.point_clouds[s][mine, :2]
                np.testing.assert_allclose(moved, np.broadcast_to(now[:2] - src_xy, moved.shape), atol=1e-5)
            # ... and the EE holds still for hold_steps commands, then moves again.
            held = demo.actions[f - 1]
            for t in range(f, f + adr.hold_steps):
                np.testing.assert_array_equal(demo.actions[t], held)
            assert np.linalg.norm(demo.actions[f + adr.hold_steps, :3] - held[:3]) > 1e-4
            before = pose
        # The grasp is the skill adapted to the last pose: the EE closes where the plain demo
        # for that configuration closes, relative to the cube.
        close = int(np.flatnonzero(demo.actions[:, 7] > 0)[0])
        base_close = int(np.flatnonzero(base.actions[:, 7] > 0)[0])
        np.testing.assert_allclose(
            demo.actions[close, :3] - before[:3], base.actions[base_close, :3] - target[0, :3], atol=1e-5
        )
        steps = np.linalg.norm(np.diff(demo.actions[:, :3], axis=0), axis=1)
        assert steps.max() < 0.02  # no jump anywhere: every re-approach is a motion


def test_disturbed_demos_succeed_in_the_sim_only_with_the_moves(pick_source, tmp_path):
    out = tmp_path / "adr.zarr"
    cfg = {"adr": {"disturbances": 2, "radius": 0.05, "window": [0.05, 1.0], "hold_steps": 3}}
    run_generation(GenerateArgs(str(pick_source), 6, seed=0, config=cfg), out, progress=False)
    ds = load_dataset(out)
    rows = disturbance_rows(ds.meta, keys.META_DISTURBANCES)
    assert rows.shape == (12, 10)
    np.testing.assert_array_equal(rows[:, 0], np.repeat(np.arange(6), 2))
    report = validate_dataset(out, chamfer_every=0, progress=False)
    assert report["disturbed_episodes"] == 6 and report["successes"] == 6, report["per_episode"]
    # Without the moves the same actions grasp where the cube is not: the disturbances are real.
    env = gym.make("DemoGen/PickCube-v0", workspace="generation", terminate_on_success=False).unwrapped
    env.render_observations = False
    wins = 0
    try:
        for i in range(6):
            ep = ds.episode(i)
            target = ep.extras[keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]]
            env.reset(seed=i, options={keys.OPT_OBJECT_POSES: {"cube": target[0].tolist()}})
            wins += any(env.step(a)[4][keys.IS_SUCCESS] for a in ep.action)
    finally:
        env.close()
    assert wins <= 2, wins


@pytest.mark.parametrize(
    ("table", "says"),
    [
        ({"disturbances": 0}, "adr.disturbances must be a positive integer, got 0"),
        ({"radius": -0.1}, "adr.radius must be a number of metres in (0, 1), got -0.1"),
        ({"hold_steps": 1.5}, "adr.hold_steps must be a non-negative integer, got 1.5"),
        ({"window": [0.8, 0.2]}, "adr.window must be [lo, hi] with 0 <= lo < hi <= 1, got [0.8, 0.2]"),
        ({"disturbances": 2, "times": [10]}, "adr.times must be 2 increasing frame numbers >= 1"),
        ({"times": [5], "window": [0.1, 0.5]}, "either times or window"),
        ({"radius": 0.05, "spots": 5}, "unknown adr keys ['spots']"),
    ],
)
def test_adr_table_errors_name_the_key_and_value(table, says):
    with pytest.raises(ConfigError) as caught:
        validate_config({"adr": table})
    assert says in str(caught.value) and "\n" not in str(caught.value)


def test_times_outside_the_reach_are_refused(pick_source):
    adr = adr_config_from_table({"disturbances": 1, "times": [500]})
    with pytest.raises(GenerationError, match=r"adr.times\[0\] = 500 is outside the reach"):
        _adr_demos(pick_source, 1, adr)


def test_reapproach_from_below_rises_before_it_moves_over():
    from demogen_gym.generation.adr import _reapproach

    held = np.array([0.1, 0.5, 0.02, 0, 1, 0, 0, -1.0])
    goal = np.array([0.14, 0.47, 0.08, 0, 1, 0, 0, -1.0])
    path = _reapproach(held, goal, speed=0.01)
    low = path[:, 2] < goal[2] - 1e-6
    assert low.any()
    np.testing.assert_allclose(path[low, :2], np.broadcast_to(held[:2], (low.sum(), 2)))  # straight up
    full = np.vstack([held, path, goal])
    assert np.linalg.norm(np.diff(full[:, :3], axis=0), axis=1).max() <= 0.01 + 1e-9
    assert not np.allclose(path[-1, :3], goal[:3]) and (path[:, 7] == -1.0).all()
    # From above the goal, one straight interpolation.
    above = _reapproach(goal, held * [1, 1, 0, 1, 1, 1, 1, 1] + [0, 0, 0.05, 0, 0, 0, 0, 0], speed=0.01)
    steps = np.diff(above[:, :3], axis=0)
    np.testing.assert_allclose(steps, np.broadcast_to(steps[0], steps.shape), atol=1e-12)


def test_span_skill_takes_the_object_out_of_the_closed_gripper_and_grasps_again(pick_source):
    # Frame 45 of the PickCube source's demo is past its grasp (the gripper closes ~frame 30):
    # only span "skill" may disturb there, and the demo then lets go, rises and grasps again.
    adr = AdrConfig(disturbances=1, radius=0.05, hold_steps=3, times=(45,), span="skill")
    parsed, targets, plain, demos = _adr_demos(pick_source, 3, adr)
    for target, base, demo in zip(targets, plain, demos, strict=True):
        (f, _, *pose) = demo.disturbances[0]
        f = int(f)
        held = demo.actions[f - 1]
        assert held[7] > 0, "the disturbance must find the gripper closed"
        np.testing.assert_array_equal(demo.actions[:f], base.actions[:f])
        for t in range(f, f + adr.hold_steps):  # holds, still closed
            np.testing.assert_array_equal(demo.actions[t], held)
        after = demo.actions[f + adr.hold_steps :]
        first_close = int(np.flatnonzero(after[:, 7] > 0)[0])
        assert first_close > 0 and (after[:first_close, 7] < 0).all()  # open from the first re-approach command
        # From the grasp height it rises straight up before it moves over.
        top = int(np.flatnonzero(after[:first_close, 2] >= after[:first_close, 2].max() - 1e-6)[0])
        assert after[top, 2] > held[2] + 1e-3
        np.testing.assert_allclose(after[:top, :2], np.broadcast_to(held[:2], (top, 2)), atol=1e-9)
        # The new grasp is the skill adapted to the displaced cube.
        base_close = int(np.flatnonzero(base.actions[:, 7] > 0)[0])
        np.testing.assert_allclose(
            after[first_close, :3] - np.asarray(pose)[:3], base.actions[base_close, :3] - target[0, :3], atol=1e-5
        )
    with pytest.raises(GenerationError, match=r"adr.times\[0\] = 45 is outside the reach"):
        _adr_demos(pick_source, 1, replace(adr, span="reach"))


def test_span_skill_demos_succeed_in_the_sim(pick_source, tmp_path):
    out = tmp_path / "adr_skill.zarr"
    cfg = {"adr": {"disturbances": 1, "radius": 0.05, "times": [50], "hold_steps": 3, "span": "skill"}}
    run_generation(GenerateArgs(str(pick_source), 4, seed=0, config=cfg), out, progress=False)
    ds = load_dataset(out)
    rows = disturbance_rows(ds.meta, keys.META_DISTURBANCES)
    assert all(ds.episode(i).action[int(rows[i, 1]) - 1, 7] > 0 for i in range(4))  # each out of the gripper
    report = validate_dataset(out, chamfer_every=0, progress=False)
    assert report["disturbed_episodes"] == 4 and report["successes"] == 4, report["per_episode"]


def test_bad_span_is_one_line():
    with pytest.raises(ConfigError) as caught:
        validate_config({"adr": {"span": "lift"}})
    assert str(caught.value) == "adr.span must be one of ['reach', 'skill'], got 'lift'"
