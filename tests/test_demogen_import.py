"""Importing the DemoGen release's real-world source demos (flower, mug) and generating from them."""

import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from demogen_gym.cli.generate import GenerateArgs, load_config, run_generation
from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, MissingKeyError
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset
from demogen_gym.generation.pipeline import GenerationConfig, generate_one, parse_source
from demogen_gym.geometry.camera import project
from demogen_gym.geometry.pose import quat_angle
from demogen_gym.interop.demogen_import import (
    RELEASE_EXTRINSICS,
    RELEASE_INTRINSICS,
    RELEASE_RESOLUTION,
    ImportConfig,
    _read_mask,
    agent_pos_from_state,
    detect_alignment,
    import_demogen,
    labels_from_masks,
    main,
)
from demogen_gym.learning.visualize import plot_episode, plot_generation

# The release's demos are test data kept out of the repository: beside the checkout (../shared), named by
# DEMOGEN_REAL_DATA, or where this workplace keeps them (a clean clone elsewhere still finds them).
_PLACES = [
    *([Path(os.environ["DEMOGEN_REAL_DATA"])] if os.environ.get("DEMOGEN_REAL_DATA") else []),
    Path(__file__).resolve().parents[2] / "shared" / "demogen_real",
    Path("/work/shared/demogen_real"),
]
REAL = next((p for p in _PLACES if (p / "flower.zarr").exists()), _PLACES[0])
pytestmark = pytest.mark.skipif(
    not (REAL / "flower.zarr").exists(),
    reason=f"the DemoGen release's real-world demos are in none of {[str(p) for p in _PLACES]} (DEMOGEN_REAL_DATA)",
)

TASKS = {
    "flower": (["flowers tied with twine", "white vase"], [0, 6, 68, 83]),
    "mug": (["pink mug", "cup rack"], [0, 5, 39, 46]),
}


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    out = tmp_path_factory.mktemp("imported")
    results = {}
    for task, (objects, frames) in TASKS.items():
        results[task] = import_demogen(
            REAL / f"{task}.zarr", REAL / "sam_mask" / task, objects, frames, out / f"{task}.zarr"
        )
    return results


@pytest.mark.parametrize("task", TASKS)
def test_shapes_and_layout(imported, task):
    raw = zarr.open_group(str(REAL / f"{task}.zarr"), mode="r")
    ds = load_dataset(imported[task].path)
    t, n = raw["data/state"].shape[0], raw["data/point_cloud"].shape[1]
    assert ds.data[keys.DATA_AGENT_POS].shape == (t, 8)
    assert ds.data[keys.DATA_ACTION].shape == (t, 8)
    assert ds.data[keys.DATA_POINT_CLOUD].shape == (t, n, 6)
    np.testing.assert_array_equal(ds.episode_ends, raw["meta/episode_ends"][:])
    assert ds.info.object_names == tuple(TASKS[task][0])
    assert ds.info.env_id == keys.REAL_ROBOT_ENV_ID
    assert ds.info.camera_resolution == RELEASE_RESOLUTION
    np.testing.assert_allclose(ds.info.camera_extrinsics, RELEASE_EXTRINSICS)
    # Colours in [0, 1], xyz untouched.
    rgb = ds.data[keys.DATA_POINT_CLOUD][..., 3:]
    assert rgb.min() >= 0.0 and rgb.max() <= 1.0 and rgb.max() > 0.5
    np.testing.assert_array_equal(ds.data[keys.DATA_POINT_CLOUD][..., :3], raw["data/point_cloud"][..., :3])
    # agent_pos: unit quaternions of the Euler angles, gripper -1 open -> opening 1.
    pos = ds.data[keys.DATA_AGENT_POS]
    np.testing.assert_allclose(np.linalg.norm(pos[:, 3:7], axis=1), 1.0, atol=1e-6)
    state = raw["data/state"][:]
    np.testing.assert_array_equal(pos[:, 7], np.where(state[:, 6] < 0, 1.0, 0.0))
    np.testing.assert_allclose(pos[:, :3], state[:, :3], atol=1e-7)
    # The action's gripper command is the release's, +1 closing.
    np.testing.assert_array_equal(ds.data[keys.DATA_ACTION][:, 7], raw["data/action"][:, 6])
    # Manual segments and workspace stored; object poses on the base plane.
    lo, hi = TASKS[task][1][1], TASKS[task][1][2]
    assert ds.attrs[keys.ATTR_MANUAL_SEGMENTS][0] == [lo, hi]
    assert imported[task].action_mode == "delta"
    poses = ds.meta[keys.META_INITIAL_OBJECT_POSES]
    assert poses.shape == (3, 2, 7)
    np.testing.assert_array_equal(poses[..., 2:], np.tile([0.0, 1, 0, 0, 0], (3, 2, 1)))
    ws = workspace_from_dataset(ds)
    for k, o in enumerate(ws.objects):
        assert o.size == (0.2, 0.2)
        for e in range(3):
            ws.range_of(o.name).validate(poses[e, k])


