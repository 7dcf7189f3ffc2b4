"""Action and proprio layouts as data (demogen_gym.data.layout) and their use end to end.

The non-8-D case is a fake 31-D dexterous dataset made from a real collected PickCube
episode: the gripper entry is replaced by 24 finger joints that flex with the gripper
command (each at its own scale, plus a small per-joint wobble, so that a copy is told apart
from a recomputation). Generated from it, the hand pose must be exactly what the 8-D
source gives, and the fingers the source's, copied.
"""

import json

import numpy as np
import pytest
import torch
import zarr

from benchmarks import layouts as layouts_benchmark
from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.data.layout import BIMANUAL, DEXTEROUS_HAND, SINGLE_ARM, Layout, Part, layout_from_attr
from demogen_gym.envs.synthetic_env import SyntheticDemoEnv
from demogen_gym.exceptions import GenerationError, LayoutError, MalformedDatasetError
from demogen_gym.experts.collect import collect
from demogen_gym.generation import GenerationConfig, generate
from demogen_gym.generation.action_adaptation import adapt_actions
from demogen_gym.generation.dataset_io import episode_from_generated, sources_from_dataset, workspace_from_dataset
from demogen_gym.generation.target_configurations import random_targets
from demogen_gym.geometry.pose import AGENT_POS_HIGH, AGENT_POS_LOW, GRIPPER, POSE, QUAT
from demogen_gym.interop.export import export_lerobot
from demogen_gym.learning.training import load_checkpoint, train
from demogen_gym.policies.dp3 import DP3Policy
from tests.test_dp3 import TINY as DP3_TINY

torch.set_num_threads(1)

FINGERS, HAND, SCALES = layouts_benchmark.FINGERS, layouts_benchmark.HAND, layouts_benchmark.SCALES


# --- the record -------------------------------------------------------------------------
def test_single_arm_is_the_layout_of_the_pose_module():
    assert SINGLE_ARM.dim == 8 and [p.name for p in SINGLE_ARM.parts] == ["ee_pose", "gripper"]
    pose = SINGLE_ARM.pose_part()
    assert pose.slice == POSE and pose.quaternion == QUAT and SINGLE_ARM.part("gripper").start == GRIPPER
    low, high = SINGLE_ARM.bounds()
    assert np.array_equal(low, AGENT_POS_LOW) and np.array_equal(high, AGENT_POS_HIGH)
    assert SINGLE_ARM.copied_columns.tolist() == [7] and SINGLE_ARM.quaternion_columns.tolist() == [3, 4, 5, 6]


def test_bimanual_and_dexterous_instances():
    assert BIMANUAL.dim == 16 and BIMANUAL.arms == ("left", "right")
    assert BIMANUAL.pose_part("right").slice == slice(8, 15) and BIMANUAL.hand_part("left").name == "left_gripper"
    assert BIMANUAL.quaternion_columns.tolist() == [3, 4, 5, 6, 11, 12, 13, 14]
    assert HAND.dim == 31 and HAND.part("finger_joints").slice == slice(7, 31)
    assert HAND.entry_names()[:2] == ["hand_pose.x", "hand_pose.y"] and HAND.entry_names()[-1] == "finger_joints.23"
    lo, hi = SINGLE_ARM.action_bounds([-0.5, 0.4, 0.0], [0.5, 1.0, 0.3])
    assert lo.tolist()[:3] == pytest.approx([-0.5, 0.4, 0.0]) and lo[3:].tolist() == [-1.0] * 5
    assert hi.tolist()[:3] == pytest.approx([0.5, 1.0, 0.3]) and hi[3:].tolist() == [1.0] * 5


@pytest.mark.parametrize("layout", [SINGLE_ARM, BIMANUAL, HAND, DEXTEROUS_HAND(1)])
def test_json_round_trip(layout):
    again = Layout.from_json(json.dumps(json.loads(layout.to_json())))
    assert again == layout and again.name == layout.name and hash(again) == hash(layout)
    assert layout_from_attr(layout.to_dict(), "x") == layout and layout_from_attr(layout.to_json(), "x") == layout


def test_bounds_round_trip_and_are_used():
    part = Part("finger_joints", "joints", 7, 2, low=(-0.1, 0.0), high=(1.6, 1.2))
    layout = Layout((Part("hand_pose", "ee_pose", 0, 7), part))
    assert Layout.from_dict(layout.to_dict()) == layout
    assert layout.bounds()[0][7:].tolist() == pytest.approx([-0.1, 0.0])


