"""The generation core on a synthetic source (pure numpy, no simulator).

The source is a pick-and-place: the EE descends onto a cube (object 0), closes, lifts,
carries it over a plate (object 1), lowers it, opens and retreats. The cloud holds the
cube's points, the plate's points and a blob of "robot" points above the EE; held cube
points follow the observed EE pose exactly as the synthesis assumes.
"""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from demogen_gym.exceptions import WorkspaceError
from demogen_gym.generation import GenerationConfig, SourceDemo, generate, generate_one
from demogen_gym.generation.action_adaptation import (
    adapt_actions,
    batchable,
    follow_source_motions,
    object_transforms,
)
from demogen_gym.generation.motion_planning import (
    BoxObstacle,
    Obstacles,
    PlanningError,
    interpolate_pose_vectors,
    interpolate_pose_vectors_batch,
    interpolate_poses,
    path_clearance,
    plan_rrt_connect,
)
from demogen_gym.generation.observation_synthesis import (
    DOING,
    DONE,
    TODO,
    estimate_tracking_lag,
    synthesize_observations,
)
from demogen_gym.generation.parsing import describe_segments, object_centres, parse_segments
from demogen_gym.generation.pipeline import generate_batch, parse_source, target_seed
from demogen_gym.generation.source import GenerationError, Segment
from demogen_gym.generation.target_configurations import (
    grid_targets,
    nearest_source,
    perturb_targets,
    random_targets,
    validate_targets,
)
from demogen_gym.geometry.pose import invert, matrix_to_pose, pose_to_matrix, quat_angle
from demogen_gym.geometry.workspace import ObjectRange, Workspace

CUBE_POSE = np.array([0.10, 0.60, 0.02, 1.0, 0.0, 0.0, 0.0])
PLATE_POSE = np.array([-0.10, 0.60, 0.0025, 1.0, 0.0, 0.0, 0.0])
TILT = 2.8  # EE roughly pointing down, tilted so that no quaternion entry is zero
BOUNDS = ((-0.6, 0.3, 0.0), (0.6, 1.1, 0.6))
# The paper's timing: motions re-planned over the whole parsed motion, no hold before a
# skill. The tests of the interpolation path and of synthesis along it use it; the hold and
# the lead-in of the default config have their own tests.
PAPER_TIMING = GenerationConfig(settle_steps=0, skill_lead=0)

WORKSPACE = Workspace(
    (
        ObjectRange("cube", (0.10, 0.60), (0.10, 0.10), 0.02, yaw=(-0.5, 0.5), radius=0.03),
        ObjectRange("plate", (-0.10, 0.60), (0.10, 0.10), 0.0025, yaw=(-0.5, 0.5), radius=0.04),
    )
)


def ee_matrix(pos, yaw):
    T = np.eye(4)
    T[:3, :3] = (Rotation.from_euler("z", yaw) * Rotation.from_euler("x", TILT)).as_matrix()
    T[:3, 3] = pos
    return T


def build_source(cube_pose=CUBE_POSE, plate_pose=PLATE_POSE, index=0):
    """The synthetic pick-and-place source and the point indices of each part."""
    c, p = np.asarray(cube_pose, float), np.asarray(plate_pose, float)
    # (position, yaw, gripper command, frames to get there from the previous waypoint)
    way = [
        ((0.0, 0.45, 0.25), 0.0, -1.0, 1),
        ((c[0], c[1], 0.12), 0.3, -1.0, 12),
        ((c[0], c[1], c[2]), 0.3, -1.0, 8),
        ((c[0], c[1], c[2]), 0.3, 1.0, 3),  # close on the cube
        ((c[0], c[1], 0.15), 0.3, 1.0, 8),
        ((p[0], p[1], 0.15), -0.2, 1.0, 10),
        ((p[0], p[1], 0.045), -0.2, 1.0, 8),
        ((p[0], p[1], 0.045), -0.2, -1.0, 2),  # release on the plate
        ((p[0], p[1], 0.18), -0.2, -1.0, 6),
    ]
    poses, grip = [ee_matrix(way[0][0], way[0][1])], [way[0][2]]
    for (p0, y0, _, _), (p1, y1, g1, n) in zip(way[:-1], way[1:], strict=True):
        for a in np.arange(1, n + 1) / n:
            poses.append(ee_matrix((1 - a) * np.asarray(p0) + a * np.asarray(p1), (1 - a) * y0 + a * y1))
            grip.append(g1)
    A = np.stack(poses)
    t_len = len(A)
    actions = np.concatenate([matrix_to_pose(A), np.asarray(grip)[:, None]], 1)
    obs = np.concatenate([A[:1], A[:-1]])  # the observed pose lags the target by one step
    opening = np.where(np.asarray(grip) > 0, 0.4, 1.0)
    agent_pos = np.concatenate([matrix_to_pose(obs), opening[:, None]], 1)
    # Stored data are float32: mimic a source read from disk.
    actions = actions.astype(np.float32).astype(np.float64)
    agent_pos = agent_pos.astype(np.float32).astype(np.float64)
    obs = pose_to_matrix(agent_pos[:, :7])

    g = np.arange(-0.02, 0.0201, 0.01)
    cube_local = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    gp = np.linspace(-0.03, 0.03, 7)
    plate_local = np.stack([*np.meshgrid(gp, gp, indexing="ij"), np.zeros((7, 7))], -1).reshape(-1, 3)
    rng = np.random.default_rng(0)
    robot_local = np.concatenate([rng.uniform(-0.01, 0.01, (30, 2)), -rng.uniform(0.06, 0.09, (30, 1))], 1)
    cube0 = cube_local @ pose_to_matrix(c)[:3, :3].T + c[:3]
    plate0 = plate_local @ pose_to_matrix(p)[:3, :3].T + p[:3]

    grasp = int(np.flatnonzero(np.asarray(grip) > 0)[0])
    release = grasp + int(np.flatnonzero(np.asarray(grip)[grasp:] < 0)[0])
    clouds = []
    for t in range(t_len):
        carry = obs[min(max(t, grasp), release - 1)] @ invert(obs[grasp]) if t >= grasp else np.eye(4)
        cube_t = cube0 @ carry[:3, :3].T + carry[:3, 3]
        robot_t = robot_local @ obs[t, :3, :3].T + obs[t, :3, 3]
        clouds.append(np.concatenate([cube_t, plate0, robot_t]))
    clouds = np.stack(clouds).astype(np.float32)
    n_c, n_p = len(cube0), len(plate0)
    labels = np.concatenate([np.ones(n_c), np.full(n_p, 2), np.zeros(len(robot_local))]).astype(np.int32)
    idx = {"cube": np.arange(n_c), "plate": np.arange(n_c, n_c + n_p), "robot": np.arange(n_c + n_p, clouds.shape[1])}
    source = SourceDemo(actions, agent_pos, clouds, labels, np.stack([c, p]), ("cube", "plate"), index=index)
    return source, idx, {"grasp": grasp, "release": release}