def test_euler_to_quaternion_matches_scipy_xyz():
    from scipy.spatial.transform import Rotation

    state = np.array([[0.1, 0.2, 0.3, 1.5, 1.4, 0.0, -1.0], [0, 0, 0, 0.0, 0.0, 1.2, 1.0]])
    pos = agent_pos_from_state(state)
    for row, p in zip(state, pos, strict=True):
        expected = Rotation.from_euler("XYZ", row[3:6]).as_matrix()
        got = Rotation.from_quat(p[3:7], scalar_first=True).as_matrix()
        np.testing.assert_allclose(got, expected, atol=1e-6)
    np.testing.assert_array_equal(pos[:, 7], [1.0, 0.0])


@pytest.mark.parametrize("task", TASKS)
def test_absolute_actions_reach_the_next_state(imported, task):
    ds = load_dataset(imported[task].path)
    errs, steps, angles = [], [], []
    for i in range(ds.num_episodes):
        ep = ds.episode(i)
        errs.append(np.linalg.norm(ep.action[:-1, :3] - ep.agent_pos[1:, :3], axis=1))
        steps.append(np.linalg.norm(ep.agent_pos[1:, :3] - ep.agent_pos[:-1, :3], axis=1))
        angles.append(quat_angle(ep.action[:-1, 3:7], ep.agent_pos[1:, 3:7]))
    err, step, angle = (np.concatenate(v) for v in (errs, steps, angles))
    # Measured: 2.0 (flower) and 2.4 mm (mug) from the next state, against steps of 11-12 mm.
    assert err.mean() < 3e-3
    assert err.mean() < 0.25 * step.mean()
    assert np.degrees(angle.mean()) < 0.5


def test_already_absolute_actions_are_kept(tmp_path):
    """A release-layout zarr whose actions are the next state: detected and taken as they are."""
    raw = zarr.open_group(str(REAL / "mug.zarr"), mode="r")
    src = tmp_path / "abs.zarr"
    g = zarr.open_group(str(src), mode="w", zarr_format=2)
    state = raw["data/state"][:]
    ends = raw["meta/episode_ends"][:]
    action = state.copy()
    starts = np.concatenate([[0], ends[:-1]])
    for s, e in zip(starts, ends, strict=True):
        action[s : e - 1] = state[s + 1 : e]
    action[:, 6] = raw["data/action"][:, 6]
    for key, value in (
        ("data/state", state),
        ("data/action", action),
        ("data/point_cloud", raw["data/point_cloud"][:]),
        ("meta/episode_ends", ends),
    ):
        g.create_array(key, data=value)
    objects, frames = TASKS["mug"]
    result = import_demogen(src, REAL / "sam_mask" / "mug", objects, frames, tmp_path / "out.zarr")
    assert result.action_mode == "absolute"
    ds = load_dataset(result.path)
    np.testing.assert_allclose(ds.data[keys.DATA_ACTION][:, :3], action[:, :3], atol=1e-7)
    # Forcing the delta reading changes them: the mode matters.
    forced = import_demogen(
        src,
        REAL / "sam_mask" / "mug",
        objects,
        frames,
        tmp_path / "forced.zarr",
        config=ImportConfig(tuple(objects), tuple(frames), actions="delta", action_shift=0),
    )
    assert forced.action_mode == "delta"
    assert np.abs(load_dataset(forced.path).data[keys.DATA_ACTION][:, :3] - action[:, :3]).max() > 0.1


