"""The arm's tracking response: fitted to the source, used to place the synthetic EE.

A source is made by an arm whose observed position is exactly a known linear response of
its targets (a delay and two first-order lags, plus a constant sag). Then the fit must
find that response, and the synthetic EE of a generated demo must be what that same arm
would observe along the new targets — the ground truth, with no simulator.
"""

import numpy as np
import pytest

from demogen_gym.generation import GenerationConfig, SourceDemo, generate_one
from demogen_gym.generation.observation_synthesis import (
    MAX_TRACKING_LAG,
    estimate_tracking_response,
    response_weights,
)
from demogen_gym.generation.pipeline import parse_source

SAG = np.array([0.001, -0.002, -0.0038])


def respond(targets, weights):
    n = len(targets)
    return sum(w * targets[np.maximum(np.arange(n) - i, 0)] for i, w in enumerate(weights)) + SAG


def make_source(weights, seed=0):
    rng = np.random.default_rng(seed)
    cube = np.array([0.1, 0.6, 0.02])
    start = np.array([-0.1, 0.5, 0.3])
    # Motion (with a wiggle, so every lag is visible), then a skill: descend, grasp, lift.
    motion = np.linspace(start, cube + [0, 0, 0.08], 30) + rng.normal(0, 0.004, (30, 3)) * [1, 1, 0]
    skill = np.concatenate([np.linspace(cube + [0, 0, 0.08], cube, 10), np.linspace(cube, cube + [0, 0, 0.15], 20)])
    pos = np.concatenate([motion, skill])
    t_len = len(pos)
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (t_len, 1))
    grip = np.where(np.arange(t_len) >= 40, 1.0, -1.0)[:, None]
    actions = np.concatenate([pos, quat, grip], 1)
    agent = np.concatenate([respond(pos, weights), quat, (grip < 0).astype(float)], 1)
    cube_pts = cube + rng.uniform(-0.02, 0.02, (40, 3))
    blob = rng.normal(0, 0.01, (40, 3)) + [0.0, 0.0, 0.07]  # the hand, above the fingertips
    clouds = np.stack([np.concatenate([cube_pts, blob + agent[t, :3]]) for t in range(t_len)]).astype(np.float32)
    labels = np.concatenate([np.ones(40, np.int32), np.zeros(40, np.int32)])
    pose = np.array([[*cube, 1.0, 0.0, 0.0, 0.0]])
    return SourceDemo(actions, agent, clouds, labels, pose, ("cube",))


@pytest.mark.parametrize("response", [(0, 0.0, 0.0), (3, 0.0, 0.0), (1, 0.8, 0.25), (2, 0.6, 0.3)])
def test_the_fit_finds_the_arm_response(response):
    weights = response_weights(*response)
    source = make_source(weights)
    np.testing.assert_allclose(estimate_tracking_response(source), weights, atol=1e-9)


def test_synthetic_ee_is_what_the_arm_would_observe_along_the_new_targets():
    weights = response_weights(1, 0.8, 0.25)
    source = make_source(weights)
    cfg = GenerationConfig(manual_segments=((30, 60),))
    parsed = parse_source(source, cfg)
    assert parsed.analysis.response is not None and parsed.analysis.lag == 5
    target = source.object_poses.copy()
    target[0, :2] += [0.12, -0.09]
    demo = generate_one(parsed, target, cfg)
    truth = respond(demo.actions[:, :3].astype(np.float64), weights)
    np.testing.assert_allclose(demo.agent_pos[:, :3], truth, atol=1e-5)
    # The constant-lag model (the response's mean delay) is off wherever the new motion turns.
    lag_cfg = GenerationConfig(manual_segments=((30, 60),), tracking_lag=5)
    lagged = generate_one(parse_source(source, lag_cfg), target, lag_cfg)
    assert np.abs(lagged.agent_pos[:, :3] - truth).max() > 0.005
    # The robot's points stay rigid about the synthetic EE (the source's blob is fixed to its EE).
    robot = slice(40, 80)
    offsets = demo.point_clouds[:, robot] - demo.agent_pos[:, None, :3]
    blob = source.point_clouds[0, robot] - source.agent_pos[0, :3]
    np.testing.assert_allclose(offsets, np.broadcast_to(blob, offsets.shape), atol=1e-5)


def test_a_source_that_never_moves_gets_the_plain_formula():
    source = make_source(response_weights(0, 0.0, 0.0))
    still = SourceDemo(
        np.tile(source.actions[:1], (10, 1)),
        np.tile(source.agent_pos[:1], (10, 1)),
        np.tile(source.point_clouds[:1], (10, 1, 1)),
        source.first_frame_labels,
        source.object_poses,
        source.object_names,
    )
    np.testing.assert_array_equal(estimate_tracking_response(still), response_weights(0, 0.0, 0.0))


@pytest.mark.parametrize("max_delay", [0, 3, MAX_TRACKING_LAG])
def test_the_candidate_kernels_are_the_response_weights_bit_for_bit(max_delay):
    from demogen_gym.generation.observation_synthesis import _POLES, _response_kernels

    candidates = [(d, a, b) for d in range(max_delay + 1) for a in _POLES for b in _POLES if b <= a]
    kernels = _response_kernels(max_delay)
    assert kernels.shape == (len(candidates), 40) and not kernels.flags.writeable
    for row, (d, a, b) in zip(kernels, candidates, strict=True):
        assert row.tobytes() == response_weights(d, a, b).tobytes(), (d, a, b)