@pytest.fixture(scope="module")
def src():
    return build_source()


def target_config(cube_xy=(0.14, 0.56), cube_yaw=0.4, plate_xy=(-0.12, 0.64), plate_yaw=-0.3):
    return np.stack([WORKSPACE.objects[0].pose(*cube_xy, cube_yaw), WORKSPACE.objects[1].pose(*plate_xy, plate_yaw)])


def apply(T, pts):
    """Points ``(..., 3)`` under transform(s) ``T`` ``(4, 4)`` or ``(F, 4, 4)`` (one per leading row)."""
    T = np.asarray(T, float)
    pts = np.asarray(pts, float)
    if T.ndim == 2:
        return pts @ T[:3, :3].T + T[:3, 3]
    return np.einsum("fij,fnj->fni", T[:, :3, :3], pts) + T[:, None, :3, 3]


def adapted(source, target, config=None):
    """Parse, adapt and synthesise step by step (to see provenance and transforms)."""
    config = config or GenerationConfig()
    parsed = parse_source(source, config)
    transforms = object_transforms(source.object_poses, target)
    ad = adapt_actions(
        source.actions,
        parsed.segments,
        transforms,
        config.motion_length,
        config.obstacles,
        config.planning_bounds,
        config.seed,
        settle=config.settle_steps,
        lead=parsed.analysis.lag if config.skill_lead is None else config.skill_lead,
    )
    agent, clouds, stages = synthesize_observations(
        source, parsed.analysis, ad.actions, ad.source_frame, transforms, segments=ad.segments
    )
    return parsed, transforms, ad, agent, clouds, stages


# --- SE(3) maths against scipy ------------------------------------------------------------


def random_pose_pairs(n, seed):
    rng = np.random.default_rng(seed)
    rots = Rotation.random(2 * n, random_state=seed)
    T = np.tile(np.eye(4), (2 * n, 1, 1))
    T[:, :3, :3] = rots.as_matrix()
    T[:, :3, 3] = rng.uniform(-1, 1, (2 * n, 3))
    return T[:n], T[n:]


def test_composition_and_inverse_match_scipy():
    a, b = random_pose_pairs(20, seed=3)
    ra, rb = Rotation.from_matrix(a[:, :3, :3]), Rotation.from_matrix(b[:, :3, :3])
    ab = a @ b
    np.testing.assert_allclose(ab[:, :3, :3], (ra * rb).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(ab[:, :3, 3], a[:, :3, 3] + ra.apply(b[:, :3, 3]), atol=1e-12)
    inv = invert(a)
    np.testing.assert_allclose(inv[:, :3, :3], ra.inv().as_matrix(), atol=1e-12)
    np.testing.assert_allclose(inv[:, :3, 3], -ra.inv().apply(a[:, :3, 3]), atol=1e-12)
    np.testing.assert_allclose(inv @ a, np.tile(np.eye(4), (20, 1, 1)), atol=1e-12)
    # Pose vectors are scalar-first and canonical (w >= 0), the same rotation as scipy's.
    poses = matrix_to_pose(a)
    assert np.all(poses[:, 3] >= 0)
    np.testing.assert_allclose(
        Rotation.from_quat(poses[:, 3:], scalar_first=True).as_matrix(), ra.as_matrix(), atol=1e-12
    )
    np.testing.assert_allclose(pose_to_matrix(poses), a, atol=1e-12)


def test_interpolation_endpoints_are_exact_and_midpoints_follow_slerp():
    starts, ends = random_pose_pairs(10, seed=4)
    alphas = np.array([0.0, 0.1, 0.25, 0.5, 0.9, 1.0])
    for s, e in zip(starts, ends, strict=True):
        path = interpolate_poses(s, e, alphas)
        assert path.shape == (len(alphas), 4, 4)
        assert np.array_equal(path[0], s) and np.array_equal(path[-1], e)
        np.testing.assert_allclose(
            path[:, :3, 3], (1 - alphas)[:, None] * s[:3, 3] + alphas[:, None] * e[:3, 3], atol=1e-12
        )
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([s[:3, :3], e[:3, :3]])))(alphas)
        np.testing.assert_allclose(path[:, :3, :3], slerp.as_matrix(), atol=1e-12)
        np.testing.assert_array_equal(path[:, 3], np.tile([0, 0, 0, 1.0], (len(alphas), 1)))
    # A half-turn-ish rotation takes the short way: half the angle at the midpoint.
    s, e = np.eye(4), ee_matrix((0.3, 0.0, 0.0), 0.0)
    mid = interpolate_poses(s, e, [0.5])[0]
    angle = Rotation.from_matrix(e[:3, :3]).magnitude()
    assert Rotation.from_matrix(mid[:3, :3]).magnitude() == pytest.approx(angle / 2, abs=1e-12)


# --- parsing -------------------------------------------------------------------------------


def test_parse_finds_alternating_segments(src):
    source, idx, ev = src
    segs = parse_segments(source, 0.05)
    assert [(s.kind, s.obj) for s in segs] == [("motion", None), ("skill", 0), ("motion", None), ("skill", 1)]
    assert segs[0].start == 0 and segs[-1].end == source.length
    assert all(a.end == b.start for a, b in zip(segs[:-1], segs[1:], strict=True))
    # The skill frames are exactly those within the threshold of the objects' first-frame centres.
    centres = object_centres(source)
    np.testing.assert_allclose(centres[0], CUBE_POSE[:3], atol=1e-7)
    dist = np.linalg.norm(source.agent_pos[:, None, :3] - centres[None], axis=2)
    assert np.all(dist[segs[1].start : segs[1].end, 0] < 0.05) and dist[segs[1].start - 1, 0] >= 0.05
    assert dist[segs[1].end, 0] >= 0.05 and dist[segs[3].start - 1, 1] >= 0.05 and dist[segs[3].start, 1] < 0.05
    assert segs[1].start <= ev["grasp"] < segs[1].end and segs[3].start <= ev["release"] < segs[3].end
    text = describe_segments(segs, source.object_names)
    assert text.splitlines()[1] == f"skill  [{segs[1].start:4d}, {segs[1].end:4d}) cube"
    assert text.splitlines()[0] == f"motion [   0, {segs[0].end:4d})"


