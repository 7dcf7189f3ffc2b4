"""Obstacle augmentation (#14.2): shapes, the sim's obstacles and contacts, fused clouds, planning clearance."""

from __future__ import annotations

import json

import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.obstacles import (
    Box,
    Cone,
    Cylinder,
    load_obstacles,
    obstacles_to_json,
    overlapping_obstacle,
    visible_points,
)
from demogen_gym.generation.visibility import PinholeCamera
from demogen_gym.geometry.camera import backproject
from demogen_gym.geometry.pose import pose_to_matrix

# A wall between PickCube's start pose (0, 0.6, 0.15) and the near half of its workspace.
WALL = {"type": "box", "low": [-0.06, 0.45, 0.0], "high": [0.06, 0.48, 0.1]}
SHAPES = [
    WALL,
    {"type": "cylinder", "centre": [0.18, 0.62, 0.05], "radius": 0.03, "height": 0.1},
    {"type": "cone", "base": [-0.18, 0.62, 0.0], "radius": 0.04, "height": 0.1},
]


# --- shapes ---------------------------------------------------------------------------
@pytest.mark.parametrize("shape", load_obstacles(SHAPES), ids=lambda s: s.kind)
def test_distance_to_the_solid_matches_open3d_on_its_mesh(shape):
    """The planner's analytic distance equals open3d's signed distance to the shape's mesh (0 inside)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(shape.mesh()))
    centre = np.asarray(shape.mesh().get_center())
    pts = centre + np.random.default_rng(0).uniform(-0.12, 0.12, (2000, 3))
    expected = np.maximum(scene.compute_signed_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy(), 0.0)
    got = shape.distance(pts)
    # The meshes are polygons (a cone of 32 sides, a cylinder of 64): up to R (1 - cos(pi/n)) apart.
    assert np.abs(got - expected).max() < 3e-4
    assert (got == 0).sum() > 20 and (got > 0.05).sum() > 20  # points inside and well outside


def test_shapes_load_from_lists_tables_and_files_and_round_trip(tmp_path):
    shapes = load_obstacles(SHAPES)
    assert [type(s) for s in shapes] == [Box, Cylinder, Cone]
    assert load_obstacles(json.loads(obstacles_to_json(shapes))) == shapes
    (tmp_path / "o.json").write_text(json.dumps(SHAPES))
    assert load_obstacles(tmp_path / "o.json") == shapes
    (tmp_path / "o.toml").write_text(
        "boxes = [{low = [-0.06, 0.45, 0.0], high = [0.06, 0.48, 0.1]}]\n"
        "cylinders = [{centre = [0.18, 0.62, 0.05], radius = 0.03, height = 0.1}]\n"
        "cones = [{base = [-0.18, 0.62, 0.0], radius = 0.04, height = 0.1}]\n"
    )
    assert load_obstacles(str(tmp_path / "o.toml")) == shapes
    assert load_obstacles(None) == ()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ([{"type": "sphere", "centre": [0, 0, 0]}], r"obstacles\[0\] must be a table with type one of"),
        ([{"type": "cone", "base": [0, 0, 0], "radius": 0.1}], r"obstacles\[0\] \(cone\) must have exactly the keys"),
        ([{**WALL, "low": [0, 0]}], r"obstacles\[0\].low must be \[x, y, z\]"),
        (
            [{"type": "cylinder", "centre": [0, 0, 0], "radius": -1, "height": 1}],
            r"obstacles\[0\].radius must be a posi",
        ),
        ([{**WALL, "high": [-0.1, 0.5, 0.1]}], r"box low must be < high on every axis"),
        ({"boxes": [{"low": [0, 0, 0]}]}, r"obstacles.boxes\[0\] \(box\) must have exactly the keys"),
        ({"spheres": []}, r"unknown obstacles keys \['spheres'\]"),
        ("missing.json", r"obstacles file 'missing.json' does not exist"),
    ],
)
def test_bad_shapes_fail_in_one_line_naming_the_entry(spec, message):
    with pytest.raises(ConfigError, match=message):
        load_obstacles(spec)


def test_bad_obstacle_file_is_named(tmp_path):
    (tmp_path / "o.json").write_text("[{")
    with pytest.raises(ConfigError, match=r"o.json' is not valid JSON"):
        load_obstacles(tmp_path / "o.json")
    (tmp_path / "o.yaml").write_text("[]")
    with pytest.raises(ConfigError, match=r"must end in .json or .toml"):
        load_obstacles(tmp_path / "o.yaml")


# --- the simulation -------------------------------------------------------------------
def _drive(env, target, steps):
    """Command one EE target (top-down, gripper open) for ``steps``; the EE path and per-step contacts."""
    obs, info = env.reset(seed=0, options={"object_poses": {"cube": [0.15, 0.38, 0.02, 1, 0, 0, 0]}})
    assert info[keys.INFO_OBSTACLE_CONTACTS] == 0
    path, contacts = [], []
    for _ in range(steps):
        action = np.concatenate([target, obs["agent_pos"][3:7], [-1.0]])
        obs, _, _, _, info = env.step(action)
        path.append(obs["agent_pos"][:3])
        contacts.append(info[keys.INFO_OBSTACLE_CONTACTS])
    return np.array(path), np.array(contacts)


def test_obstacle_is_a_static_geom_that_blocks_the_hand_and_counts_contacts(make_env):
    """Driven into the wall the hand stops at it and every step there counts contacts; without it, none."""
    # A block 6 cm thick (the mocap weld pushes a hand through a thin wall in time).
    block = {"type": "box", "low": [-0.06, 0.44, 0.0], "high": [0.06, 0.5, 0.1]}
    into_wall = np.array([0.0, 0.47, 0.05])
    env = make_env("DemoGen/PickCube-v0", obstacles=[block])
    path, contacts = _drive(env, into_wall, 50)
    assert contacts.dtype.kind == "i" and contacts[:3].max() == 0 and contacts[5:].min() >= 1
    assert path[:, 2].min() > 0.08  # held at the block's top (the open fingers straddle its edge)
    plain = make_env("DemoGen/PickCube-v0")
    free_path, free_contacts = _drive(plain, into_wall, 50)
    assert free_contacts.max() == 0
    assert free_path[-1, 2] < 0.05  # without the wall the hand goes down through where it stood
    # A motion clear of the wall never touches it.
    _, clear = _drive(env, np.array([0.2, 0.6, 0.1]), 30)
    assert clear.max() == 0


def test_obstacle_file_reaches_gym_make_and_its_spec(make_env, tmp_path):
    path = tmp_path / "obstacles.json"
    path.write_text(json.dumps(SHAPES))
    env = make_env("DemoGen/PickCube-v0", obstacles=str(path))
    assert env.unwrapped.obstacles == load_obstacles(SHAPES)
    assert env.spec.kwargs["obstacles"] == str(path)
    assert len(env.unwrapped._obstacle_contacts.geom_ids) == 3


def test_reset_keeps_sampled_objects_off_the_obstacles(make_env):
    # A block over the middle of the cube's range: plain resets put the cube there often.
    block = {"type": "box", "low": [-0.1, 0.44, 0.0], "high": [0.1, 0.64, 0.05]}
    env = make_env("DemoGen/PickCube-v0", obstacles=[block])
    shapes = env.unwrapped.obstacles
    for seed in range(30):
        _, info = env.reset(seed=seed)
        assert overlapping_obstacle(shapes, info[keys.OBJECT_POSES]["cube"], 0.03) is None
        assert info[keys.INFO_OBSTACLE_CONTACTS] == 0


def test_the_camera_sees_what_the_ray_cast_predicts(make_env):
    """visible_points (one ray per pixel) gives the obstacle pixels the sim renders, at the same density."""
    env = make_env("DemoGen/PickCube-v0", obstacles=SHAPES)
    env.reset(seed=0, options={"object_poses": {"cube": [0.15, 0.38, 0.02, 1, 0, 0, 0]}})
    u = env.unwrapped
    depth = u._observe()[keys.DEPTH]
    rendered = backproject(depth, u.camera_intrinsics, u.camera_extrinsics)
    rendered = rendered[u.task.crop.contains(rendered)]  # the point-cloud pipeline's crop (drops the table)
    on = np.min([s.distance(rendered) for s in u.obstacles], axis=0) < 0.002
    camera = PinholeCamera(u.camera_intrinsics, u.camera_extrinsics, u.camera.width, u.camera.height)
    predicted = visible_points(u.obstacles, camera, u.task.crop)
    assert abs(len(predicted) - on.sum()) <= 0.05 * on.sum()
    from scipy.spatial import cKDTree

    assert np.median(cKDTree(rendered[on]).query(predicted)[0]) < 0.002


def test_robosuite_lift_adds_the_obstacles_and_counts_contacts(make_env):
    wall = {"type": "box", "low": [-0.12, -0.06, 0.8], "high": [-0.09, 0.06, 0.9]}
    env = make_env("DemoGen/RobosuiteLift-v0", obstacles=[wall])
    obs, info = env.reset(seed=0)
    assert info[keys.INFO_OBSTACLE_CONTACTS] == 0
    contacts = []
    for _ in range(40):
        action = np.concatenate([[-0.105, 0.0, 0.83], obs["agent_pos"][3:7], [-1.0]])
        obs, _, _, _, info = env.step(action)
        contacts.append(info[keys.INFO_OBSTACLE_CONTACTS])
    assert max(contacts) >= 1
    assert obs["agent_pos"][2] > 0.9 - 0.01


# --- generation -----------------------------------------------------------------------
COLUMN = {
    "insert_points": True,
    "clearance": 0.02,
    "cylinders": [{"centre": [0.0, 0.49, 0.07], "radius": 0.025, "height": 0.14}],
}


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"cones": [{"base": [0, 0, 0], "radius": 0.1}]}, r"obstacles.cones\[0\] \(cone\) must have exactly the keys"),
        ({"cylinders": [{"centre": [0, 0, 0], "radius": 0, "height": 1}]}, r"obstacles.cylinders\[0\].radius must be"),
        ({"insert_points": "yes"}, r"obstacles.insert_points must be true or false, got 'yes'"),
        ({"file": "nowhere.json"}, r"obstacles file 'nowhere.json' does not exist"),
        ({"spheres": []}, r"unknown obstacles keys \['spheres'\]"),
    ],
)
def test_config_obstacles_table_is_checked_in_one_line(table, message):
    from demogen_gym.generation.config_schema import validate_config

    with pytest.raises(ConfigError, match=message):
        validate_config({"obstacles": table})


def test_targets_near_an_obstacle_are_redrawn_and_the_others_kept():
    from demogen_gym.envs.tasks.pick_cube import PickCube
    from demogen_gym.generation.obstacles import clear_targets
    from demogen_gym.generation.target_configurations import random_targets

    ws = PickCube.generation
    shapes = load_obstacles(COLUMN)
    targets = random_targets(ws, 200, seed=0)
    near = np.array([overlapping_obstacle(shapes, t[0], 0.03 + 0.06) is not None for t in targets])
    assert near.any()
    cleared = clear_targets(targets, ws, shapes, 0.06, seed=0)
    assert np.array_equal(cleared[~near], targets[~near])
    assert all(overlapping_obstacle(shapes, t[0], 0.03 + 0.06) is None for t in cleared)
    assert np.array_equal(cleared, clear_targets(targets, ws, shapes, 0.06, seed=0))
    ws.validate({"cube": cleared[near][0, 0]})  # redrawn inside the range


@pytest.fixture(scope="module")
def pick_source(tmp_path_factory):
    from demogen_gym.experts.collect import collect

    path = tmp_path_factory.mktemp("obstacles") / "src.zarr"
    collect("DemoGen/PickCube-v0", 1, 0, path, progress=False)
    return path


def _generated(pick_source, tmp_path, table, n=4):
    from demogen_gym.cli.generate import GenerateArgs, run_generation
    from demogen_gym.data.dataset import load_dataset

    out = tmp_path / f"gen_{len(list(tmp_path.iterdir()))}.zarr"
    run_generation(GenerateArgs(str(pick_source), n, "random", False, 0, {"obstacles": table}), out, progress=False)
    return out, load_dataset(out)


def test_planning_keeps_the_hand_and_the_held_cube_clear(pick_source, tmp_path):
    """Every commanded pose keeps the clearance for the EE point and the hand/cube body; the EE point alone does not."""
    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.generation.dataset_io import sources_from_dataset
    from demogen_gym.generation.motion_planning import Obstacles, source_body_points
    from demogen_gym.generation.pipeline import GenerationConfig, generate, parse_source
    from demogen_gym.generation.target_configurations import random_targets
    from demogen_gym.geometry.pose import pose_to_matrix

    source = sources_from_dataset(load_dataset(pick_source))[0]
    shapes = load_obstacles(COLUMN)
    parsed = parse_source(source, GenerationConfig())
    body = source_body_points(source, parsed.segments, parsed.analysis.lag)
    assert len(body) == 64 and np.ptp(body[:, 1]) > 0.08  # the open fingers span ~10 cm across y
    # Cubes behind the column, where the straight approach passes through it.
    from demogen_gym.envs.tasks.pick_cube import PickCube

    targets = random_targets(PickCube.generation, 12, seed=3)
    targets[:, 0, 1] = np.linspace(0.33, 0.37, 12)
    targets[:, 0, 0] = np.linspace(-0.04, 0.04, 12)
    with_body = Obstacles(boxes=shapes, clearance=0.02)
    ee_only = Obstacles(boxes=shapes, clearance=0.02, body=np.zeros((0, 3)))
    checked = Obstacles(boxes=shapes, clearance=0.02, body=body)
    worst = {}
    for name, obstacles in (("body", with_body), ("ee", ee_only)):
        demos = generate(source, targets, GenerationConfig(obstacles=obstacles))
        worst[name] = min(
            float(checked.pose_distance(pose_to_matrix(d.actions[:, :7].astype(float))).min()) for d in demos
        )
    assert worst["body"] >= 0.02 - 1e-9
    assert worst["ee"] < 0.02  # planning the EE point alone brings the fingers nearer than the clearance


# benchmarks/obstacles.py's PickCube cylinder, and the target (demo 224 of its 300) whose first
# plan kept the commanded hand 20.8 mm clear while the tracked left finger touched the cylinder.
CYLINDER = [{"type": "cylinder", "centre": [0.0, 0.49, 0.07], "radius": 0.025, "height": 0.14}]
CORNER_TARGET = [[-0.11602828796278229, 0.37494503106753235, 0.02, 1.0, 0.0, 0.0, 0.0]]


def test_tracked_hand_keeps_half_the_clearance_through_another_plan(pick_source, monkeypatch):
    """The arm trails its commands and cuts a plan's corners: generation re-plans until the tracked hand keeps clear."""
    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.generation import pipeline
    from demogen_gym.generation.dataset_io import sources_from_dataset
    from demogen_gym.generation.motion_planning import Obstacles
    from demogen_gym.generation.pipeline import GenerationConfig, generate_one, parse_source

    source = sources_from_dataset(load_dataset(pick_source))[0]
    parsed = parse_source(source, GenerationConfig())
    obstacles = Obstacles(boxes=load_obstacles(CYLINDER), clearance=0.02)
    config = GenerationConfig(obstacles=obstacles, seed=224)  # generate.py seeds target i's planner with seed + i
    body = pipeline.source_body_points(source, parsed.segments, parsed.analysis.lag)
    checked = Obstacles(boxes=obstacles.boxes, clearance=0.02, body=body)

    def tracked_gap(demo):
        return pipeline._tracked_gap(checked, demo.agent_pos, demo.segments, source)

    target = np.asarray(CORNER_TARGET)
    monkeypatch.setattr(pipeline, "_CLEARANCE_TRIES", 1)
    first = generate_one(parsed, target, config)
    monkeypatch.undo()
    kept = generate_one(parsed, target, config)
    assert tracked_gap(first) < 0.01 <= tracked_gap(kept)  # one plan: the tracked finger within 1 cm; kept: >= half
    # Every plan keeps the commanded hand clear; the kept one is another draw.
    for demo in (first, kept):
        assert checked.pose_distance(pose_to_matrix(demo.actions[:, :7].astype(float))).min() >= 0.02 - 1e-9
    assert not np.array_equal(first.actions, kept.actions)
    # The per-plan check predicts the proprio alone: the very values the full synthesis gives.
    from demogen_gym.generation.action_adaptation import object_transforms
    from demogen_gym.generation.observation_synthesis import synthesize_observations, synthesize_proprio
    from demogen_gym.geometry.pose import quat_conjugate, quat_multiply

    transforms = object_transforms(source.object_poses, target)
    quats = quat_multiply(target[:, 3:], quat_conjugate(source.object_poses[:, 3:]))
    obstacles_with_body = Obstacles(boxes=obstacles.boxes, clearance=0.02, body=body)
    plan = pipeline._plan(parsed, transforms, quats, config, obstacles_with_body)
    np.testing.assert_array_equal(plan.actions.astype(np.float32), kept.actions)
    full = synthesize_observations(
        source, parsed.analysis, plan.actions, plan.source_frame, transforms, plan.matrices, segments=plan.segments
    )[0]
    np.testing.assert_array_equal(
        synthesize_proprio(source, parsed.analysis, plan.actions, plan.source_frame, plan.matrices), full
    )