def pose(start=0, name="ee_pose", arm=""):
    return {"name": name, "kind": "ee_pose", "start": start, "size": 7, **({"arm": arm} if arm else {})}


@pytest.mark.parametrize(
    "value, match",
    [
        ({"parts": []}, r"needs at least one Part"),
        (
            {"parts": [pose(), {"name": "gripper", "kind": "gripper", "start": 8, "size": 1}]},
            r"starts at 8, expected 7",
        ),
        (
            {"parts": [pose(), {"name": "gripper", "kind": "gripper", "start": 6, "size": 1}]},
            r"starts at 6, expected 7",
        ),
        ({"parts": [pose(), pose(7)]}, r"part names must be unique, repeated: \['ee_pose'\]"),
        ({"parts": [pose(), {"name": "g", "kind": "suction", "start": 7, "size": 1}]}, r"kind must be one of"),
        ({"parts": [{"name": "ee_pose", "kind": "ee_pose", "start": 0, "size": 6}]}, r"has 7 entries, got size 6"),
        ({"parts": [{"name": "g", "kind": "gripper", "start": 0, "size": 1}]}, r"needs exactly one ee_pose part"),
        ({"parts": [pose(), pose(7, "other")]}, r"needs exactly one ee_pose part, got \['ee_pose', 'other'\]"),
        ({"parts": [pose(0, "l", "left"), pose(7, "r")]}, r"mixes parts of no arm"),
        ({"parts": [pose(0, "l", "middle")]}, r"arm must be one of"),
        ({"parts": [pose(), {"name": "j", "kind": "joints", "start": 7, "size": 0}]}, r"size must be an integer >= 1"),
        ({"parts": [{**pose(), "colour": "red"}]}, r"unknown keys \['colour'\]"),
        ({"parts": [{"name": "ee_pose", "kind": "ee_pose", "start": 0}]}, r"missing keys \['size'\]"),
        ({"parts": [pose()], "extra": 1}, r"unknown keys \['extra'\]"),
        ([1, 2], r"must be a JSON object with a 'parts' list"),
        ({"parts": [{**pose(), "low": [0.0] * 3}]}, r"low must be 7 finite numbers"),
        ({"parts": [{**pose(), "name": "ee pose"}]}, r"must be an identifier"),
    ],
)
def test_bad_layouts_give_one_line_errors(value, match):
    with pytest.raises(LayoutError, match=match) as err:
        Layout.from_dict(value)
    assert "\n" not in str(err.value)


def test_other_bad_inputs_give_one_line_errors():
    for bad in (0, -3, 2.0, True):
        with pytest.raises(LayoutError, match="n_fingers must be a positive integer"):
            DEXTEROUS_HAND(bad)
    with pytest.raises(LayoutError, match="not valid JSON"):
        Layout.from_json("{parts:")
    with pytest.raises(LayoutError, match=r"data.zarr: layout has unknown keys"):
        layout_from_attr({"parts": [], "x": 1}, "data.zarr")
    with pytest.raises(LayoutError, match=r"has no part 'wrist'; parts: \['ee_pose', 'gripper'\]"):
        SINGLE_ARM.part("wrist")
    with pytest.raises(LayoutError, match=r"has no arm 'left'"):
        SINGLE_ARM.pose_part("left")
    with pytest.raises(LayoutError, match=r"a gripper part and has no quaternion"):
        _ = SINGLE_ARM.part("gripper").quaternion
    with pytest.raises(LayoutError, match=r"action must have a last axis of 31 \(layout 'dexterous_hand_24'"):
        HAND.check(np.zeros(8), "action")


def test_closed_reads_a_gripper_and_a_hand():
    g = np.array([-1.0, -1.0, 1.0, 1.0, -1.0])
    arm = np.concatenate([np.zeros((5, 7)), g[:, None]], 1)
    assert SINGLE_ARM.closed(arm).tolist() == [False, False, True, True, False]
    hand = np.concatenate([np.zeros((5, 7)), np.outer((g + 1) / 2, SCALES)], 1)
    assert HAND.closed(hand).tolist() == [False, False, True, True, False]
    assert not HAND.closed(np.zeros((5, 31))).any()  # never flexes: never holds


# --- datasets ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pick_cube(tmp_path_factory):
    out = tmp_path_factory.mktemp("layout") / "pick_cube.zarr"
    collect("DemoGen/PickCube-v0", episodes=1, seed=0, out=out, progress=False)
    return out