def test_manual_segments_override_the_parse(src):
    source, _, _ = src
    segs = parse_segments(source, manual=[(10, 30), (40, 50)])
    assert segs == (
        Segment("motion", 0, 10),
        Segment("skill", 10, 30, 0),
        Segment("motion", 30, 40),
        Segment("skill", 40, source.length, 1),
    )
    with pytest.raises(GenerationError, match=r"manual skill range \(40, 999\) of 'plate' is not inside"):
        parse_segments(source, manual=[(10, 30), (40, 999)])
    with pytest.raises(GenerationError, match=r"manual parse needs one \(start, end\) per object \['cube', 'plate'\]"):
        parse_segments(source, manual=[(10, 30)])
    # Manual ranges are taken as given: overlapping or empty ones are refused, not trimmed.
    with pytest.raises(
        GenerationError, match=r"manual skill ranges overlap: 'cube' ends at 30 after 'plate' starts at 20"
    ):
        parse_segments(source, manual=[(10, 30), (20, 35)])
    with pytest.raises(GenerationError, match=r"\(10, 10\) of 'cube' is not inside \[0, \d+\] or is empty"):
        parse_segments(source, manual=[(10, 10), (20, 35)])


def test_parse_without_skill_names_object_and_closest_distance(src):
    source, _, _ = src
    closest = np.linalg.norm(source.agent_pos[:, :3] - object_centres(source)[1], axis=1).min()
    with pytest.raises(GenerationError) as err:
        parse_segments(source, (0.05, 0.01))
    assert str(err.value) == (
        f"the parse finds no skill segment for object 'plate': the EE comes no closer than {closest:.3f} m "
        "to its centre (threshold 0.010 m)"
    )
    with pytest.raises(GenerationError, match="no skill segment for object 'plate'"):
        generate(source, source.object_poses[None], GenerationConfig(parse_threshold=0.001))


# --- action adaptation ------------------------------------------------------------------


def test_skill_frames_keep_the_pose_relative_to_the_object(src):
    source, _, _ = src
    target = target_config()
    parsed, transforms, ad, _, _, _ = adapted(source, target)
    T_src, T_tgt = pose_to_matrix(source.object_poses), pose_to_matrix(target)
    A, A_hat = pose_to_matrix(source.actions[:, :7]), pose_to_matrix(ad.actions[:, :7])
    skills = [(s_in, s_out) for s_in, s_out in zip(parsed.segments, ad.segments, strict=True) if s_in.kind == "skill"]
    assert len(skills) == 2
    for s_in, s_out in skills:
        assert s_out.length == s_in.length and s_out.obj == s_in.obj
        rel_new = invert(T_tgt[s_in.obj]) @ A_hat[s_out.start : s_out.end]
        rel_old = invert(T_src[s_in.obj]) @ A[s_in.start : s_in.end]
        np.testing.assert_allclose(rel_new, rel_old, atol=1e-9)
        np.testing.assert_array_equal(ad.source_frame[s_out.start : s_out.end], np.arange(s_in.start, s_in.end))
        np.testing.assert_array_equal(ad.actions[s_out.start : s_out.end, 7], source.actions[s_in.start : s_in.end, 7])
    # The yaw of the object turns the EE by the same angle about world z.
    cube_out = skills[0][1]
    d_yaw = Rotation.from_matrix(A_hat[cube_out.start, :3, :3] @ A[skills[0][0].start, :3, :3].T).as_rotvec()
    np.testing.assert_allclose(d_yaw, [0, 0, 0.4], atol=1e-9)
    # The stored float32 demo carries the same actions.
    demo = generate_one(parsed, target, GenerationConfig())
    np.testing.assert_allclose(demo.actions, ad.actions, atol=1e-6)
    assert demo.actions.dtype == np.float32 and demo.segments == ad.segments


def _on_path(frames, start, end):
    """Fraction of each frame along start->end; assert it lies on the interpolation path."""
    p0, p1 = start[:3, 3], end[:3, 3]
    d = p1 - p0
    alphas = (frames[:, :3, 3] - p0) @ d / (d @ d)
    np.testing.assert_allclose(frames[:, :3, 3], p0 + alphas[:, None] * d, atol=1e-9)
    np.testing.assert_allclose(frames, interpolate_poses(start, end, alphas), atol=1e-9)
    return alphas


def test_motion_segments_join_the_neighbouring_skill_poses(src):
    source, _, _ = src
    target = target_config()
    parsed, transforms, ad, _, _, _ = adapted(source, target, PAPER_TIMING)
    A, A_hat = pose_to_matrix(source.actions[:, :7]), pose_to_matrix(ad.actions[:, :7])
    m0, cube, m1, plate = ad.segments
    src_cube, src_plate = parsed.segments[1], parsed.segments[3]

    # Inner motion: from the moved cube skill's last pose to the moved plate skill's first pose.
    start = transforms[0] @ A[src_cube.end - 1]
    end = transforms[1] @ A[src_plate.start]
    np.testing.assert_allclose(A_hat[cube.end - 1], start, atol=1e-9)
    np.testing.assert_allclose(A_hat[plate.start], end, atol=1e-9)
    ends = interpolate_poses(start, end, [0.0, 1.0])
    assert np.array_equal(ends[0], start) and np.array_equal(ends[1], end)
    alphas = _on_path(A_hat[m1.start : m1.end], start, end)
    n = m1.length
    assert n == parsed.segments[2].length  # motion_length="source"
    np.testing.assert_allclose(alphas, np.arange(1, n + 1) / (n + 1), atol=1e-9)
    np.testing.assert_array_equal(ad.actions[m1.start : m1.end, 7], 1.0)  # still holding the cube

    # First motion: from the robot's start pose (unchanged) to the moved cube skill's first pose.
    np.testing.assert_allclose(pose_to_matrix(ad.actions[0, :7]), A[0], rtol=0, atol=1e-12)
    first_end = transforms[0] @ A[src_cube.start]
    np.testing.assert_allclose(A_hat[cube.start], first_end, atol=1e-9)
    alphas0 = _on_path(A_hat[m0.start : m0.end], A[0], first_end)
    np.testing.assert_allclose(alphas0, np.arange(m0.length) / m0.length, atol=1e-9)