def test_fused_obstacle_is_in_every_frame_and_matches_the_sim(pick_source, tmp_path):
    """insert_points: N kept, the column's points in the frames, and the replay with the column agrees far better."""
    from demogen_gym.learning.validation import validate_dataset

    out, ds = _generated(pick_source, tmp_path, COLUMN)
    plain_table = {**COLUMN, "insert_points": False}
    out_plain, ds_plain = _generated(pick_source, tmp_path, plain_table)
    assert ds.attrs[keys.ATTR_OBSTACLES] == [s.to_dict() for s in load_obstacles(COLUMN)]
    shapes = load_obstacles(COLUMN)
    n = ds_plain.data[keys.DATA_POINT_CLOUD].shape[1]
    clouds = ds.data[keys.DATA_POINT_CLOUD][:]
    assert clouds.shape[1] == n
    on = np.min([s.distance(clouds.reshape(-1, 3)) for s in shapes], axis=0).reshape(len(clouds), n) < 0.003
    # The column is in the frames (the hand hides it from the camera in a few: a test of its own below).
    assert (on.sum(axis=1) >= 30).mean() > 0.7
    assert np.array_equal(ds.data[keys.DATA_ACTION][:], ds_plain.data[keys.DATA_ACTION][:])  # same plans
    fused, unfused = validate_dataset(out, progress=False), validate_dataset(out_plain, progress=False)
    assert fused["success_rate"] == 1.0 and fused["obstacle_contacts"] == 0
    assert fused["obstacles"] == ds.attrs[keys.ATTR_OBSTACLES]
    # Against the re-render with the column: the fused clouds are far nearer than the clouds without it.
    assert fused["chamfer_m"]["all"]["synthetic"] < 0.6 * unfused["chamfer_m"]["all"]["synthetic"]


