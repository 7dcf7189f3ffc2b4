"""The response orientation (``ee_orientation="response"``) against an arm with a known orientation model.

The arm observes its hand at the orientation it was sent to ``LAG`` steps back, turned by a
constant offset in the hand's frame and by a wobble of its own execution (independent between
executions). The response orientation must then be the noise-free part along the new targets,
and so be nearer a new execution than the source's replayed wobble is — the ground truth,
with no simulator.
"""

import numpy as np
import pytest

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation import GenerationConfig, SourceDemo, generate_one
from demogen_gym.generation.config_schema import validate_config
from demogen_gym.generation.observation_synthesis import analyse_source
from demogen_gym.generation.pipeline import parse_source
from demogen_gym.geometry.pose import quat_angle, quat_multiply, yaw_quat

LAG = 2
OFFSET = np.array([np.cos(0.01), np.sin(0.01), 0.0, 0.0])  # 1.15 deg about the hand's x axis
DOWN = np.array([0.0, 1.0, 0.0, 0.0])


def small_rotations(rng, n, deg):
    """``(n, 4)`` rotations about random axes by angles of ``deg`` degrees rms per axis."""
    v = np.radians(deg) * rng.normal(size=(n, 3))
    angle = np.linalg.norm(v, axis=1, keepdims=True)
    return np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * v / np.maximum(angle, 1e-12)], 1)


def observe(commands, wobble):
    """The arm's observed orientations: the command LAG steps back, the offset, the execution's wobble."""
    lagged = commands[np.maximum(np.arange(len(commands)) - LAG, 0)]
    return quat_multiply(quat_multiply(lagged, OFFSET), wobble)


def make_source(wobble_deg, seed=0):
    rng = np.random.default_rng(seed)
    cube = np.array([0.1, 0.6, 0.02])
    motion = np.linspace([-0.1, 0.5, 0.3], cube + [0, 0, 0.08], 30)
    skill = np.concatenate([np.linspace(cube + [0, 0, 0.08], cube, 10), np.linspace(cube, cube + [0, 0, 0.15], 20)])
    pos = np.concatenate([motion, skill])
    t_len = len(pos)
    # The hand turns while it travels (30 deg over the motion), so that the orientation's delay shows.
    quat = quat_multiply(yaw_quat(np.radians(np.minimum(np.arange(t_len), 30))), np.tile(DOWN, (t_len, 1)))
    grip = np.where(np.arange(t_len) >= 40, 1.0, -1.0)[:, None]
    actions = np.concatenate([pos, quat, grip], 1)
    seen = observe(quat, small_rotations(rng, t_len, wobble_deg))
    agent = np.concatenate([pos[np.maximum(np.arange(t_len) - LAG, 0)], seen, (grip < 0).astype(float)], 1)
    cube_pts = cube + rng.uniform(-0.02, 0.02, (40, 3))
    blob = rng.normal(0, 0.01, (40, 3)) + [0.0, 0.0, 0.07]
    clouds = np.stack([np.concatenate([cube_pts, blob + agent[t, :3]]) for t in range(t_len)]).astype(np.float32)
    labels = np.concatenate([np.ones(40, np.int32), np.zeros(40, np.int32)])
    pose = np.array([[*cube, 1.0, 0.0, 0.0, 0.0]])
    return SourceDemo(actions, agent, clouds, labels, pose, ("cube",))


def turned_target(source, yaw_deg=25.0, shift=(0.12, -0.09)):
    target = source.object_poses.copy()
    target[0, :2] += shift
    target[0, 3:] = yaw_quat(np.radians(yaw_deg))
    return target


def both(source, target):
    out = {}
    for mode in ("source", "response"):
        cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=LAG, ee_orientation=mode)
        out[mode] = generate_one(parse_source(source, cfg), target, cfg)
    return out


def test_the_offset_is_fitted_in_the_hand_frame_and_the_orientation_follows_the_lagged_targets():
    source = make_source(wobble_deg=0.0)
    cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=LAG, ee_orientation="response")
    parsed = parse_source(source, cfg)
    assert np.degrees(quat_angle(parsed.analysis.orientation_offset, OFFSET)) < 1e-6
    assert parsed.analysis.orientation_lag == LAG
    demo = generate_one(parsed, turned_target(source), cfg)
    # The arm's noise-free observation along the demo's own targets (which the yaw turned in the skill).
    expected = observe(demo.actions[:, 3:7].astype(float), np.tile([1.0, 0, 0, 0], (len(demo.actions), 1)))
    assert np.degrees(quat_angle(demo.agent_pos[:, 3:7], expected)).max() < 1e-3  # float32 storage


def test_only_the_orientation_changes():
    source = make_source(wobble_deg=1.5)
    out = both(source, turned_target(source))
    plain, response = out["source"], out["response"]
    assert np.degrees(quat_angle(plain.agent_pos[:, 3:7], response.agent_pos[:, 3:7])).max() > 0.5
    for field in ("actions", "point_clouds", "source_frame"):
        np.testing.assert_array_equal(getattr(plain, field), getattr(response, field))
    np.testing.assert_array_equal(plain.agent_pos[:, :3], response.agent_pos[:, :3])
    np.testing.assert_array_equal(plain.agent_pos[:, 7:], response.agent_pos[:, 7:])


def test_the_response_orientation_is_nearer_a_new_execution_than_the_replayed_source_wobble():
    source = make_source(wobble_deg=1.5, seed=0)
    errors = {"source": [], "response": []}
    for k in range(5):
        target = turned_target(source, yaw_deg=-20 + 10 * k, shift=(0.03 * k - 0.06, 0.05))
        out = both(source, target)
        # A new execution of the same arm along the demo's targets: its own, independent wobble.
        commands = out["source"].actions[:, 3:7].astype(float)
        real = observe(commands, small_rotations(np.random.default_rng(k + 1), len(commands), 1.5))
        for mode, demo in out.items():
            errors[mode].append(np.degrees(quat_angle(demo.agent_pos[:, 3:7], real)))
    src, resp = np.concatenate(errors["source"]).mean(), np.concatenate(errors["response"]).mean()
    # Two independent wobbles against one: about sqrt(2) apart.
    assert resp < src / 1.25, (src, resp)


def test_a_zero_change_still_gives_the_source_back():
    source = make_source(wobble_deg=1.5)
    cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=LAG, ee_orientation="response")
    demo = generate_one(parse_source(source, cfg), source.object_poses.copy(), cfg)
    np.testing.assert_array_equal(demo.agent_pos, source.agent_pos.astype(np.float32))


def test_bad_orientation_modes_are_refused_with_the_allowed_values():
    with pytest.raises(ValueError, match=r"ee_orientation must be one of \['source', 'response'\], got 'commanded'"):
        GenerationConfig(ee_orientation="commanded")
    with pytest.raises(ConfigError, match=r"ee_orientation must be one of \['source', 'response'\], got 'x'"):
        validate_config({"ee_orientation": "x"})
    source = make_source(wobble_deg=0.0)
    with pytest.raises(ValueError, match="ee_orientation must be one of"):
        analyse_source(source, parse_source(source, GenerationConfig(manual_segments=((30, 60),))).segments, 0, "x")