def test_followed_motions_keep_the_source_timeline_and_shape(src):
    """follow_source_motions (each arm of a bimanual source): no frame re-planned, re-timed or added."""
    source, _, _ = src
    parsed = parse_source(source, PAPER_TIMING)
    transforms = object_transforms(source.object_poses, target_config())
    ad = follow_source_motions(source.actions, parsed.segments, transforms)
    assert ad.segments == parsed.segments
    np.testing.assert_array_equal(ad.source_frame, np.arange(source.length))
    np.testing.assert_array_equal(ad.actions[:, 7], source.actions[:, 7])  # the gripper is the source's
    A, A_hat = pose_to_matrix(source.actions[:, :7]), pose_to_matrix(ad.actions[:, :7])
    change = A_hat @ invert(A)  # what moved each source frame
    m0, cube, m1, plate = parsed.segments
    for skill in (cube, plate):  # skills with their object, as adapt_actions moves them
        np.testing.assert_allclose(
            change[skill.start : skill.end], np.broadcast_to(transforms[skill.obj], (skill.length, 4, 4)), atol=1e-9
        )
    # Motions: the source's own, under the change between the neighbouring skills' (the identity before the first).
    for motion, before, after in ((m0, np.eye(4), transforms[0]), (m1, transforms[0], transforms[1])):
        alphas = np.arange(1, motion.length + 1) / (motion.length + 1)
        np.testing.assert_allclose(
            change[motion.start : motion.end], interpolate_poses(before, after, alphas), atol=1e-9
        )
    still = follow_source_motions(source.actions, parsed.segments, np.tile(np.eye(4), (2, 1, 1)))
    # Unmoved objects give the source back, up to its quaternions' float32 rounding (they come out unit).
    np.testing.assert_allclose(still.actions, source.actions, rtol=0, atol=1e-7)


def test_generate_one_with_an_adaptation_rule_synthesises_its_actions(src):
    """generate_one(adapt=...) (a bimanual arm's path): the rule's actions, the pipeline's synthesis."""
    source, _, _ = src
    parsed, target = parse_source(source, PAPER_TIMING), target_config()
    demo = generate_one(parsed, target, PAPER_TIMING, adapt=follow_source_motions)
    transforms = object_transforms(source.object_poses, target)
    ad = follow_source_motions(source.actions, parsed.segments, transforms)
    agent, clouds, stages = synthesize_observations(
        source, parsed.analysis, ad.actions, ad.source_frame, transforms, segments=ad.segments
    )
    np.testing.assert_array_equal(demo.actions, ad.actions.astype(np.float32))
    np.testing.assert_array_equal(demo.agent_pos, agent)
    np.testing.assert_array_equal(demo.point_clouds, clouds)
    np.testing.assert_array_equal(demo.stages, stages)
    assert demo.segments == parsed.segments
    boxes = Obstacles(boxes=(BoxObstacle((-0.05, 0.5, 0.0), (0.05, 0.7, 0.2)),), clearance=0.03)
    with pytest.raises(GenerationError, match="obstacles"):
        generate_one(parsed, target, replace(PAPER_TIMING, obstacles=boxes), adapt=follow_source_motions)


def test_speed_motion_length_follows_the_distance(src):
    source, _, _ = src
    near = target_config(cube_xy=(0.10, 0.60), cube_yaw=0.0, plate_xy=(-0.06, 0.60), plate_yaw=0.0)
    far = target_config(cube_xy=(0.10, 0.60), cube_yaw=0.0, plate_xy=(-0.15, 0.60), plate_yaw=0.0)
    cfg = GenerationConfig(motion_length="speed")
    lengths = {}
    for name, target in (("near", near), ("far", far)):
        parsed, _, ad, _, _, _ = adapted(source, target, cfg)
        assert [s.length for s in ad.segments[:2]] == [s.length for s in parsed.segments[:2]]  # cube unmoved
        assert ad.segments[3].length == parsed.segments[3].length
        lengths[name] = ad.segments[2].length
        assert ad.segments[2].length != parsed.segments[2].length
    assert lengths["near"] < lengths["far"]
    with pytest.raises(ValueError, match="motion_length must be 'source' or 'speed', got 'fast'"):
        GenerationConfig(motion_length="fast")


def test_settle_holds_the_next_skill_first_pose_before_it(src):
    """``settle_steps=k``: each re-planned motion into a skill ends with k commands of the skill's first pose."""
    source, _, _ = src
    target = target_config()
    k = 6
    paper = adapted(source, target, PAPER_TIMING)[2]
    parsed, _, ad, _, _, _ = adapted(source, target, replace(PAPER_TIMING, settle_steps=k))
    assert len(ad.actions) == len(paper.actions) + 2 * k  # two motions lead into a skill
    assert ad.segments[0].start == 0 and ad.segments[-1].end == len(ad.actions)
    assert all(a.end == b.start for a, b in zip(ad.segments[:-1], ad.segments[1:], strict=True))
    for j in (0, 2):
        m, m_p, src_m = ad.segments[j], paper.segments[j], parsed.segments[j]
        skill, skill_p = ad.segments[j + 1], paper.segments[j + 1]
        assert m.length == m_p.length + k and skill.length == skill_p.length
        # The motion is the paper's, then the hold; the skill is untouched.
        np.testing.assert_array_equal(ad.actions[m.start : m.end - k], paper.actions[m_p.start : m_p.end])
        np.testing.assert_array_equal(ad.actions[skill.start : skill.end], paper.actions[skill_p.start : skill_p.end])
        hold = slice(m.end - k, m.end)
        np.testing.assert_allclose(ad.actions[hold, :7], np.tile(paper.actions[skill_p.start, :7], (k, 1)), atol=1e-8)
        # The gripper stays as it was at the motion's end; the hold comes from its last frame.
        np.testing.assert_array_equal(ad.actions[hold, 7], paper.actions[m_p.end - 1, 7])
        np.testing.assert_array_equal(ad.source_frame[hold], src_m.end - 1)
    np.testing.assert_allclose(ad.matrices, pose_to_matrix(ad.actions[:, :7]), atol=1e-9)
    with pytest.raises(ValueError, match="settle_steps must be a non-negative integer, got -1"):
        GenerationConfig(settle_steps=-1)


def test_lead_in_moves_the_commands_into_a_skill_with_its_object(src):
    """``skill_lead=L``: the L commands before each skill move rigidly with its object.

    The parse follows the observed EE, which trails its commands: the commands that bring
    the arm to the skill's first observed pose come before the skill. Moved with the object,
    the arm enters the skill as in the source — its lag-modelled pose at the skill's first
    frame moves with the object's change, which the paper's timing misses (see
    ``test_object_points_follow_their_stage``).
    """
    source, _, _ = src
    target = target_config()
    lead = 3
    parsed, transforms, ad, _, _, _ = adapted(source, target, replace(PAPER_TIMING, skill_lead=lead))
    A, A_hat = pose_to_matrix(source.actions[:, :7]), pose_to_matrix(ad.actions[:, :7])
    assert len(ad.actions) == source.length  # motion_length="source": frame counts kept
    for j in (0, 2):
        m, src_m, obj = ad.segments[j], parsed.segments[j], parsed.segments[j + 1].obj
        tail = slice(m.end - lead, m.end)
        np.testing.assert_allclose(A_hat[tail], transforms[obj] @ A[src_m.end - lead : src_m.end], atol=1e-9)
        np.testing.assert_array_equal(ad.source_frame[tail], np.arange(src_m.end - lead, src_m.end))
        np.testing.assert_array_equal(ad.actions[tail, 7], source.actions[src_m.end - lead : src_m.end, 7])
        # The rest of the motion is re-planned from the previous skill (or the start) to the lead's first pose.
        start = A[0] if j == 0 else transforms[parsed.segments[j - 1].obj] @ A[src_m.start - 1]
        alphas = _on_path(A_hat[m.start : m.end - lead], start, transforms[obj] @ A[src_m.end - lead])
        n = m.length - lead
        np.testing.assert_allclose(alphas, np.arange(n) / n if j == 0 else np.arange(1, n + 1) / (n + 1), atol=1e-9)
    # With a lead of at least the tracking lag (1 here) the arm's modelled pose at each
    # skill's first frame is the source's moved with the object.
    assert parsed.analysis.lag == 1
    for seg in (ad.segments[1], ad.segments[3]):
        t = seg.start - 1
        np.testing.assert_allclose(A_hat[t] @ invert(A[ad.source_frame[t]]), transforms[seg.obj], atol=1e-9)
    with pytest.raises(ValueError, match="skill_lead must be None or a non-negative integer, got 1.5"):
        GenerationConfig(skill_lead=1.5)