@pytest.fixture(scope="module")
def dexterous(pick_cube, tmp_path_factory):
    """The 31-D hand dataset of benchmarks/layouts.py: PickCube's gripper replaced by 24 finger joints."""
    return layouts_benchmark.write_dexterous(pick_cube, tmp_path_factory.mktemp("layout") / "dexterous.zarr")


def test_layouts_are_stored_and_old_datasets_load_as_single_arm(pick_cube, dexterous, tmp_path):
    ds = load_dataset(dexterous)
    assert ds.info.action_layout == HAND and ds.info.agent_pos_layout == HAND
    assert ds.data[keys.DATA_ACTION].shape[1] == 31 and ds.attrs[keys.ATTR_ACTION_LAYOUT] == HAND.to_dict()
    src = load_dataset(pick_cube)
    assert src.info.action_layout == SINGLE_ARM and src.attrs[keys.ATTR_AGENT_POS_LAYOUT] == SINGLE_ARM.to_dict()
    # A dataset written before layouts were stored has neither attribute.
    import shutil

    old = tmp_path / "old.zarr"
    shutil.copytree(pick_cube, old)
    group = zarr.open_group(str(old), mode="r+")
    for attr in (keys.ATTR_ACTION_LAYOUT, keys.ATTR_AGENT_POS_LAYOUT):
        del group.attrs[attr]
    again = load_dataset(old)
    assert again.info.action_layout == SINGLE_ARM and again.info.agent_pos_layout == SINGLE_ARM
    np.testing.assert_array_equal(again.data[keys.DATA_ACTION], src.data[keys.DATA_ACTION])
    # A malformed or mismatching layout names the file and the attribute.
    group.attrs[keys.ATTR_ACTION_LAYOUT] = {"parts": [{"name": "ee_pose", "kind": "ee_pose", "start": 0, "size": 6}]}
    with pytest.raises(MalformedDatasetError, match=r"old.zarr: root attribute 'action_layout': .*got size 6") as err:
        load_dataset(old)
    assert "\n" not in str(err.value)
    group.attrs[keys.ATTR_ACTION_LAYOUT] = HAND.to_dict()
    with pytest.raises(MalformedDatasetError, match=r"'data/action' must be \(T, 31\) for its layout 'action_layout'"):
        load_dataset(old)


# --- generation ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def generated(pick_cube, dexterous):
    arm_ds, dex_ds = load_dataset(pick_cube), load_dataset(dexterous)
    targets = random_targets(workspace_from_dataset(arm_ds), 4, seed=3)
    config = GenerationConfig(seed=0)
    arm_src, dex_src = sources_from_dataset(arm_ds)[0], sources_from_dataset(dex_ds)[0]
    return arm_src, dex_src, generate([arm_src], targets, config), generate([dex_src], targets, config)


def test_dexterous_generation_moves_the_hand_pose_and_copies_the_fingers(generated):
    arm_src, dex_src, arm_demos, dex_demos = generated
    assert dex_src.action_layout == HAND and len(dex_demos) == 4
    # The fingers flex exactly where the gripper closes, so the parse and the grasp are the same.
    assert np.array_equal(HAND.closed(dex_src.actions), SINGLE_ARM.closed(arm_src.actions))
    for arm, dex in zip(arm_demos, dex_demos, strict=True):
        assert dex.actions.shape == (arm.length, 31) and dex.agent_pos.shape == (arm.length, 31)
        assert not np.allclose(dex.actions[:, :3], dex_src.actions[dex.source_frame, :3])  # it did move
        # The hand pose is transformed exactly as the single-arm EE pose, and so is everything seen.
        np.testing.assert_array_equal(dex.actions[:, :7], arm.actions[:, :7])
        np.testing.assert_array_equal(dex.agent_pos[:, :7], arm.agent_pos[:, :7])
        np.testing.assert_array_equal(dex.point_clouds, arm.point_clouds)
        np.testing.assert_array_equal(dex.stages, arm.stages)
        # The proprio's fingers are the source frame's, copied.
        s = dex.source_frame
        np.testing.assert_array_equal(dex.agent_pos[:, 7:], dex_src.agent_pos[s, 7:].astype(np.float32))
        # The commanded fingers are copied from the frame the gripper command is copied from:
        # the source frame, or for a motion's held end pose the last frame of its body.
        src_fingers = dex_src.actions[:, 7:].astype(np.float32)
        same = np.all(dex.actions[:, 7:] == src_fingers[s], axis=1)
        before = np.all(dex.actions[:, 7:] == src_fingers[np.maximum(s - 1, 0)], axis=1)
        holds = GenerationConfig().settle_steps * sum(
            a.kind == "motion" and b.kind == "skill" for a, b in zip(dex.segments, dex.segments[1:], strict=False)
        )
        assert np.all(same | before) and 0 < np.count_nonzero(~same) <= holds
        np.testing.assert_array_equal(arm.actions[same, 7], arm_src.actions[s[same], 7].astype(np.float32))


