"""Camera-aware synthesis: the depth test, hidden point removal, refilling, and the pipeline switch."""

import numpy as np
import pytest

from demogen_gym.generation import GenerationConfig, generate_one
from demogen_gym.generation.pipeline import parse_source
from demogen_gym.generation.source import GenerationError, SourceDemo
from demogen_gym.generation.visibility import PinholeCamera, occluded_by_other_segments, refill, self_hidden
from demogen_gym.geometry.camera import intrinsics_from_fovy, look_at_matrix, mujoco_to_opencv

W = H = 64


def camera_at(position=(0.0, 0.0, 1.0), lookat=(0.0, 0.0, 0.0)):
    T = mujoco_to_opencv(look_at_matrix(position, lookat, up=(0, 1, 0)), position)
    return PinholeCamera(intrinsics_from_fovy(60.0, W, H), T, W, H)


def grid(z, half=0.2, n=30):
    xs = np.linspace(-half, half, n)
    x, y = np.meshgrid(xs, xs)
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1).astype(np.float32)


def test_camera_record_rejects_bad_matrices():
    with pytest.raises(GenerationError, match=r"\(3, 3\) intrinsics and a \(4, 4\) extrinsics"):
        PinholeCamera(np.eye(4), np.eye(4), W, H)
    with pytest.raises(GenerationError, match="resolution must be positive"):
        PinholeCamera(np.eye(3), np.eye(4), 0, H)
    with pytest.raises(GenerationError, match="non-finite"):
        PinholeCamera(np.full((3, 3), np.nan), np.eye(4), W, H)


def test_a_segment_in_front_hides_what_is_behind_it_and_never_itself():
    cam = camera_at()
    back = grid(0.0)  # a floor seen from 1 m above
    front = grid(0.5, half=0.05, n=6)  # a small sparse patch between the camera and the floor
    pts = np.concatenate([back, front])[None]
    seg = np.concatenate([np.ones(len(back), int), np.zeros(len(front), int)])[None]
    hidden = occluded_by_other_segments(pts, seg, cam)[0]
    # Half-way to the floor, the patch's shadow from the camera is twice its size: |x|, |y| < 0.1.
    behind = (np.abs(back[:, 0]) < 0.09) & (np.abs(back[:, 1]) < 0.09)
    # The floor in that shadow, and only there (the splat covers the patch's gaps).
    assert hidden[: len(back)][behind].all()
    far = (np.abs(back[:, 0]) > 0.13) | (np.abs(back[:, 1]) > 0.13)
    assert not hidden[: len(back)][far].any()
    assert not hidden[len(back) :].any()  # the occluder is seen
    # One segment alone: nothing hides anything, however it overlaps itself.
    assert not occluded_by_other_segments(pts, np.zeros_like(seg), cam).any()
    # Behind the camera or outside the image: never judged hidden.
    out = np.array([[[5.0, 5.0, 0.0], [0.0, 0.0, 2.0]]], np.float32)
    assert not occluded_by_other_segments(out, np.array([[0, 1]]), cam).any()


def test_hidden_point_removal_finds_the_far_side_of_a_turned_segment():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(400, 3))
    sphere = 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    eye = np.array([0.0, 0.0, 1.0])
    seen_half = sphere[sphere[:, 2] > 0.01]  # what a camera above sees of a ball
    assert self_hidden(seen_half, eye, eye).mean() < 0.1
    # The camera now below the ball (the ball turned over): that half faces away. HPR alone sees
    # the inside of an open shell; the back-face test on normals oriented to the source eye does not.
    assert self_hidden(seen_half, -eye, eye).mean() > 0.9
    # Turned by 90 degrees: about the half of the cap that faces away goes.
    side = np.array([1.0, 0.0, 0.0])
    assert 0.2 < self_hidden(seen_half, side, eye).mean() < 0.8
    assert not self_hidden(seen_half[:3], eye, eye).any()  # too few points to judge


def test_refill_keeps_the_count_and_repeats_visible_points():
    clouds = np.arange(2 * 5 * 3, dtype=np.float32).reshape(2, 5, 3)
    removed = np.array([[False, True, False, True, True], [False] * 5])
    before = clouds.copy()
    out = refill(clouds, removed)
    assert out.shape == (2, 5, 3)
    np.testing.assert_array_equal(out[1], before[1])
    kept = before[0][[0, 2]]
    for row in out[0]:
        assert any(np.array_equal(row, k) for k in kept)