@pytest.mark.parametrize("task", TASKS)
def test_labels_cover_the_masked_objects(imported, task):
    ds = load_dataset(imported[task].path)
    objects = TASKS[task][0]
    for e in range(ds.num_episodes):
        ep = ds.episode(e)
        pts = ep.point_cloud[0, :, :3]
        masks = [_read_mask(REAL / "sam_mask" / task / str(e) / f"{name}.jpg", RELEASE_RESOLUTION) for name in objects]
        uv, z = project(pts, RELEASE_INTRINSICS, RELEASE_EXTRINSICS)
        px = np.floor(uv).astype(int)
        for k, mask in enumerate(masks, 1):
            on_mask = mask[px[:, 1], px[:, 0]] & (z > 0)
            later = np.zeros(len(pts), bool)
            for other in masks[k:]:
                later |= other[px[:, 1], px[:, 0]]
            mine = ep.first_frame_labels == k
            # Exactly the points on the mask (bar those a later object claims) are labelled k.
            np.testing.assert_array_equal(mine, on_mask & ~later)
            assert mine.sum() > 150
            # ... and they are one object: a compact cluster above the table, not scattered.
            extent = pts[mine, :2].max(0) - pts[mine, :2].min(0)
            assert np.all(extent < 0.3), extent
            centre = ep.initial_object_poses[k - 1, :2]
            np.testing.assert_allclose(centre, pts[mine, :2].astype(np.float64).mean(0), atol=1e-9)
    if task == "mug":
        # The share's README counts 226 pink-mug points on episode 0 (1 point of rounding apart).
        assert abs(int(imported[task].labelled_points[0, 0]) - 226) <= 2
    assert not np.any(labels_from_masks(np.array([[0.5, 0.0, 5.0]]), masks, RELEASE_INTRINSICS, RELEASE_EXTRINSICS))


@pytest.mark.parametrize("task", TASKS)
def test_pure_translation_moves_every_skill_frame_by_it(imported, task):
    ds = load_dataset(imported[task].path)
    cfg = GenerationConfig(manual_segments=tuple(tuple(r) for r in ds.attrs[keys.ATTR_MANUAL_SEGMENTS]))
    shift = np.array([0.06, -0.04, 0.0])
    for source in sources_from_dataset(ds):
        parsed = parse_source(source, cfg)
        target = source.object_poses.copy()
        target[:, :3] += shift
        demo = generate_one(parsed, target, cfg)
        checked = 0
        for seg in demo.segments:
            if seg.kind != "skill":
                continue
            for f in range(seg.start, seg.end):
                s = demo.source_frame[f]
                objects = parsed.analysis.group[s] > 0
                np.testing.assert_allclose(
                    demo.point_clouds[f][objects, :3], source.point_clouds[s][objects, :3] + shift, atol=1e-5
                )
                checked += int(objects.sum() > 100)
        assert checked >= 40  # every skill frame, each with the objects' points


def test_generate_and_visualize_the_import(imported, tmp_path):
    src = imported["flower"]
    assert load_config(src.config_path) == {"manual_segments": [[6, 68], [83, 102]]}
    out = tmp_path / "gen.zarr"
    args = GenerateArgs(str(src.path), 3, config=load_config(src.config_path))
    assert run_generation(args, out, progress=False) == 3
    gen = load_dataset(out)
    assert gen.num_episodes == 3 and gen.data[keys.DATA_POINT_CLOUD].shape[1:] == (1024, 6)
    ws = workspace_from_dataset(load_dataset(src.path))
    ws.validate(dict(zip(ws.names, gen.meta[keys.META_TARGET_OBJECT_POSES][0], strict=True)))
    for png in (plot_episode(src.path, 0, tmp_path / "src.png"), plot_generation(src.path, out, tmp_path / "gen.png")):
        assert png.stat().st_size > 20_000


