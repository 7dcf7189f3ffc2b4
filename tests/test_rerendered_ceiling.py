"""The re-rendering ceiling study: replaying a demo re-renders the observations the simulator gave it."""

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parents[1]))
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, load_dataset  # noqa: E402
from demogen_gym.data.layout import SINGLE_ARM  # noqa: E402
from demogen_gym.experts.collect import collect  # noqa: E402
from studies.rerendered_ceiling import rerendered_ceiling  # noqa: E402

ENV = "DemoGen/PickCube-v0"


def test_a_recorded_demo_rerendered_gets_back_its_own_observations(tmp_path):
    collect(ENV, episodes=1, seed=0, out=tmp_path / "src.zarr", progress=False)
    src = load_dataset(tmp_path / "src.zarr")
    ep = src.episode(0)
    # A "generated" dataset whose one demo is the recorded one, at its own configuration (target = initial).
    target = keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]
    fake = dataclasses.replace(ep, extras={**ep.extras, target: np.asarray(ep.initial_object_poses)})
    writer = DemoWriter.create(tmp_path / "gen.zarr", DatasetInfo(**src.info.__dict__), overwrite=True)
    writer.append(fake)
    writer.close()
    stats = rerendered_ceiling.rerender(tmp_path / "gen.zarr", tmp_path / "rendered.zarr")
    assert stats["episodes"] == 1 and stats["replay_successes"] == 1
    again = load_dataset(tmp_path / "rendered.zarr").episode(0)
    assert np.array_equal(again.action, ep.action)
    # The same reset (seed 0, the same poses) and the same actions: the simulator's own observations again.
    assert np.abs(again.agent_pos - ep.agent_pos).max() < 1e-4
    assert np.abs(again.point_cloud - ep.point_cloud).max() < 1e-4
    # With the simulator's labels of every point (the part mixes split the cloud by them).
    assert again.point_labels is not None and np.array_equal(again.point_labels, ep.point_labels)


def test_a_mix_takes_one_input_from_the_rendering_and_the_other_from_the_synthesis(tmp_path):
    collect(ENV, episodes=1, seed=0, out=tmp_path / "src.zarr", progress=False)
    src = load_dataset(tmp_path / "src.zarr")
    ep = src.episode(0)
    info = DatasetInfo(**src.info.__dict__)
    # "Synthetic": the recorded demo with its observations shifted; "rendered": the recorded demo itself.
    shifted = dataclasses.replace(ep, point_cloud=ep.point_cloud + 0.01, agent_pos=ep.agent_pos + 0.02)
    for name, episode in (("syn.zarr", shifted), ("ren.zarr", ep)):
        writer = DemoWriter.create(tmp_path / name, info, overwrite=True)
        writer.append(episode)
        writer.close()
    rerendered_ceiling.mix(tmp_path / "syn.zarr", tmp_path / "ren.zarr", tmp_path / "cloud.zarr", "cloud")
    rerendered_ceiling.mix(tmp_path / "syn.zarr", tmp_path / "ren.zarr", tmp_path / "proprio.zarr", "proprio")
    cloud, proprio = (load_dataset(tmp_path / f"{n}.zarr").episode(0) for n in ("cloud", "proprio"))
    assert np.array_equal(cloud.point_cloud, ep.point_cloud) and np.array_equal(cloud.agent_pos, shifted.agent_pos)
    assert np.array_equal(proprio.point_cloud, shifted.point_cloud) and np.array_equal(proprio.agent_pos, ep.agent_pos)
    assert np.array_equal(cloud.action, ep.action) and np.array_equal(proprio.action, ep.action)
    # Of the proprio only the EE position, or only its quaternion; the gripper stays synthetic.
    rerendered_ceiling.mix(tmp_path / "syn.zarr", tmp_path / "ren.zarr", tmp_path / "pos.zarr", "position")
    rerendered_ceiling.mix(tmp_path / "syn.zarr", tmp_path / "ren.zarr", tmp_path / "quat.zarr", "orientation")
    pos, quat = (load_dataset(tmp_path / f"{n}.zarr").episode(0).agent_pos for n in ("pos", "quat"))
    assert np.array_equal(pos[:, :3], ep.agent_pos[:, :3]) and np.array_equal(pos[:, 3:], shifted.agent_pos[:, 3:])
    assert np.array_equal(quat[:, 3:7], ep.agent_pos[:, 3:7])
    assert np.array_equal(quat[:, :3], shifted.agent_pos[:, :3]) and np.array_equal(quat[:, 7], shifted.agent_pos[:, 7])
    # Different demos are refused, naming the dataset and the episode.
    other = dataclasses.replace(ep, action=ep.action + 0.001)
    writer = DemoWriter.create(tmp_path / "other.zarr", info, overwrite=True)
    writer.append(other)
    writer.close()
    with pytest.raises(ValueError, match=r"other\.zarr: episode 0's actions"):
        rerendered_ceiling.mix(tmp_path / "syn.zarr", tmp_path / "other.zarr", tmp_path / "bad.zarr", "cloud")