def test_generation_of_several_arms_is_refused_in_one_line(generated):
    arm_src = generated[0]
    actions = np.concatenate([arm_src.actions, arm_src.actions], 1)
    with pytest.raises(GenerationError, match=r"layout 'bimanual' has arms \['left', 'right'\]") as err:
        adapt_actions(actions, [], np.eye(4)[None], layout=BIMANUAL)
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def dexterous_generated(generated, dexterous, tmp_path_factory):
    _, dex_src, _, dex_demos = generated
    ds = load_dataset(dexterous)
    out = tmp_path_factory.mktemp("layout") / "dexterous_generated.zarr"
    with DemoWriter.create(out, ds.info) as w:
        w.append_many([episode_from_generated(d, dex_src.first_frame_labels) for d in dex_demos])
    return out


# --- DP3, SyntheticDemoEnv, exporters ------------------------------------------------------
def test_dp3_trains_on_the_31d_layout_and_keeps_its_quaternions_unscaled(dexterous_generated, tmp_path):
    cfg_in = {**DP3_TINY, "batch_size": 8, "lr_warmup_steps": 2}
    from demogen_gym.policies.dp3 import get_config

    result = train([dexterous_generated], tmp_path / "run", get_config("cpu", **cfg_in), 8 * 6, progress=False)
    assert result.steps == 6 and np.all(np.isfinite(result.losses))
    loaded = load_checkpoint(result.checkpoint)
    cfg = loaded.config
    assert cfg.action_dim == cfg.agent_pos_dim == 31 and cfg.action_layout == HAND and cfg.agent_pos_layout == HAND
    norm = loaded.policy.normalizer
    # Proprio quaternion: left as it is; action quaternion and every finger: data range -> [-1, 1].
    assert torch.equal(norm.agent_pos_scale[3:7], torch.ones(4)) and torch.equal(
        norm.agent_pos_center[3:7], torch.zeros(4)
    )
    ds = load_dataset(dexterous_generated)
    fingers_range = ds.data[keys.DATA_ACTION][:, 7:].max(0) - ds.data[keys.DATA_ACTION][:, 7:].min(0)
    torch.testing.assert_close(norm.action_scale[7:], torch.as_tensor(2.0 / fingers_range, dtype=torch.float32))
    torch.testing.assert_close(
        norm.agent_pos_scale[7:],
        torch.as_tensor(2.0 / np.ptp(ds.data[keys.DATA_AGENT_POS][:, 7:], axis=0), dtype=torch.float32),
    )
    obs = {
        keys.POINT_CLOUD: torch.as_tensor(ds.data[keys.DATA_POINT_CLOUD][None, :2]),
        keys.AGENT_POS: torch.as_tensor(ds.data[keys.DATA_AGENT_POS][None, :2]),
    }
    with torch.no_grad():
        out = loaded.policy.predict_action(obs, torch.Generator().manual_seed(0))
    assert tuple(out["action"].shape) == (1, cfg.n_action_steps, 31)
    # A config that names a layout of another width is refused in one line.
    with pytest.raises(ValueError, match=r"action_layout 'dexterous_hand_24' has 31 entries, but action_dim=8"):
        get_config("cpu", action_layout=HAND)
    assert DP3Policy(get_config("cpu", **cfg_in)).normalizer.unit_channels == {"action": (), "agent_pos": (3, 4, 5, 6)}