def test_default_timing_leads_in_by_the_lag_and_settles(src):
    """The default config: a lead of the source's tracking lag and a 10-frame hold before each skill."""
    source, _, _ = src
    target = target_config()
    cfg = GenerationConfig()
    assert cfg.skill_lead is None and cfg.settle_steps == 10
    parsed, transforms, ad, _, _, _ = adapted(source, target, cfg)
    demo = generate_one(parsed, target, cfg)
    assert demo.segments == ad.segments and len(demo.actions) == source.length + 2 * cfg.settle_steps
    np.testing.assert_allclose(demo.actions, ad.actions, atol=1e-6)
    A, A_hat = pose_to_matrix(source.actions[:, :7]), pose_to_matrix(ad.actions[:, :7])
    lag = parsed.analysis.lag
    for j in (0, 2):
        m, src_m, obj = ad.segments[j], parsed.segments[j], parsed.segments[j + 1].obj
        tail = slice(m.end - lag - cfg.settle_steps, m.end)
        expected = transforms[obj] @ A[np.r_[np.full(cfg.settle_steps, src_m.end - lag), src_m.end - lag : src_m.end]]
        np.testing.assert_allclose(A_hat[tail], expected, atol=1e-9)
    # A motion between unmoved neighbours is still the source's, with no hold.
    assert np.array_equal(generate(source, source.object_poses[None])[0].actions, source.actions.astype(np.float32))


# --- motion planning around obstacles -----------------------------------------------------


@pytest.mark.parametrize(
    "obstacles",
    [
        Obstacles(boxes=(BoxObstacle((-0.05, 0.5, 0.0), (0.05, 0.7, 0.2)),), clearance=0.03),
        Obstacles(
            points=np.random.default_rng(1).uniform((-0.04, 0.52, 0.02), (0.04, 0.68, 0.2), (300, 3)), clearance=0.03
        ),
    ],
    ids=["box", "points"],
)
def test_rrt_path_keeps_the_clearance(obstacles):
    start, end = ee_matrix((-0.2, 0.6, 0.1), 0.0), ee_matrix((0.2, 0.6, 0.1), 0.5)
    straight = interpolate_poses(start, end, np.linspace(0, 1, 50))
    assert path_clearance(straight[:, :3, 3], obstacles) < obstacles.clearance
    alphas = np.linspace(0, 1, 400)
    path = plan_rrt_connect(start, end, alphas, obstacles, BOUNDS, seed=0)
    assert path.shape == (400, 4, 4)
    assert np.array_equal(path[0], start) and np.array_equal(path[-1], end)
    assert path_clearance(path[:, :3, 3], obstacles) >= obstacles.clearance
    assert np.all(obstacles.distance(path[:, :3, 3]) >= obstacles.clearance)
    # Orientation is slerped along the path; the path is deterministic under its seed.
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], end[:3, :3]])))(alphas)
    np.testing.assert_allclose(path[:, :3, :3], slerp.as_matrix(), atol=1e-12)
    assert np.array_equal(plan_rrt_connect(start, end, alphas, obstacles, BOUNDS, seed=0), path)


def test_rrt_keeps_a_clear_straight_line_and_rejects_blocked_ends():
    obstacles = Obstacles(boxes=(BoxObstacle((-0.05, 0.5, 0.0), (0.05, 0.7, 0.2)),), clearance=0.03)
    start, end = ee_matrix((-0.2, 0.6, 0.4), 0.0), ee_matrix((0.2, 0.6, 0.4), 0.5)
    alphas = np.linspace(0, 1, 7)
    np.testing.assert_array_equal(
        plan_rrt_connect(start, end, alphas, obstacles, BOUNDS), interpolate_poses(start, end, alphas)
    )
    inside = ee_matrix((0.0, 0.6, 0.21), 0.0)
    with pytest.raises(PlanningError, match=r"motion goal \[0.0, 0.6, 0.21\] is within the clearance 0.03 m"):
        plan_rrt_connect(start, inside, alphas, obstacles, BOUNDS)


def test_generated_motions_avoid_obstacles(src):
    source, _, _ = src
    box = BoxObstacle((-0.01, 0.5, 0.0), (0.01, 0.7, 0.2))
    obstacles = Obstacles(boxes=(box,), clearance=0.02)
    target = target_config()
    plain = adapted(source, target)[2]
    parsed, _, ad, _, _, _ = adapted(source, target, GenerationConfig(obstacles=obstacles))
    inner = ad.segments[2]
    # Without obstacles the carry motion crosses the box; with them it keeps the clearance.
    assert obstacles.distance(plain.actions[inner.start - 1 : inner.end + 1, :3]).min() < obstacles.clearance
    pos = ad.actions[inner.start - 1 : inner.end + 1, :3]
    assert np.all(obstacles.distance(pos) >= obstacles.clearance)
    assert path_clearance(pos, obstacles) >= obstacles.clearance
    # Skills are untouched by planning.
    for s in (ad.segments[1], ad.segments[3]):
        np.testing.assert_array_equal(ad.actions[s.start : s.end], plain.actions[s.start : s.end])


def test_generated_motion_frames_keep_the_clearance_between_frames(src):
    """The EE moves in a straight line from one action to the next: that polyline must keep the clearance.

    The planner resamples its path at the motion's frame count by arc length; a chord between
    two samples on either side of a path corner cuts the corner.
    """
    source, _, _ = src
    obstacles = Obstacles(boxes=(BoxObstacle((-0.01, 0.5, 0.0), (0.01, 0.7, 0.2)),), clearance=0.02)
    cfg = GenerationConfig(obstacles=obstacles)
    worst = []
    for target in random_targets(WORKSPACE, 5, seed=1):
        ad = adapted(source, target, cfg)[2]
        inner = ad.segments[2]
        worst.append(path_clearance(ad.actions[inner.start - 1 : inner.end + 1, :3], obstacles))
    assert min(worst) >= obstacles.clearance, np.round(worst, 4).tolist()