def test_the_section_puts_the_mixes_of_a_task_and_seed_on_one_row(monkeypatch):
    monkeypatch.setattr(rerendered_ceiling, "table_successes", lambda *a: 19)

    def record(observation, successes):
        return {
            "task": ENV, "seed": 0, "observation": observation, "commit": "abc", "budget": 30000,
            "eval": {"successes": successes, "episodes": 20},
            "table_cell": {"successes": 13}, "dataset": {"replay_successes": 300, "episodes": 300, "seconds": 173.0},
        }  # fmt: skip

    gap = {"task": ENV, "commit": "def", "frames": 340, "rendered_mm": [5.5, 10.8], "carried_mm": [4.0, 4.7]}
    text = rerendered_ceiling.section(
        [record("rendered", 19), record("proprio", 14)], [gap | {"ee_position_mm": [4.4, 13.1]}]
    )
    row = next(line for line in text.splitlines() if line.startswith("| PickCube | 0"))
    assert (
        row == "| PickCube | 0 | 30,000 | 13/20 | 19/20 | … | 14/20 | … | … | … | … | … | … | 19/20 | 300/300 | 173 |"
    )
    assert "| PickCube | 340 | 5.5 / 10.8 | 4.0 / 4.7 | 4.4 / 13.1 |" in text and "Commit(s): abc, def;" in text


def test_a_part_mix_keeps_the_rendered_layout_and_takes_the_other_part_from_the_synthesis():
    rng = np.random.default_rng(0)
    rendered = rng.normal(size=(10, 3)).astype(np.float32)
    rendered_labels = np.array([0] * 6 + [1] * 3 + [2])
    synthetic = rng.normal(size=(10, 3)).astype(np.float32) + 5.0  # where a point came from is plain
    synthetic_labels = np.array([0] * 5 + [1] * 4 + [2])
    out, missing = rerendered_ceiling.part_cloud(rendered, rendered_labels, synthetic, synthetic_labels, "robot")
    assert missing == 0 and out.shape == rendered.shape
    assert np.array_equal(out[rendered_labels == 0], rendered[rendered_labels == 0])
    # Object 1's three slots: three distinct points of the synthesis's four of object 1; object 2's its one.
    mine = {tuple(p) for p in synthetic[synthetic_labels == 1]}
    took = [tuple(p) for p in out[rendered_labels == 1]]
    assert set(took) <= mine and len(set(took)) == 3
    assert np.array_equal(out[rendered_labels == 2], synthetic[synthetic_labels == 2])
    out, missing = rerendered_ceiling.part_cloud(rendered, rendered_labels, synthetic, synthetic_labels, "objects")
    assert np.array_equal(out[rendered_labels > 0], rendered[rendered_labels > 0])
    # Six robot slots from the synthesis's five robot points: all five, one of them twice.
    took = {tuple(p) for p in out[rendered_labels == 0]}
    assert took == {tuple(p) for p in synthetic[synthetic_labels == 0]}
    # A part the synthesis has no point of keeps the rendered points, and is counted.
    no_two = np.where(synthetic_labels == 2, 0, synthetic_labels)
    out, missing = rerendered_ceiling.part_cloud(rendered, rendered_labels, synthetic, no_two, "robot")
    assert missing == 1 and np.array_equal(out[rendered_labels == 2], rendered[rendered_labels == 2])


