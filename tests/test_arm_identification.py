"""Arm identification against an arm with a known response, and its use in synthesis.

The known arm observes its hand ``LAG`` steps behind its position targets and tilted, in the
world frame, in proportion to its target velocity (a hand that leans into its motion) — a
response the model's features can represent exactly. Fitted on random calibration
sequences, the model must predict new sequences, and a generated demo's proprio must be that
arm's real pose along the new actions: ground truth without a simulator.
"""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation import GenerationConfig, SourceDemo, generate_one
from demogen_gym.generation.arm_identification import (
    arm_features,
    fit_arm_model,
    load_arm_model,
    save_arm_model,
)
from demogen_gym.generation.config_schema import validate_config
from demogen_gym.generation.pipeline import parse_source
from demogen_gym.geometry.pose import pose_to_matrix, quat_angle

LAG = 3
LEAN = 5.0  # rad of tilt per m/step of target velocity (1 cm/step: 2.9 deg)
DOWN = np.array([0.0, 1.0, 0.0, 0.0])


def known_arm(pos, quat):
    """The arm's observed positions and orientations (w, x, y, z) for targets ``pos``, ``quat``."""
    n = len(pos)
    lagged = pos[np.maximum(np.arange(n) - LAG, 0)]
    velocity = pos - pos[np.maximum(np.arange(n) - 1, 0)]
    lean = LEAN * np.cross([0.0, 0.0, 1.0], velocity)  # tilt about the axis across the motion
    turned = Rotation.from_rotvec(lean) * Rotation.from_quat(quat[:, [1, 2, 3, 0]])
    q = turned.as_quat()[:, [3, 0, 1, 2]]
    return lagged, np.where(q[:, :1] < 0, -q, q)