def test_fused_points_hide_and_are_hidden_as_the_camera_sees():
    """A plane of scene points behind a box loses what the box hides; scene points in front hide the box."""
    from demogen_gym.generation.obstacles import fuse_obstacle_points
    from demogen_gym.geometry.camera import CameraSpec

    spec = CameraSpec(position=(0.0, 0.0, 1.0), lookat=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=64, height=64)
    camera = PinholeCamera(spec.intrinsics, spec.extrinsics, spec.width, spec.height)
    box = Box((-0.05, -0.05, 0.0), (0.05, 0.05, 0.1))
    seen = visible_points([box], camera)
    assert np.allclose(seen[:, 2], 0.1, atol=1e-5)  # only the top face faces a camera straight above
    # One ray per pixel: as many points as pixels the top face covers.
    f = spec.intrinsics[0, 0]
    side_px = 0.1 / 0.9 * f
    assert abs(len(seen) - side_px**2) < 4 * side_px + 4
    g = np.linspace(-0.3, 0.3, 24)
    floor = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    behind = np.concatenate([floor, np.zeros((len(floor), 1))], 1)  # z = 0: behind the box's top from above
    above = behind + [0.0, 0.0, 0.5]  # z = 0.5: in front of it
    for scene, box_visible in ((behind, True), (above, False)):
        fused = fuse_obstacle_points(scene[None].astype(np.float32), seen, camera)[0]
        assert fused.shape == scene.shape
        under_box = (np.abs(fused[:, 0]) < 0.045) & (np.abs(fused[:, 1]) < 0.045)
        on_top = np.isclose(fused[:, 2], 0.1, atol=1e-4) & under_box
        assert on_top.any() == box_visible
        if box_visible:  # the floor under the box is gone: nothing at z = 0 inside its footprint
            assert not (under_box & np.isclose(fused[:, 2], 0.0)).any()