def test_the_synthesis_labels_are_its_segments_and_the_part_mixes_use_them(tmp_path):
    from demogen_gym.cli.generate import GenerateArgs, run_generation

    collect(ENV, episodes=1, seed=0, out=tmp_path / "src.zarr", progress=False)
    run_generation(GenerateArgs(str(tmp_path / "src.zarr"), 2, seed=0), tmp_path / "gen.zarr", progress=False)
    gen = load_dataset(tmp_path / "gen.zarr")
    labelled = list(rerendered_ceiling.synthesis_labels(tmp_path / "gen.zarr"))
    labels = [frames for _, frames in labelled]
    assert len(labels) == 2 and all(
        np.array_equal(ep.action, gen.episode(i).action) for i, (ep, _) in enumerate(labelled)
    )
    # Only the demos asked for: the same labels.
    assert [
        np.array_equal(f, labels[1]) for _, f in rerendered_ceiling.synthesis_labels(tmp_path / "gen.zarr", [1])
    ] == [True]
    for i, frames in enumerate(labels):
        ep = gen.episode(i)
        assert frames.shape == ep.point_cloud.shape[:2] and set(np.unique(frames)) == {0, 1}
        # At the first frame the cube's points are the 4 cm cube at its target, the robot's are not.
        cube = ep.point_cloud[0][frames[0] == 1]
        target = np.asarray(ep.extras[keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]])[0, :3]
        assert np.abs(cube - target).max() < 0.03
        assert np.abs(ep.point_cloud[0][frames[0] == 0] - target).max(axis=1).min() > 0.02
    rerendered_ceiling.rerender(tmp_path / "gen.zarr", tmp_path / "ren.zarr")
    ren = load_dataset(tmp_path / "ren.zarr")
    # A part mix needs the rendered side's labels: a dataset without them is refused, naming it.
    with pytest.raises(ValueError, match=r"gen\.zarr: no per-point labels"):
        rerendered_ceiling.mix(tmp_path / "gen.zarr", tmp_path / "gen.zarr", tmp_path / "bad.zarr", "robot")
    for part in ("robot", "objects"):
        missing = rerendered_ceiling.mix(tmp_path / "gen.zarr", tmp_path / "ren.zarr", tmp_path / f"{part}.zarr", part)
        mixed, real, syn = (d.episode(1) for d in (load_dataset(tmp_path / f"{part}.zarr"), ren, gen))
        kept = real.point_labels == (0 if part == "robot" else 1)
        assert missing == 0 and np.array_equal(mixed.point_cloud[kept], real.point_cloud[kept])
        assert np.array_equal(mixed.agent_pos, syn.agent_pos) and np.array_equal(mixed.action, syn.action)
        # The other part's slots hold synthetic points of that part.
        frame = 10
        other = ~kept[frame]
        syn_part = {tuple(p) for p in syn.point_cloud[frame][labels[1][frame] == (1 if part == "robot" else 0)]}
        assert {tuple(p) for p in mixed.point_cloud[frame][other]} <= syn_part
    # The rendered robot at the synthetic EE pose: the robot slots carried by S_t M_t^-1, the rest as `robot`.
    rerendered_ceiling.mix(tmp_path / "gen.zarr", tmp_path / "ren.zarr", tmp_path / "shape.zarr", "robot_shape")
    shape, robot = (load_dataset(tmp_path / f"{n}.zarr").episode(1) for n in ("shape", "robot"))
    real, syn, layout = ren.episode(1), gen.episode(1), gen.info.agent_pos_layout
    carried = rerendered_ceiling.carried_robot(
        real.point_cloud, real.point_labels, real.agent_pos, syn.agent_pos, layout
    )
    body = real.point_labels == 0
    assert np.allclose(shape.point_cloud[body], carried[body], atol=1e-6)
    assert np.array_equal(shape.point_cloud[~body], robot.point_cloud[~body])
    # The converse: the synthetic cloud, its robot points carried to the measured EE pose, its objects as they were.
    rerendered_ceiling.mix(tmp_path / "gen.zarr", tmp_path / "ren.zarr", tmp_path / "pose.zarr", "robot_pose")
    pose = load_dataset(tmp_path / "pose.zarr").episode(1)
    hand = labels[1] == 0
    to_real = rerendered_ceiling.carried_robot(syn.point_cloud, labels[1], syn.agent_pos, real.agent_pos, layout)
    assert np.allclose(pose.point_cloud[hand], to_real[hand], atol=1e-6)
    assert np.array_equal(pose.point_cloud[~hand], syn.point_cloud[~hand]) and np.array_equal(
        pose.agent_pos, syn.agent_pos
    )
    # The gap figures: the rendered hand carried to the synthetic pose lies nearer the synthetic points than as
    # rendered (the pose's share is removed), and the EE distance is the proprio's.
    gap = rerendered_ceiling.robot_gap(tmp_path / "gen.zarr", tmp_path / "ren.zarr", demo_every=1, frame_every=1)
    assert gap["frames"] == sum(gen.episode(i).length for i in range(2))
    assert gap["carried_mm"][0] < gap["rendered_mm"][0] and gap["ee_position_mm"][0] > 0
    # A run identity with more than the run's arguments (an arm model's file digest) still names the run.
    attrs = {k: gen.attrs[k] for k in DemoWriter.DERIVED_ATTRS if k in gen.attrs}
    attrs[keys.ATTR_GENERATION] = {**gen.attrs[keys.ATTR_GENERATION], "arm_model_sha256": None}
    writer = DemoWriter.create(tmp_path / "digest.zarr", DatasetInfo(**gen.info.__dict__), attrs=attrs)
    for i in range(2):
        writer.append(gen.episode(i))
    writer.close()
    again = rerendered_ceiling.synthesis_labels(tmp_path / "digest.zarr")
    assert all(np.array_equal(x, y) for (_, x), y in zip(again, labels, strict=True))
    # A dataset whose demos the run it names does not give back is refused, naming it and the episode.
    writer = DemoWriter.create_like(tmp_path / "edited.zarr", gen)
    writer.append(dataclasses.replace(gen.episode(0), action=gen.episode(0).action + 0.01))
    writer.close()
    with pytest.raises(ValueError, match=r"edited\.zarr: episode 0 generated again is not the stored demo"):
        list(rerendered_ceiling.synthesis_labels(tmp_path / "edited.zarr"))


def test_the_robot_is_carried_from_the_measured_ee_pose_to_the_synthetic_one():
    from demogen_gym.geometry.pose import quat_to_matrix, yaw_quat

    cloud = np.array([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.5], [2.0, 2.0, 2.0]]], np.float32)
    labels = np.array([[0, 0, 1]])
    measured = np.r_[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0][None].astype(np.float32)
    q = yaw_quat(np.pi / 2)
    synthetic = np.r_[0.1, 0.0, 0.0, q, 1.0][None].astype(np.float32)
    out = rerendered_ceiling.carried_robot(
        cloud, labels, measured, synthetic, SINGLE_ARM
    )  # EE position 0:3, quaternion 3:7
    expect = cloud[0, :2] @ quat_to_matrix(q).T + [0.1, 0.0, 0.0]
    assert np.allclose(out[0, :2], expect, atol=1e-6) and np.allclose(out[0, :2], [[0.1, 1.0, 0.0], [-0.9, 0.0, 0.5]])
    assert np.array_equal(out[0, 2], cloud[0, 2])  # an object's point stays