def random_run(rng, n=60):
    """A calibration sequence: a smooth random walk of positions, the hand pointing down."""
    velocity = np.cumsum(rng.normal(0, 0.002, (n, 3)), axis=0)
    pos = np.array([0.0, 0.6, 0.2]) + np.cumsum(velocity, axis=0)
    quat = np.tile(DOWN, (n, 1))
    grip = (np.arange(n) > n // 2).astype(float)
    return pos, quat, grip


def calibrated(seed=0, runs=8, taps=8):
    rng = np.random.default_rng(seed)
    targets = [random_run(rng) for _ in range(runs)]
    observed = [known_arm(p, q) for p, q, _ in targets]
    return fit_arm_model(targets, observed, taps=taps, ridge=1e-9, env_id="Known/Arm-v0")


def test_the_model_recovers_a_known_arm_on_sequences_it_was_not_fitted_on():
    model = calibrated()
    assert model.residual_mm < 1e-3 and model.residual_deg < 1e-3
    rng = np.random.default_rng(1)
    for _ in range(3):
        pos, quat, grip = random_run(rng, 80)
        true_pos, true_quat = known_arm(pos, quat)
        pred_pos, pred_quat = model.predict(pos, quat, grip)
        assert np.abs(pred_pos - true_pos).max() < 1e-4
        assert np.degrees(quat_angle(pred_quat, true_quat)).max() < 0.01
        # The lean is real: the commanded orientation itself is degrees off.
        assert np.degrees(quat_angle(quat, true_quat)).max() > 1.0


def test_save_load_round_trip_and_bad_files_name_the_file(tmp_path):
    model = calibrated()
    path = save_arm_model(model, tmp_path / "arm.json")
    back = load_arm_model(path)
    pos, quat, grip = random_run(np.random.default_rng(2))
    for a, b in zip(model.predict(pos, quat, grip), back.predict(pos, quat, grip), strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.env_id == "Known/Arm-v0" and back.taps == model.taps
    with pytest.raises(ConfigError, match=r"missing\.json: arm model file not found"):
        load_arm_model(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"bad\.json: not an arm model JSON file"):
        load_arm_model(tmp_path / "bad.json")
    doc = json.loads(path.read_text())
    doc["weights"] = doc["weights"][:-1]
    (tmp_path / "short.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"short\.json: arm model arrays do not match taps=8"):
        load_arm_model(tmp_path / "short.json")
    doc = json.loads(path.read_text())
    doc["scale"][0] = float("nan")
    (tmp_path / "nan.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"nan\.json: arm model has non-finite"):
        load_arm_model(tmp_path / "nan.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ConfigError, match=r"other\.json: not an arm model"):
        load_arm_model(tmp_path / "other.json")


def test_fitting_refuses_too_few_frames_and_mismatched_runs():
    rng = np.random.default_rng(0)
    run = random_run(rng, 10)
    with pytest.raises(ConfigError, match="10 frames for 46 features"):
        fit_arm_model([run], [known_arm(run[0], run[1])], taps=8)
    with pytest.raises(ConfigError, match="matching target and observation runs"):
        fit_arm_model([run], [], taps=8)
    with pytest.raises(ConfigError, match="differ in length"):
        p, q = known_arm(run[0], run[1])
        fit_arm_model([run], [(p[:-1], q[:-1])], taps=8)
    assert arm_features(run[0], run[1], run[2], 8).shape == (10, 6 * 8 - 2)


def make_source():
    """A one-object pick whose proprio is the known arm's, with a rigid blob of hand points."""
    rng = np.random.default_rng(0)
    cube = np.array([0.1, 0.6, 0.02])
    motion = np.linspace([-0.1, 0.5, 0.3], cube + [0, 0, 0.08], 30)
    skill = np.concatenate([np.linspace(cube + [0, 0, 0.08], cube, 10), np.linspace(cube, cube + [0, 0, 0.15], 20)])
    pos = np.concatenate([motion, skill])
    t_len = len(pos)
    quat = np.tile(DOWN, (t_len, 1))
    grip = np.where(np.arange(t_len) >= 40, 1.0, -1.0)[:, None]
    actions = np.concatenate([pos, quat, grip], 1)
    seen_pos, seen_quat = known_arm(pos, quat)
    agent = np.concatenate([seen_pos, seen_quat, (grip < 0).astype(float)], 1)
    cube_pts = cube + rng.uniform(-0.02, 0.02, (40, 3))
    hand_local = rng.normal(0, 0.01, (40, 3)) + [0.0, 0.0, 0.07]
    frames = pose_to_matrix(agent[:, :7])
    hand = np.einsum("tij,nj->tni", frames[:, :3, :3], hand_local) + frames[:, None, :3, 3]
    clouds = np.stack([np.concatenate([cube_pts, hand[t]]) for t in range(t_len)]).astype(np.float32)
    labels = np.concatenate([np.ones(40, np.int32), np.zeros(40, np.int32)])
    pose = np.array([[*cube, 1.0, 0.0, 0.0, 0.0]])
    return SourceDemo(actions, agent, clouds, labels, pose, ("cube",)), hand_local


def test_generated_proprio_is_the_known_arms_pose_along_the_new_actions_and_the_hand_follows_it():
    source, hand_local = make_source()
    target = source.object_poses.copy()
    target[0, :2] += (0.15, -0.08)
    arm = calibrated(taps=8)
    plain_cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=LAG)
    cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=LAG, arm=arm)
    parsed = parse_source(source, cfg)
    demo = generate_one(parsed, target, cfg)
    plain = generate_one(parse_source(source, plain_cfg), target, plain_cfg)
    np.testing.assert_array_equal(demo.actions, plain.actions)  # the arm model changes observations only
    a = demo.actions.astype(float)
    true_pos, true_quat = known_arm(a[:, :3], a[:, 3:7])
    assert np.linalg.norm(demo.agent_pos[:, :3] - true_pos, axis=1).max() < 1e-4
    ident_deg = np.degrees(quat_angle(demo.agent_pos[:, 3:7], true_quat))
    plain_deg = np.degrees(quat_angle(plain.agent_pos[:, 3:7], true_quat))
    assert ident_deg.max() < 0.01 and plain_deg.max() > 1.0
    # The gripper opening is still the source frame's.
    np.testing.assert_array_equal(demo.agent_pos[:, 7], source.agent_pos[demo.source_frame, 7])
    # The hand's points (those the analysis counts as the robot's: near the grasp some fall in the cube's
    # box and go with it) sit on the predicted hand as they sat on the source's observed one.
    frames = pose_to_matrix(demo.agent_pos[:, :7].astype(float))
    expected = np.einsum("tij,nj->tni", frames[:, :3, :3], hand_local) + frames[:, None, :3, 3]
    robot = parsed.analysis.group[demo.source_frame][:, 40:] == 0
    assert robot.mean() > 0.8
    assert np.abs(demo.point_clouds[:, 40:, :3] - expected)[robot].max() < 1e-5
    # Before the grasp the cube is where the target puts it, whatever the arm does.
    moved = source.point_clouds[0, :40, :3] + [0.15, -0.08, 0.0]
    assert np.abs(demo.point_clouds[0, :40, :3] - moved).max() < 1e-5


def test_the_config_key_is_checked():
    validate_config({"arm_model": "arm.json"})
    validate_config({"arm_model": None})
    with pytest.raises(ConfigError, match="arm_model must be the path of an arm model"):
        validate_config({"arm_model": 3})
    # The arm predicts the orientation: a second orientation model beside it would be dropped silently.
    with pytest.raises(ConfigError, match=r"arm_model and ee_orientation = 'response' both set the synthetic EE"):
        validate_config({"arm_model": "arm.json", "ee_orientation": "response"})
    validate_config({"arm_model": "arm.json", "ee_orientation": "source"})
    with pytest.raises(ValueError, match="both set the synthetic EE orientation"):
        GenerationConfig(arm=calibrated(), ee_orientation="response")


def test_batched_synthesis_with_an_identified_arm_equals_one_demo_at_a_time():
    from demogen_gym.generation.pipeline import generate_batch

    source, _ = make_source()
    cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=LAG, arm=calibrated(taps=8))
    parsed = parse_source(source, cfg)
    rng = np.random.default_rng(3)
    targets = np.repeat(source.object_poses[None], 5, axis=0)
    targets[:, 0, :2] += rng.uniform(-0.1, 0.1, (5, 2))
    for target, demo in zip(targets, generate_batch([parsed], targets, cfg, block=5), strict=True):
        ref = generate_one(parsed, target, cfg)
        np.testing.assert_array_equal(demo.agent_pos, ref.agent_pos)
        np.testing.assert_array_equal(demo.point_clouds, ref.point_clouds)


def test_the_reach_is_fitted_from_how_far_one_runs_residual_predicts_anothers():
    from demogen_gym.generation.arm_identification import fit_residual_reach, reach_weight

    rng = np.random.default_rng(0)
    base = np.cumsum(rng.normal(0, 0.01, (50, 3)), axis=0)
    shifts = rng.uniform(-0.1, 0.1, (12, 3))
    positions = [base + sh for sh in shifts]
    # A residual that varies smoothly over the workspace (scale 4 cm) transfers between near runs only.
    field = [np.concatenate([np.sin(p / 0.04), np.cos(p / 0.04)], axis=1) * 1e-3 for p in positions]
    reach_p, reach_r = fit_residual_reach(field, positions)
    assert 0.01 <= reach_p <= 0.08 and 0.01 <= reach_r <= 0.08
    # One shared offset transfers whole; independent noise not at all.
    shared = [np.tile([1e-3, 0, 0, 0, 2e-3, 0], (50, 1)) for _ in positions]
    assert fit_residual_reach(shared, positions) == (np.inf, np.inf)
    noise = [rng.normal(0, 1e-3, (50, 6)) for _ in positions]
    assert fit_residual_reach(noise, positions) == (0.0, 0.0)
    # Runs of different lengths cannot be paired frame by frame: the model alone.
    assert fit_residual_reach([field[0], field[1][:-1]], [positions[0], positions[1][:-1]]) == (0.0, 0.0)
    np.testing.assert_array_equal(reach_weight(np.array([0.0, 0.1]), 0.0), [1.0, 0.0])
    np.testing.assert_array_equal(reach_weight(np.array([0.0, 5.0]), np.inf), [1.0, 1.0])


def test_a_zero_change_gives_the_source_pose_back_and_infinite_reaches_survive_a_file(tmp_path):
    import dataclasses

    source, _ = make_source()
    # A source off the model (a sag it never saw): the residual is what brings it back at the source itself.
    source = dataclasses.replace(source, agent_pos=source.agent_pos + np.array([0, 0, -0.004, 0, 0, 0, 0, 0]))
    arm = dataclasses.replace(calibrated(taps=8), reach_position=0.05, reach_rotation=np.inf)
    cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=LAG, arm=arm)
    parsed = parse_source(source, cfg)
    same = generate_one(parsed, source.object_poses, cfg)
    np.testing.assert_allclose(same.agent_pos[:, :3], source.agent_pos[same.source_frame, :3], atol=1e-6)
    assert np.degrees(quat_angle(same.agent_pos[:, 3:7], source.agent_pos[same.source_frame, 3:7])).max() < 1e-3
    far = source.object_poses.copy()
    far[0, :2] += (0.3, 0.0)  # 30 cm: six reaches away, the sag is the model's to predict (it predicts none)
    demo = generate_one(parsed, far, cfg)
    true_pos, _ = known_arm(demo.actions[:, :3].astype(float), demo.actions[:, 3:7].astype(float))
    moved = np.linalg.norm(demo.actions[:, :3] - source.actions[demo.source_frame, :3], axis=1) > 0.25
    assert moved.any() and np.abs(demo.agent_pos[moved, :3] - true_pos[moved]).max() < 1e-4
    back = load_arm_model(save_arm_model(arm, tmp_path / "arm.json"))
    assert back.reach_position == 0.05 and back.reach_rotation == np.inf
    doc = json.loads((tmp_path / "arm.json").read_text())
    assert doc["reach_rotation"] is None  # JSON has no infinity
    doc["reach_position"] = -1
    (tmp_path / "neg.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=r"neg\.json: arm model reach_position must be a non-negative number"):
        load_arm_model(tmp_path / "neg.json")