def test_generate_uses_the_stored_parsing_frames_without_a_config(imported, tmp_path, capsys):
    src = imported["flower"]
    out = tmp_path / "gen.zarr"
    assert run_generation(GenerateArgs(str(src.path), 2), out, progress=False) == 2
    printed = capsys.readouterr().out
    assert "skill  [   6,   68)" in printed and "skill  [  83,  102)" in printed  # the release's parsing frames
    same = tmp_path / "same.zarr"
    run_generation(GenerateArgs(str(src.path), 2, config=load_config(src.config_path)), same, progress=False)
    np.testing.assert_array_equal(
        load_dataset(out).data[keys.DATA_ACTION][:], load_dataset(same).data[keys.DATA_ACTION][:]
    )


def test_cli_and_bad_inputs(tmp_path, capsys):
    objects, frames = TASKS["mug"]
    argv = ["--source", str(REAL / "mug.zarr"), "--masks", str(REAL / "sam_mask" / "mug"), "--objects", *objects]
    assert main([*argv, "--parsing-frames", *map(str, frames), "--out", str(tmp_path / "m.zarr")]) == 0
    assert "actions read as delta" in capsys.readouterr().out
    assert (tmp_path / "m.generate.toml").exists()
    # An existing output is refused without --overwrite.
    assert main([*argv, "--parsing-frames", *map(str, frames), "--out", str(tmp_path / "m.zarr")]) == 1
    assert "already exists" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*argv, "--parsing-frames", "0", "5", "--out", str(tmp_path / "x.zarr")])
    assert "two per object" in capsys.readouterr().err
    masks = tmp_path / "masks"
    shutil.copytree(REAL / "sam_mask" / "mug", masks)
    (masks / "1" / "cup rack.jpg").unlink()
    with pytest.raises(MissingKeyError, match=r"1/cup rack\.jpg: no such mask"):
        import_demogen(REAL / "mug.zarr", masks, objects, frames, tmp_path / "y.zarr")
    with pytest.raises(DatasetError, match="strictly increasing"):
        import_demogen(REAL / "mug.zarr", REAL / "sam_mask" / "mug", objects, [0, 39, 5, 46], tmp_path / "z.zarr")
    with pytest.raises(DatasetError, match="missing key 'data/state'"):
        import_demogen(imported_path_without_state(tmp_path), masks, objects, frames, tmp_path / "w.zarr")


def imported_path_without_state(tmp_path):
    g = zarr.open_group(str(tmp_path / "nostate.zarr"), mode="w", zarr_format=2)
    g.create_array("data/action", data=np.zeros((2, 7)))
    return tmp_path / "nostate.zarr"


def _release_copy(path, state, action, raw):
    g = zarr.open_group(str(path), mode="w", zarr_format=2)
    for key, value in (
        ("data/state", state),
        ("data/action", action),
        ("data/point_cloud", raw["data/point_cloud"][:]),
        ("meta/episode_ends", raw["meta/episode_ends"][:]),
    ):
        g.create_array(key, data=value)
    return path


@pytest.mark.parametrize("task", TASKS)
def test_alignment_of_the_shared_data_is_kept_and_stored(imported, task):
    """Shift 0 (the release's reading) fits within the tolerance and is kept; the exact fit is +1."""
    ds = load_dataset(imported[task].path)
    stored = ds.attrs[keys.ATTR_IMPORTED_FROM]
    assert stored["action_shift"] == 0 and stored["actions"] == "delta"
    assert 1.5e-3 < stored["alignment_mean_miss_m"] < 3e-3  # measured 2.0 (flower), 2.1 mm (mug)
    # Measured: each action is exactly the step that led to its own state (a miss of 0 at +1).
    assert stored["alignment_misses_m"]["delta +1"] < 1e-6
    assert imported[task].alignment.shift == 0