# --- observation synthesis ----------------------------------------------------------------


def test_object_points_follow_their_stage(src):
    source, idx, ev = src
    target = target_config()
    parsed, transforms, ad, agent, clouds, stages = adapted(source, target, PAPER_TIMING)
    s = ad.source_frame
    src_pts = source.point_clouds[s].astype(np.float64)
    # The fixture's arm trails its targets by one step, and synthesis finds that out; the
    # robot and held points then move with the change of the frame before.
    assert parsed.analysis.lag == 1
    lagged = np.maximum(np.arange(len(s)) - 1, 0)
    change = pose_to_matrix(ad.actions[lagged, :7]) @ invert(pose_to_matrix(source.actions[s[lagged], :7]))
    cube_skill, plate_skill = parsed.segments[1], parsed.segments[3]
    assert clouds.shape == (len(ad.actions), source.point_clouds.shape[1], 3) and clouds.dtype == np.float32

    # Stages: to-do before the object's skill, doing until the cube is released, then done.
    np.testing.assert_array_equal(
        stages[:, 0], np.where(s < cube_skill.start, TODO, np.where(s < ev["release"], DOING, DONE))
    )
    np.testing.assert_array_equal(stages[:, 1], np.where(s < plate_skill.start, TODO, DOING))
    for k in (0, 1):
        assert {TODO, DOING} <= set(stages[:, k].tolist())
    assert DONE in stages[:, 0]

    # To-do: the source's points under the object's change.
    for k, name, skill in ((0, "cube", cube_skill), (1, "plate", plate_skill)):
        todo = np.flatnonzero(s < skill.start)
        expected = apply(transforms[k], src_pts[todo][:, idx[name]])
        np.testing.assert_allclose(clouds[todo][:, idx[name]], expected, rtol=0, atol=1e-6)
    # For frames before any skill that is the object's pose change applied to the first cloud.
    first = np.flatnonzero(s < cube_skill.start)
    np.testing.assert_allclose(
        clouds[first][:, idx["cube"]],
        np.broadcast_to(apply(transforms[0], source.point_clouds[0][idx["cube"]]), (len(first), len(idx["cube"]), 3)),
        rtol=0,
        atol=1e-6,
    )

    # Doing (held): in the skill frames of any object the cube moves with that skill's object
    # change (exactly, no lag); carried through the motion between them, with the EE change.
    # The robot keeps the lag model everywhere.
    out_skill = {seg.obj: seg for seg in ad.segments if seg.kind == "skill"}
    doing = np.flatnonzero(stages[:, 0] == DOING)
    expected_change = change.copy()
    for k, seg in out_skill.items():
        expected_change[seg.start : seg.end] = transforms[k]
    np.testing.assert_allclose(
        clouds[doing][:, idx["cube"]], apply(expected_change[doing], src_pts[doing][:, idx["cube"]]), rtol=0, atol=1e-6
    )
    carried = np.setdiff1d(doing, np.concatenate([np.arange(seg.start, seg.end) for seg in out_skill.values()]))
    assert len(carried) >= 5  # the transport motion
    np.testing.assert_allclose(
        clouds[carried][:, idx["cube"]], apply(change[carried], src_pts[carried][:, idx["cube"]]), rtol=0, atol=1e-6
    )
    np.testing.assert_allclose(clouds[:, idx["robot"]], apply(change, src_pts[:, idx["robot"]]), rtol=0, atol=1e-6)
    # The lag model differs from the skill change in the first frame of each skill (lag 1).
    for seg in out_skill.values():
        assert not np.allclose(change[seg.start], expected_change[seg.start], atol=1e-4)

    # Done: frozen where the hand left it, however the EE moves on ...
    done = np.flatnonzero(stages[:, 0] == DONE)
    assert len(done) >= 5 and np.linalg.norm(np.ptp(ad.actions[done, :3], axis=0)) > 0.1
    frozen = apply(expected_change[done[0]], src_pts[done[0]][idx["cube"]])
    for t in done:
        np.testing.assert_allclose(clouds[t][idx["cube"]], frozen, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(
        clouds[done][:, idx["cube"]], np.broadcast_to(clouds[done[0]][idx["cube"]], (len(done), len(idx["cube"]), 3))
    )
    # ... which is on the moved plate: released in the plate's skill, with the plate's change,
    # whether or not the arm's lag is modelled.
    r = done[0]
    assert out_skill[1].start <= r < out_skill[1].end
    np.testing.assert_allclose(frozen.mean(0)[:2], target[1, :2], atol=1e-6)
    no_lag = adapted(source, target, replace(PAPER_TIMING, tracking_lag=0))
    np.testing.assert_allclose(no_lag[4][r][idx["cube"]], clouds[r][idx["cube"]], atol=1e-6)

    # Proprio follows the EE change; the gripper opening is kept.
    obs = pose_to_matrix(source.agent_pos[s, :7])
    np.testing.assert_allclose(pose_to_matrix(agent[:, :7].astype(np.float64)), change @ obs, atol=1e-6)
    np.testing.assert_array_equal(agent[:, 7], source.agent_pos[s, 7].astype(np.float32))


def test_synthetic_proprio_trails_the_new_targets_as_the_arm_does(src):
    """In re-planned motions the EE is observed where a one-step-lag arm is: at the previous target.

    The paper's ``Â_t A_t^-1 o_t`` keeps the source's lag offset in the source's target frame,
    i.e. pointing along the *source's* motion; with the lag compensated, the synthetic EE is
    the adapted target of one step before, whatever the new motion's direction.
    """
    source, _, _ = src
    target = target_config()
    parsed, _, ad, agent, _, _ = adapted(source, target, PAPER_TIMING)
    assert np.array_equal(ad.source_frame, np.arange(len(ad.source_frame)))  # frame counts kept
    t = np.arange(1, len(ad.actions))
    np.testing.assert_allclose(agent[t, :3], ad.actions[t - 1, :3], atol=1e-5)
    assert np.all(quat_angle(agent[t, 3:7], ad.actions[t - 1, 3:7]) < 1e-4)
    # The paper's formula (lag 0) is off by up to a step's length wherever the new motion
    # turns away from the source's.
    paper = adapted(source, target, replace(PAPER_TIMING, tracking_lag=0))[3]
    off = np.linalg.norm(paper[t, :3] - ad.actions[t - 1, :3], axis=1)
    assert off.max() > 0.01
    assert estimate_tracking_lag(source) == 1


def test_zero_transform_reproduces_the_source_exactly(src):
    source, _, _ = src
    demo = generate(source, source.object_poses[None])[0]
    assert np.array_equal(demo.actions, source.actions.astype(np.float32))
    assert np.array_equal(demo.agent_pos, source.agent_pos.astype(np.float32))
    assert np.array_equal(demo.point_clouds, source.point_clouds)
    assert demo.source_index == 0 and np.array_equal(demo.target_poses, source.object_poses)


def test_source_records_reject_bad_shapes(src):
    source, _, _ = src
    with pytest.raises(GenerationError, match=r"source agent_pos must be \(T=\d+, 8\), got \(3, 8\)"):
        SourceDemo(
            source.actions,
            source.agent_pos[:3],
            source.point_clouds,
            source.first_frame_labels,
            source.object_poses,
            source.object_names,
        )
    no_plate = np.where(source.first_frame_labels == 2, 0, source.first_frame_labels)
    with pytest.raises(GenerationError, match=r"first-frame labels mark no point of object\(s\) \['plate'\]"):
        SourceDemo(
            source.actions, source.agent_pos, source.point_clouds, no_plate, source.object_poses, source.object_names
        )
    with pytest.raises(GenerationError, match=r"target must be \(K=2, 7\), got \(1, 7\)"):
        generate(source, source.object_poses[None, :1])


# --- determinism, targets, nearest source ---------------------------------------------------


def _assert_same_demos(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for name in ("actions", "agent_pos", "point_clouds", "target_poses", "stages"):
            assert np.array_equal(getattr(x, name), getattr(y, name)), name
        assert x.segments == y.segments and x.source_index == y.source_index


def test_generation_is_deterministic(src):
    source, _, _ = src
    targets = random_targets(WORKSPACE, 3, seed=7)
    _assert_same_demos(generate(source, targets), generate(source, targets))
    cfg = GenerationConfig(
        # An empty body: the EE point only (these targets put the fingers within 2 cm of the wall).
        obstacles=Obstacles(
            boxes=(BoxObstacle((-0.01, 0.5, 0.0), (0.01, 0.7, 0.2)),), clearance=0.02, body=np.zeros((0, 3))
        )
    )
    first = generate(source, targets, cfg)
    _assert_same_demos(first, generate(source, targets, cfg))
    # The obstacle changed the plan (the test would not notice a planner that is never called).
    assert not np.array_equal(first[0].actions, generate(source, targets)[0].actions)


def test_random_targets_are_seeded_and_valid():
    a, b, c = (random_targets(WORKSPACE, 20, seed=s) for s in (1, 1, 2))
    assert a.shape == (20, 2, 7)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    validate_targets(a, WORKSPACE)
    assert np.unique(a[:, :, :2].round(6), axis=0).shape[0] == 20
    with pytest.raises(ValueError, match="number of targets must be positive, got 0"):
        random_targets(WORKSPACE, 0, seed=0)


def test_grid_targets_cover_the_range_corners():
    cube_only = Workspace((ObjectRange("cube", (0.0, 0.54), (0.48, 0.48), 0.02, radius=0.03),))
    grid = grid_targets(cube_only, 9)
    assert grid.shape == (9, 1, 7)
    xy = {tuple(v) for v in grid[:, 0, :2].round(9).tolist()}
    corners = {(x, y) for x in (-0.24, 0.24) for y in (0.30, 0.78)}
    assert corners <= xy and (0.0, 0.54) in xy and len(xy) == 9
    assert {tuple(v) for v in grid_targets(cube_only, 4)[:, 0, :2].round(9).tolist()} == corners
    # Two objects: every configuration valid (no overlap), each object's corners reached.
    two = grid_targets(WORKSPACE, 30)
    assert two.shape == (30, 2, 7)
    validate_targets(two, WORKSPACE)
    for k, o in enumerate(WORKSPACE.objects):
        for corner in ((o.low[0], o.low[1]), (o.high[0], o.high[1])):
            assert np.any(np.all(np.isclose(two[:, k, :2], corner, atol=1e-9), axis=1)), (o.name, corner)


def test_perturb_targets_gives_nine_nearby_valid_targets():
    interior = [((0.10, 0.60), (-0.10, 0.60)), ((0.07, 0.63), (-0.12, 0.58)), ((0.13, 0.57), (-0.07, 0.62))]
    base = np.stack([target_config(c, 0.1, p, -0.2) for c, p in [((0.15, 0.65), (-0.10, 0.60)), *interior]])
    # The first target has the cube at its range's corner: its shifts are clipped into the range.
    out = perturb_targets(base, WORKSPACE)
    assert out.shape == (36, 2, 7)
    validate_targets(out, WORKSPACE)
    for i, config in enumerate(base):
        group = out[9 * i : 9 * (i + 1)]
        shift = group[:, :, :2] - config[None, :, :2]
        assert np.all(np.abs(shift) <= 0.015 + 1e-12)
        np.testing.assert_array_equal(group[:, :, 2:], np.broadcast_to(config[:, 2:], (9, 2, 5)))
        if i > 0:  # away from the edges: the full 3 x 3 grid of shifts, all objects together
            assert np.allclose(shift[:, 0], shift[:, 1], atol=1e-12)
            offsets = {tuple(v) for v in shift[:, 0].round(9).tolist()}
            assert offsets == {(dx, dy) for dx in (-0.015, 0.0, 0.015) for dy in (-0.015, 0.0, 0.015)}


def test_validate_targets_names_index_object_value_and_range():
    targets = random_targets(WORKSPACE, 3, seed=0)
    assert validate_targets(targets, WORKSPACE) is not None
    targets[2, 1, 1] = 0.9
    with pytest.raises(WorkspaceError) as err:
        validate_targets(targets, WORKSPACE)
    assert str(err.value) == (
        "target 2: object 'plate': y = 0.9000 is outside the allowed range [0.5500, 0.6500] (generation range)"
    )
    targets = random_targets(WORKSPACE, 3, seed=0)
    targets[1, 0, 3:] = WORKSPACE.objects[0].pose(0, 0, 0.9)[3:]
    with pytest.raises(
        WorkspaceError, match=r"^target 1: object 'cube': yaw = 0.9000 rad is outside the allowed range"
    ):
        validate_targets(targets, WORKSPACE)
    with pytest.raises(
        WorkspaceError, match=r"targets must be \(M, K=2, 7\) object poses \['cube', 'plate'\], got \(3, 7\)"
    ):
        validate_targets(targets[:, 0], WORKSPACE)


def test_nearest_source_is_chosen():
    s0 = build_source()[0]
    other_cube = np.array([0.06, 0.64, 0.02, 1.0, 0.0, 0.0, 0.0])
    s1 = build_source(cube_pose=other_cube, index=1)[0]
    assert nearest_source(target_config((0.07, 0.63), 0.0), [s0.object_poses, s1.object_poses]) == 1
    assert nearest_source(target_config((0.11, 0.59), 0.0), [s0.object_poses, s1.object_poses]) == 0
    demos = generate([s0, s1], np.stack([s1.object_poses, s0.object_poses]))
    assert [d.source_index for d in demos] == [1, 0]
    # Each target at a source's own configuration reproduces that source.
    assert np.array_equal(demos[0].actions, s1.actions.astype(np.float32))
    assert np.array_equal(demos[1].point_clouds, s0.point_clouds)
    with pytest.raises(GenerationError, match="no source demo given"):
        generate([], s0.object_poses[None])


def test_nearest_point_metric_measures_to_the_object_surface(src):
    from demogen_gym.generation.parsing import ee_object_distances

    source, _, _ = src
    centre, nearest = ee_object_distances(source, "centre"), ee_object_distances(source, "nearest")
    assert nearest.shape == centre.shape == (source.length, 2)
    assert np.all(nearest <= centre + 1e-9)  # the centre is never nearer than the nearest point
    segs = parse_segments(source, 0.06, metric="nearest")
    assert [s.kind for s in segs if s.kind == "skill"] == ["skill", "skill"]
    with pytest.raises(GenerationError, match="parse metric must be 'centre' or 'nearest'"):
        parse_segments(source, 0.03, metric="edge")


def test_generation_runs_without_any_simulator_installed():
    import subprocess
    import sys

    code = (
        "import sys\n"
        "for m in ('mujoco', 'metaworld', 'robosuite', 'mink'): sys.modules[m] = None\n"
        "import numpy as np\n"
        "from demogen_gym.generation import SourceDemo, generate\n"
        "t = 6\n"
        "act = np.tile([0, 0.6, 0.1, 1, 0, 0, 0, -1.0], (t, 1)); act[:, 2] = np.linspace(0.2, 0.02, t)\n"
        "pc = np.zeros((t, 8, 3), np.float32); pc[:, :4] = [0, 0.6, 0.02]; pc[:, 4:] = [0.3, 0.3, 0.3]\n"
        "lab = np.array([1, 1, 1, 1, 0, 0, 0, 0])\n"
        "src = SourceDemo(act, act.copy(), pc, lab, np.array([[0, 0.6, 0.02, 1, 0, 0, 0.0]]), ('cube',))\n"
        "tgt = np.array([[[0.1, 0.6, 0.02, 1, 0, 0, 0.0]]])\n"
        "d = generate(src, tgt)[0]\n"
        "assert 'mujoco' not in [k for k, v in sys.modules.items() if v is not None]\n"
        "print(round(float(d.actions[-1, 0]), 6))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "0.1"  # the last (skill) action moved with the cube


# --- the batched path against the per-target one ---------------------------------------------


def _assert_same_demo(a, b):
    for name in ("actions", "agent_pos", "point_clouds", "target_poses", "stages", "source_frame"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert a.segments == b.segments and a.source_index == b.source_index


@pytest.mark.parametrize(
    "cfg",
    [GenerationConfig(), PAPER_TIMING, GenerationConfig(tracking_lag=2, settle_steps=3, skill_lead=1)],
    ids=["default", "paper-timing", "lag-2"],
)
def test_batched_generation_equals_generate_one_bit_for_bit(src, cfg):
    source, _, _ = src
    targets = random_targets(WORKSPACE, 40, seed=3)
    targets[3] = source.object_poses  # nothing moves: the source motions, another frame layout
    targets[4, 0] = source.object_poses[0]  # the cube stays: the approach is the source's
    targets[5, 1] = source.object_poses[1]  # the plate stays: its skill keeps the source rows (batched)
    parsed = parse_source(source, cfg)
    got = list(generate_batch([parsed], targets, cfg, block=16))
    assert len(got) == len(targets)
    # Targets 3 and 4 really take the per-target path, the others the batched one.
    assert batchable(parsed.segments, object_transforms(source.object_poses, targets)).tolist() == [
        i not in (3, 4) for i in range(len(targets))
    ]
    for i, demo in enumerate(got):
        _assert_same_demo(demo, generate_one(parsed, targets[i], replace(cfg, seed=target_seed(cfg.seed, i))))


def test_batch_start_gives_the_tail_of_the_whole_run(src):
    source, _, _ = src
    targets = random_targets(WORKSPACE, 10, seed=5)
    parsed = parse_source(source, GenerationConfig())
    whole = list(generate_batch([parsed], targets, GenerationConfig(), block=4))
    tail = list(generate_batch([parsed], targets, GenerationConfig(), start=6, block=3))
    for a, b in zip(whole[6:], tail, strict=True):
        _assert_same_demo(a, b)


def test_batched_interpolation_rows_equal_the_one_pair_call():
    rng = np.random.default_rng(0)
    m = 200
    start = np.concatenate([rng.normal(size=(m, 3)), Rotation.random(m, random_state=1).as_quat(scalar_first=True)], 1)
    end = np.concatenate([rng.normal(size=(m, 3)), Rotation.random(m, random_state=2).as_quat(scalar_first=True)], 1)
    end[:5, 3:] = start[:5, 3:]  # the lerp branch of slerp
    end[5:10, 3:] = -start[5:10, 3:]  # the same rotation the other way round
    for alphas in (np.arange(7) / 7, (np.arange(7) + 1) / 8):
        batch = interpolate_pose_vectors_batch(start, end, alphas)
        for i in range(m):
            assert np.array_equal(batch[i], interpolate_pose_vectors(start[i], end[i], alphas))


def test_generate_plans_each_target_with_its_own_seed(src):
    # generate() and a resumed CLI run must plan target i alike: seed target_seed(S, i).
    source, _, _ = src
    targets = random_targets(WORKSPACE, 3, seed=7)
    cfg = GenerationConfig(
        seed=5,
        obstacles=Obstacles(
            boxes=(BoxObstacle((-0.01, 0.5, 0.0), (0.01, 0.7, 0.2)),), clearance=0.02, body=np.zeros((0, 3))
        ),
    )
    parsed = parse_source(source, cfg)
    demos = generate(source, targets, cfg)
    for i, demo in enumerate(demos):
        _assert_same_demo(demo, generate_one(parsed, targets[i], replace(cfg, seed=target_seed(5, i))))
    # The seed reaches the planner: the same target planned with another seed differs.
    other = generate_one(parsed, targets[1], replace(cfg, seed=target_seed(5, 0)))
    assert not np.array_equal(other.actions, demos[1].actions)