def occluding_source():
    """A cube on the floor, and a robot blob at rest high above the spot the cube will move to."""
    t_len = 12
    cube = grid(0.02, half=0.02, n=6) + np.array([0.15, 0.0, 0.0], np.float32)
    blob = grid(0.5, half=0.05, n=8)  # above the origin: hides what is under it from the camera
    cloud = np.concatenate([cube, blob])
    labels = np.concatenate([np.ones(len(cube), np.int32), np.zeros(len(blob), np.int32)])
    ee = np.array([0.0, 0.0, 0.5, 1.0, 0.0, 0.0, 0.0])
    actions = np.tile(np.append(ee, -1.0), (t_len, 1))
    actions[6:, 7] = 1.0  # a "skill": the gripper closes in the air, never touching the cube
    agent = np.tile(np.append(ee, 1.0), (t_len, 1))
    cube_pose = np.array([[0.15, 0.0, 0.02, 1.0, 0.0, 0.0, 0.0]])
    return SourceDemo(
        actions, agent, np.tile(cloud, (t_len, 1, 1)), labels, cube_pose, ("cube",), camera=camera_at()
    ), len(cube)


def test_camera_aware_pipeline_hides_the_moved_cube_under_the_robot():
    source, n_cube = occluding_source()
    plain_cfg = GenerationConfig(parse_threshold=1.0, manual_segments=((4, 12),), tracking_lag=0)
    cam_cfg = GenerationConfig(parse_threshold=1.0, manual_segments=((4, 12),), tracking_lag=0, visibility="camera")
    # A zero change gives the source back bit for bit, in both modes.
    for cfg in (plain_cfg, cam_cfg):
        same = generate_one(parse_source(source, cfg), source.object_poses, cfg)
        np.testing.assert_array_equal(same.point_clouds, source.point_clouds)
    target = source.object_poses.copy()
    target[0, 0] = 0.0  # right under the robot blob
    plain = generate_one(parse_source(source, plain_cfg), target, plain_cfg)
    aware = generate_one(parse_source(source, cam_cfg), target, cam_cfg)
    assert aware.point_clouds.shape == plain.point_clouds.shape
    t = 0  # a to-do frame: the cube moved, the robot did not
    cube_plain = plain.point_clouds[t, :n_cube]
    assert np.all(np.abs(cube_plain[:, 0]) < 0.03)  # plain synthesis keeps every cube point
    # Camera-aware: no point is left where the cube hides under the blob; all N points remain,
    # copies of visible ones.
    hidden_zone = (np.abs(aware.point_clouds[t, :, 0]) < 0.03) & (aware.point_clouds[t, :, 2] < 0.1)
    assert not hidden_zone.any()
    visible_plain = {tuple(p) for p in plain.point_clouds[t].tolist()}
    assert all(tuple(p) in visible_plain for p in aware.point_clouds[t].tolist())
    np.testing.assert_array_equal(aware.actions, plain.actions)
    np.testing.assert_array_equal(aware.agent_pos, plain.agent_pos)


def test_camera_aware_needs_a_camera_and_a_known_mode():
    source, _ = occluding_source()
    cfg = GenerationConfig(parse_threshold=1.0, manual_segments=((4, 12),), visibility="camera")
    blind = SourceDemo(
        source.actions,
        source.agent_pos,
        source.point_clouds,
        source.first_frame_labels,
        source.object_poses,
        source.object_names,
    )
    with pytest.raises(GenerationError, match="visibility='camera' needs the source's camera"):
        generate_one(parse_source(blind, cfg), source.object_poses, cfg)
    with pytest.raises(ValueError, match="visibility must be one of"):
        GenerationConfig(visibility="xray")


def test_self_occlusion_runs_for_turned_segments_only():
    from demogen_gym.generation.observation_synthesis import hidden_points

    rng = np.random.default_rng(1)
    d = rng.normal(size=(300, 3))
    cap = 0.05 * d / np.linalg.norm(d, axis=1, keepdims=True)
    cap = cap[cap[:, 2] > 0.01] + [0.0, 0.0, 0.1]  # the top of a ball, as the camera above saw it
    cam = camera_at(position=(0.0, 0.0, 1.0))
    pts = cap[None].astype(np.float32)
    group = np.ones((1, len(cap)), np.int8)

    def moved_by(T):
        seg_T = np.tile(np.eye(4), (1, 2, 1, 1))
        seg_T[0, 1] = T
        moved = cap @ T[:3, :3].T + T[:3, 3]
        return hidden_points(pts, moved[None].astype(np.float32), group, seg_T, cam)[0]

    flip = np.eye(4)
    flip[:3, :3] = np.diag([1.0, -1.0, -1.0])  # turned upside down about x, around the origin
    flip[:3, 3] = [0.0, 0.0, 0.2]  # ... and put back at the same height
    assert moved_by(flip).mean() > 0.9  # its seen side now faces the floor
    shift = np.eye(4)
    shift[:3, 3] = [0.2, 0.0, 0.0]
    assert not moved_by(shift).any()  # translated: the source's view is kept