@pytest.mark.parametrize("task", TASKS)
def test_lagged_copy_is_realigned(imported, tmp_path, task):
    """Actions lagged by one more frame: shift 0 misses by 4-5 mm, the detected +2 reaches the next state."""
    raw = zarr.open_group(str(REAL / f"{task}.zarr"), mode="r")
    state, action, ends = raw["data/state"][:], raw["data/action"][:], raw["meta/episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    lagged = action.copy()
    for s, e in zip(starts, ends, strict=True):
        lagged[s + 1 : e] = action[s : e - 1]
        lagged[s, :6] = 0.0
    src = _release_copy(tmp_path / "lagged.zarr", state, lagged, raw)
    objects, frames = TASKS[task]
    result = import_demogen(src, REAL / "sam_mask" / task, objects, frames, tmp_path / "out.zarr")
    assert result.alignment.shift == 2 and result.alignment.mode == "delta"
    assert result.alignment.misses[("delta", 0)] > 4e-3 and result.alignment.mean_miss < 1e-6
    assert load_dataset(result.path).attrs[keys.ATTR_IMPORTED_FROM]["action_shift"] == 2
    # The same targets as the original read with its own exact shift (+1), but for each
    # episode's last two frames (no action after them in the lagged copy).
    same = import_demogen(
        REAL / f"{task}.zarr",
        REAL / "sam_mask" / task,
        objects,
        frames,
        tmp_path / "same.zarr",
        config=ImportConfig(tuple(objects), tuple(frames), action_shift=1),
    )
    a = load_dataset(result.path).data[keys.DATA_ACTION][:]
    b = load_dataset(same.path).data[keys.DATA_ACTION][:]
    keep = np.concatenate([np.arange(s, e - 2) for s, e in zip(starts, ends, strict=True)])
    np.testing.assert_array_equal(a[keep], b[keep])


def test_no_alignment_fits_is_refused_in_one_line(tmp_path, capsys):
    raw = zarr.open_group(str(REAL / "mug.zarr"), mode="r")
    state, action = raw["data/state"][:], raw["data/action"][:]
    scrambled = action[np.random.default_rng(0).permutation(len(action))]
    src = _release_copy(tmp_path / "scrambled.zarr", state, scrambled, raw)
    with pytest.raises(MalformedDatasetError, match="no action/state alignment fits"):
        detect_alignment(state, scrambled, raw["meta/episode_ends"][:])
    objects, frames = TASKS["mug"]
    argv = ["--source", str(src), "--masks", str(REAL / "sam_mask" / "mug"), "--objects", *objects]
    assert main([*argv, "--parsing-frames", *map(str, frames), "--out", str(tmp_path / "x.zarr")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no action/state alignment fits" in err and "tolerance 3.0 mm" in err
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.parametrize(
    ("key", "index", "value", "message"),
    [
        ("data/state", (5, 0), np.nan, "key 'data/state' episode 0 frame 5 holds nan (the release's arrays must"),
        ("data/action", (7, 2), np.inf, "key 'data/action' episode 0 frame 7 holds inf"),
        ("data/point_cloud", (3, 10, 1), np.nan, "key 'data/point_cloud' episode 0 frame 3 holds nan"),
        ("data/point_cloud", (3, 10, 1), 1e7, "has a position coordinate of 1e+07 m (more than 5.0 m"),
        ("data/state", (200, 1), -40.0, "key 'data/state' episode 1 frame 94 has a position coordinate of -40 m"),
    ],
)
def test_non_finite_or_absurd_release_values_are_refused_naming_key_episode_and_frame(
    tmp_path, key, index, value, message
):
    """Measured before: NaN states and clouds and 1e7 m points were imported without a word, inf actions
    ended in a misleading "no alignment fits"."""
    src = tmp_path / "damaged.zarr"
    shutil.copytree(REAL / "flower.zarr", src)
    array = zarr.open_group(str(src), mode="r+")[key]
    values = array[:]
    values[index] = value
    array[:] = values
    objects, frames = TASKS["flower"]
    with pytest.raises(MalformedDatasetError, match=re.escape(message)):
        import_demogen(src, REAL / "sam_mask" / "flower", objects, frames, tmp_path / "out.zarr")
    assert not (tmp_path / "out.zarr").exists()