def test_synthetic_env_serves_the_31d_layout(dexterous_generated):
    env = SyntheticDemoEnv(dexterous_generated)
    assert env.spaces_source == "data"
    assert env.action_space.shape == (31,) and env.observation_space[keys.AGENT_POS].shape == (31,)
    low, high = HAND.bounds()
    assert np.array_equal(env.observation_space[keys.AGENT_POS].low, low)
    obs, info = env.reset(seed=0, options={keys.OPT_EPISODE: 1})
    assert obs[keys.AGENT_POS].shape == (31,) and obs in env.observation_space
    obs, reward, *_ = env.step(info[keys.INFO_EXPERT_ACTION])
    assert reward == 0.0 and obs in env.observation_space
    with pytest.raises(LayoutError, match=r"action must have a last axis of 31 \(layout 'dexterous_hand_24'"):
        env.step(np.zeros(8))
    env.close()


def test_lerobot_export_names_every_entry_by_its_part(dexterous_generated, tmp_path):
    out = export_lerobot(dexterous_generated, tmp_path / "lerobot", fps=10)  # a fake env id: no frequency to read
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["action"]["shape"] == [31]
    assert info["features"]["action"]["names"] == HAND.entry_names()
    assert info["features"]["observation.state"]["names"][7] == "finger_joints.0"


def test_env_spaces_follow_the_layouts():
    from demogen_gym.envs.spaces import action_space, observation_space

    reach_low, reach_high = (-0.5, 0.4, 0.05), (0.5, 1.0, 0.3)
    arm = action_space(reach_low, reach_high)  # SINGLE_ARM: the 8-D box as before
    assert arm.low.tolist() == pytest.approx([*reach_low, -1, -1, -1, -1, -1])
    assert arm.high.tolist() == pytest.approx([*reach_high, 1, 1, 1, 1, 1])
    box = observation_space(4, 5)[keys.AGENT_POS]
    assert np.array_equal(box.low, AGENT_POS_LOW) and np.array_equal(box.high, AGENT_POS_HIGH)
    hand = action_space(reach_low, reach_high, HAND)
    assert hand.shape == (31,) and hand.low[:3].tolist() == pytest.approx(reach_low)
    assert observation_space(4, 5, layout=HAND)[keys.AGENT_POS].shape == (31,)
    two = action_space(reach_low, reach_high, BIMANUAL)
    assert two.shape == (16,) and two.high[8:11].tolist() == pytest.approx(reach_high) and two.low[15] == -1


def test_the_sim_envs_declare_their_layout_and_collect_stores_it(pick_cube):
    import gymnasium as gym

    import demogen_gym  # noqa: F401 -- registers the ids

    env = gym.make("DemoGen/PickCube-v0")
    try:
        base = env.unwrapped
        assert base.action_layout == SINGLE_ARM and base.agent_pos_layout == SINGLE_ARM
        # The point-cloud wrappers pass agent_pos through and leave the layouts readable.
        assert env.get_wrapper_attr("agent_pos_layout") == SINGLE_ARM
        assert env.action_space.shape == (SINGLE_ARM.dim,)
        low, _ = SINGLE_ARM.action_bounds(base.action_space.low[:3], base.action_space.high[:3])
        assert np.array_equal(base.action_space.low, low)
    finally:
        env.close()
    assert load_dataset(pick_cube).attrs[keys.ATTR_ACTION_LAYOUT] == SINGLE_ARM.to_dict()


def test_grasp_readers_follow_the_layout(generated, pick_cube, dexterous):
    from demogen_gym.generation.motion_planning import source_body_points
    from demogen_gym.generation.parsing import parse_segments
    from demogen_gym.learning.visualize import key_frames

    arm_src, dex_src, _, _ = generated
    segments = parse_segments(arm_src, 0.05)
    assert any(s.kind == "skill" for s in segments)
    np.testing.assert_array_equal(
        source_body_points(dex_src, segments, lag=2), source_body_points(arm_src, segments, lag=2)
    )
    arm_ep, dex_ep = load_dataset(pick_cube).episode(0), load_dataset(dexterous).episode(0)
    frames = key_frames(arm_ep, 6)
    assert len(frames) > 2 and key_frames(dex_ep, 6, HAND) == frames


def test_generate_command_keeps_the_layouts(dexterous, tmp_path):
    from demogen_gym.cli.generate import main

    out = tmp_path / "generated.zarr"
    assert main(["--source", str(dexterous), "--n", "3", "--seed", "0", "--out", str(out)]) == 0
    ds = load_dataset(out)
    assert ds.num_episodes == 3 and ds.info.action_layout == HAND and ds.info.agent_pos_layout == HAND
    assert ds.data[keys.DATA_ACTION].shape[1] == ds.data[keys.DATA_AGENT_POS].shape[1] == 31
