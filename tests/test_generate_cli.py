"""scripts/generate.py end to end on a real PickCube source: output, resume, nearest source, bad inputs."""

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demogen_gym.cli.generate import GenerateArgs, main, make_targets, run_generation
from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.distributed import INSTALL_RAY
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, WorkspaceError
from demogen_gym.experts.collect import collect
from demogen_gym.generation import GenerationConfig, generate
from demogen_gym.generation.dataset_io import source_from_dataset, sources_from_dataset, workspace_from_dataset
from demogen_gym.generation.parsing import object_centres
from demogen_gym.generation.pipeline import generate_batch, generate_one, parse_source, target_seed
from demogen_gym.generation.source import GenerationError
from demogen_gym.generation.target_configurations import nearest_source, validate_targets

ROOT = Path(__file__).parents[1]

# Runs the CLI, but dies half-way through writing episode k (its point clouds are on disk,
# nothing of it is committed), the way a killed process would.
KILLED_RUN = f"""
import os, sys
from demogen_gym.data.dataset import DemoWriter
from demogen_gym.cli.generate import main

k = int(sys.argv[1])
append_many = DemoWriter.append_many
written = []

def dying_append_many(self, episodes):
    for episode in episodes:
        if len(written) == k:
            start = int(self._group[{keys.META_EPISODE_ENDS!r}][-1]) if self.num_episodes else 0
            self._append_rows({keys.DATA_POINT_CLOUD!r}, episode.point_cloud, start)
            os._exit(17)
        append_many(self, [episode])
        written.append(1)

DemoWriter.append_many = dying_append_many
sys.exit(main(sys.argv[2:]))
"""


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("src") / "pick_cube.zarr"
    collect("DemoGen/PickCube-v0", episodes=2, seed=0, out=out, progress=False)
    return out


def cli(src, out, *extra, n=4, seed=0):
    return main(["--source", str(src), "--n", str(n), "--seed", str(seed), "--out", str(out), *extra])


def assert_same_dataset(a, b):
    assert a.data.keys() == b.data.keys() and a.meta.keys() == b.meta.keys()
    for key in a.data:
        assert a.data[key].dtype == b.data[key].dtype and np.array_equal(a.data[key], b.data[key]), key
    for key in a.meta:
        assert a.meta[key].dtype == b.meta[key].dtype and np.array_equal(a.meta[key], b.meta[key]), key
    assert np.array_equal(a.episode_ends, b.episode_ends)
    assert a.attrs == b.attrs


def copy_source(source, tmp_path):
    dst = tmp_path / "copy.zarr"
    shutil.copytree(source, dst)
    return dst


def test_generate_writes_the_targets_from_the_nearest_source(source, tmp_path, capsys):
    out = tmp_path / "gen.zarr"
    assert cli(source, out, n=6, seed=0) == 0
    printed = capsys.readouterr().out
    assert "parse of source episode 0:\nmotion [   0," in printed and "skill  [" in printed
    assert f"{out}: 6 episodes (6 written now)" in printed

    src, gen = load_dataset(source), load_dataset(out)
    assert gen.num_episodes == 6 and gen.info.object_names == ("cube",) and gen.info.env_id == src.info.env_id
    assert gen.attrs[keys.ATTR_GENERATION] == {
        "source": str(source.resolve()),
        "n": 6,
        "mode": "random",
        "perturb": False,
        "seed": 0,
        "config": {},
    }
    assert gen.attrs[keys.ATTR_WORKSPACES] == src.attrs[keys.ATTR_WORKSPACES]
    targets = gen.meta[keys.META_TARGET_OBJECT_POSES]
    np.testing.assert_array_equal(targets, gen.meta[keys.META_INITIAL_OBJECT_POSES])
    validate_targets(targets, workspace_from_dataset(src))
    # The targets are the run's (deterministic) targets, each adapted from the nearest source.
    args = GenerateArgs(str(source), 6, seed=0)
    np.testing.assert_array_equal(targets, make_targets(args, workspace_from_dataset(src)))
    src_poses = list(src.meta[keys.META_INITIAL_OBJECT_POSES])
    chosen = gen.meta[keys.META_SOURCE_INDEX]
    assert chosen.tolist() == [nearest_source(t, src_poses) for t in targets]
    assert set(chosen.tolist()) == {0, 1}
    for i in range(6):
        ep = gen.episode(i)
        np.testing.assert_array_equal(ep.first_frame_labels, src.meta[keys.META_FIRST_FRAME_LABELS][chosen[i]])
        assert ep.seed == i and ep.step_extras["object_stages"].shape == (ep.length, 1)
        assert ep.point_cloud.shape[1:] == src.data[keys.DATA_POINT_CLOUD].shape[1:]
        # The to-do cube of the first frame sits at the target: the source's cube moved by the change.
        cube = ep.point_cloud[0][ep.first_frame_labels == 1]
        src_ep = src.episode(int(chosen[i]))
        src_cube = src_ep.point_cloud[0][src_ep.first_frame_labels == 1]
        shift = targets[i, 0, :3] - src_ep.initial_object_poses[0, :3]
        np.testing.assert_allclose(cube, src_cube + shift, atol=1e-6)


def test_target_at_a_source_configuration_reproduces_that_source(source):
    ds = load_dataset(source)
    sources = sources_from_dataset(ds)
    demos = generate(sources, np.stack([sources[1].object_poses, sources[0].object_poses]))
    for demo, s in zip(demos, (sources[1], sources[0]), strict=True):
        assert demo.source_index == s.index
        assert np.array_equal(demo.actions, s.actions.astype(np.float32))
        assert np.array_equal(demo.agent_pos, s.agent_pos.astype(np.float32))
        assert np.array_equal(demo.point_clouds, s.point_clouds)


def test_resume_after_a_kill_gives_the_uninterrupted_dataset(source, tmp_path):
    args = ["--source", str(source), "--n", "5", "--seed", "4", "--mode", "grid", "--perturb"]
    full, resumed = tmp_path / "full.zarr", tmp_path / "resumed.zarr"
    assert main([*args, "--out", str(full)]) == 0

    killed = subprocess.run(
        [sys.executable, "-c", KILLED_RUN, "2", *args, "--out", str(resumed)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert killed.returncode == 17, killed.stderr
    with pytest.raises(MalformedDatasetError, match="truncated or unfinished write"):
        load_dataset(resumed)  # the dead episode's rows are there, uncommitted
    assert load_dataset(resumed, repair=True).num_episodes == 2

    rerun = subprocess.run(
        [sys.executable, "scripts/generate.py", *args, "--out", str(resumed)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert rerun.returncode == 0, rerun.stderr
    assert f"{resumed}: 5 episodes (3 written now)" in rerun.stdout
    assert_same_dataset(load_dataset(full), load_dataset(resumed))

    # A finished run run again writes nothing and changes nothing.
    before = load_dataset(full)
    assert run_generation(GenerateArgs(str(source), 5, "grid", True, 4), full, progress=False) == 0
    assert_same_dataset(before, load_dataset(full))


def test_out_of_another_run_is_refused(source, tmp_path, capsys):
    out = tmp_path / "gen.zarr"
    assert cli(source, out, n=2, seed=0) == 0
    before = load_dataset(out)
    capsys.readouterr()
    assert cli(source, out, n=2, seed=1) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"error: {out}: exists and was made by a different run (")
    assert "use --overwrite or another --out" in err
    assert_same_dataset(before, load_dataset(out))
    assert cli(source, out, n=3, seed=0) == 1 and "different run" in capsys.readouterr().err
    # --overwrite starts over as the new run.
    assert cli(source, out, "--overwrite", n=2, seed=1) == 0
    assert load_dataset(out).attrs[keys.ATTR_GENERATION]["seed"] == 1


def test_unreadable_or_incomplete_source_is_reported(source, tmp_path, capsys):
    missing = tmp_path / "missing.zarr"
    assert cli(missing, tmp_path / "a.zarr") == 1
    assert capsys.readouterr().err.strip() == f"error: {missing}: no such dataset"
    assert not (tmp_path / "a.zarr").exists()

    junk = tmp_path / "junk.zarr"
    junk.write_text("not a dataset")
    assert cli(junk, tmp_path / "b.zarr") == 1
    assert f"error: {junk}: not a readable zarr group" in capsys.readouterr().err

    broken = copy_source(source, tmp_path)
    shutil.rmtree(broken / keys.DATA_AGENT_POS)
    assert cli(broken, tmp_path / "c.zarr") == 1
    assert capsys.readouterr().err.strip() == f"error: {broken}: missing key {keys.DATA_AGENT_POS!r}"
    assert not (tmp_path / "c.zarr").exists()


def test_source_without_workspace_is_reported(source, tmp_path, capsys):
    bare = copy_source(source, tmp_path)
    attrs = json.loads((bare / ".zattrs").read_text())
    del attrs[keys.ATTR_WORKSPACES]
    (bare / ".zattrs").write_text(json.dumps(attrs))
    assert cli(bare, tmp_path / "gen.zarr") == 1
    assert f"missing root attribute {keys.ATTR_WORKSPACES!r}['generation']" in capsys.readouterr().err


def test_source_without_first_frame_labels_is_reported(source, tmp_path, capsys):
    unlabelled = copy_source(source, tmp_path)
    shutil.rmtree(unlabelled / keys.META_FIRST_FRAME_LABELS)
    assert cli(unlabelled, tmp_path / "gen.zarr") == 1
    err = capsys.readouterr().err.strip()
    assert err == f"error: {unlabelled}: missing key {keys.META_FIRST_FRAME_LABELS!r}"
    # A dataset read without them (or with no object point labelled) cannot be a source.
    ds = load_dataset(source)
    meta = {k: v for k, v in ds.meta.items() if k != keys.META_FIRST_FRAME_LABELS}
    with pytest.raises(
        GenerationError, match=r"source has no first-frame point labels \('meta/first_frame_point_labels'\)"
    ):
        source_from_dataset(dataclasses.replace(ds, meta=meta), 0)
    zeros = {**ds.meta, keys.META_FIRST_FRAME_LABELS: np.zeros_like(ds.meta[keys.META_FIRST_FRAME_LABELS])}
    with pytest.raises(GenerationError, match="episode 1 has first-frame labels but no point is labelled as an object"):
        source_from_dataset(dataclasses.replace(ds, meta=zeros), 1)


def test_parse_without_skill_names_object_and_distance(source, tmp_path, capsys):
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({"parse_threshold": 0.001}))
    assert cli(source, tmp_path / "gen.zarr", "--config", str(cfg)) == 1
    s = source_from_dataset(load_dataset(source), 0)
    closest = np.linalg.norm(s.agent_pos[:, :3] - object_centres(s)[0], axis=1).min()
    assert closest > 0.001
    assert capsys.readouterr().err.strip() == (
        f"error: the parse finds no skill segment for object 'cube': the EE comes no closer than {closest:.3f} m "
        "to its centre (threshold 0.001 m)"
    )
    assert not (tmp_path / "gen.zarr").exists()


def test_bad_arguments_are_reported(source, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("parse_threshold = 0.05\nspeed = 2\n")
    assert cli(source, tmp_path / "gen.zarr", "--config", str(cfg)) == 1
    assert f"error: {cfg}: unknown config keys ['speed']" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        cli(source, tmp_path / "gen.zarr", n=0)
    assert stop.value.code == 2 and "--n must be positive, got 0" in capsys.readouterr().err
    ws = workspace_from_dataset(load_dataset(source))
    with pytest.raises(GenerationError, match="mode must be 'grid' or 'random', got 'spiral'"):
        make_targets(GenerateArgs(str(source), 3, mode="spiral"), ws)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("settle_steps", -2, "settle_steps must be an integer in [0, 1000], got -2"),
        ("settle_steps", 2.5, "settle_steps must be an integer in [0, 1000], got 2.5"),
        ("skill_lead", "auto", "skill_lead must be 'lag' or an integer in [0, 1000], got 'auto'"),
        ("skill_lead", -1, "skill_lead must be 'lag' or an integer in [0, 1000], got -1"),
    ],
)
def test_bad_timing_config_is_reported(source, tmp_path, capsys, key, value, message):
    cfg = tmp_path / "timing.json"
    cfg.write_text(json.dumps({key: value}))
    assert cli(source, tmp_path / "gen.zarr", "--config", str(cfg)) == 1
    assert capsys.readouterr().err.strip() == f"error: {message}"
    assert not (tmp_path / "gen.zarr").exists()


def test_timing_config_is_applied(source, tmp_path):
    """``settle_steps`` / ``skill_lead`` from a config file reach the generation: the paper's timing keeps lengths."""
    lengths = {}
    for name, cfg in (("paper", {"settle_steps": 0, "skill_lead": 0}), ("default", {"skill_lead": "lag"})):
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(cfg))
        assert cli(source, tmp_path / f"{name}.zarr", "--config", str(path), n=2) == 0
        ds = load_dataset(tmp_path / f"{name}.zarr")
        lengths[name] = np.diff(np.concatenate([[0], ds.episode_ends]))
    # The same targets from the same sources; PickCube has one motion, into its one skill.
    sources = sources_from_dataset(load_dataset(source))
    assert set(lengths["paper"]) <= {s.length for s in sources}
    np.testing.assert_array_equal(lengths["default"], lengths["paper"] + 10)


def test_target_outside_the_generation_range_is_reported(source):
    ws = workspace_from_dataset(load_dataset(source))
    targets = make_targets(GenerateArgs(str(source), 3, seed=0), ws)
    targets[1, 0, 0] = 0.5
    with pytest.raises(WorkspaceError) as err:
        validate_targets(targets, ws)
    lo, hi = ws.objects[0].low[0], ws.objects[0].high[0]
    assert str(err.value) == (
        f"target 1: object 'cube': x = 0.5000 is outside the allowed range [{lo:.4f}, {hi:.4f}] (generation range)"
    )


def test_cli_output_is_the_library_generate_of_the_same_targets(source, tmp_path):
    # One generation loop: generate.py --seed S writes generate(sources, targets, seed=S).
    out = tmp_path / "gen.zarr"
    assert cli(source, out, "--commit-every", "2", n=5, seed=3) == 0
    ds, gen = load_dataset(source), load_dataset(out)
    targets = make_targets(GenerateArgs(str(source), 5, seed=3), workspace_from_dataset(ds))
    cfg = GenerationConfig(
        parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]),
        parse_metric=str(ds.attrs.get(keys.ATTR_PARSE_METRIC, "centre")),
        seed=3,
    )
    demos = generate(sources_from_dataset(ds), targets, cfg)
    assert gen.num_episodes == len(demos) == 5
    for i, demo in enumerate(demos):
        ep = gen.episode(i)
        assert np.array_equal(ep.action, demo.actions) and np.array_equal(ep.agent_pos, demo.agent_pos)
        assert np.array_equal(ep.point_cloud, demo.point_clouds) and ep.seed == i


def test_batched_generation_equals_generate_one_on_a_real_source(source):
    ds = load_dataset(source)
    parsed = [parse_source(s, GenerationConfig()) for s in sources_from_dataset(ds)]
    targets = make_targets(GenerateArgs(str(source), 24, seed=1), workspace_from_dataset(ds))
    poses = [p.source.object_poses for p in parsed]
    for i, demo in enumerate(generate_batch(parsed, targets, GenerationConfig(seed=2), block=10)):
        ref = generate_one(
            parsed[nearest_source(targets[i], poses)], targets[i], GenerationConfig(seed=target_seed(2, i))
        )
        for name in ("actions", "agent_pos", "point_clouds", "stages", "source_frame"):
            assert np.array_equal(getattr(demo, name), getattr(ref, name)), (i, name)
        assert demo.segments == ref.segments and demo.source_index == ref.source_index


def test_two_ray_workers_write_the_dataset_of_one_process(source, tmp_path):
    ray = pytest.importorskip("ray")
    one, two = tmp_path / "one.zarr", tmp_path / "two.zarr"
    # 40 targets: two tasks of BATCH_TARGETS, so both workers produce part of the output.
    assert cli(source, one, n=40, seed=2) == 0
    try:
        assert cli(source, two, "--workers", "2", n=40, seed=2) == 0
    finally:
        ray.shutdown()  # the local Ray would otherwise run until the test session ends
    assert_same_dataset(load_dataset(one), load_dataset(two))


def test_workers_without_ray_say_install_the_extra_in_one_line(source, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as when it is not installed
    assert cli(source, tmp_path / "a.zarr", "--workers", "2") == 1
    err = capsys.readouterr().err.strip()
    assert err == f"error: {INSTALL_RAY}" and "install the ray extra" in err
    assert not (tmp_path / "a.zarr").exists()
    assert cli(source, tmp_path / "b.zarr", "--workers", "1") == 0  # one worker needs no Ray


def test_an_identified_arm_from_a_real_calibration_run_reaches_the_generation(source, tmp_path, capsys):
    """``scripts/identify_arm.py`` on PickCube, then ``arm_model`` in the config: observations change, actions not."""
    from demogen_gym.cli.identify_arm import main as identify

    arm = tmp_path / "arm.json"
    assert identify(["--source", str(source), "--out", str(arm), "--n", "3", "--taps", "10"]) == 0
    assert f"{arm}: " in capsys.readouterr().out
    cfg = tmp_path / "arm_cfg.json"
    cfg.write_text(json.dumps({"arm_model": str(arm)}))
    assert cli(source, tmp_path / "arm.zarr", "--config", str(cfg), n=2) == 0
    assert cli(source, tmp_path / "plain.zarr", n=2) == 0
    a, b = load_dataset(tmp_path / "arm.zarr"), load_dataset(tmp_path / "plain.zarr")
    np.testing.assert_array_equal(a.data[keys.DATA_ACTION][:], b.data[keys.DATA_ACTION][:])
    moved = np.linalg.norm(a.data[keys.DATA_AGENT_POS][:, :3] - b.data[keys.DATA_AGENT_POS][:, :3], axis=1)
    assert 0 < np.median(moved) < 0.02  # a few mm: another model of the same arm
    # A model edited after the run is another run: the output is not resumed under it.
    doc = json.loads(arm.read_text())
    doc["weights"][0][0] += 1e-3
    arm.write_text(json.dumps(doc))
    capsys.readouterr()
    assert cli(source, tmp_path / "arm.zarr", "--config", str(cfg), n=2) == 1
    assert "exists and was made by a different run" in capsys.readouterr().err
    # A model of another env is refused, naming both.
    doc["env_id"] = "DemoGen/StackCube-v0"
    arm.write_text(json.dumps(doc))
    assert cli(source, tmp_path / "other.zarr", "--config", str(cfg), n=2) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: arm_model {arm}: identified in DemoGen/StackCube-v0, but the source")
    assert "DemoGen/PickCube-v0" in err
    cfg.write_text(json.dumps({"arm_model": str(tmp_path / "none.json")}))
    assert cli(source, tmp_path / "none.zarr", "--config", str(cfg), n=2) == 1
    assert "none.json: arm model file not found" in capsys.readouterr().err


def test_save_demos_of_generate_writes_what_generate_py_writes(source, tmp_path, capsys):
    from demogen_gym.generation import config_for_dataset, save_demos

    assert cli(source, tmp_path / "cli.zarr", n=5, seed=3) == 0
    by_cli = load_dataset(tmp_path / "cli.zarr")
    ds = load_dataset(source)
    targets = np.asarray(by_cli.meta[keys.META_TARGET_OBJECT_POSES])
    # The dataset's own parse (its parse_distance / parse_metric attributes) when no config is given.
    assert config_for_dataset(ds, seed=3).parse_threshold == float(ds.attrs[keys.ATTR_PARSE_DISTANCE])
    demos = generate(ds, targets, config_for_dataset(ds, seed=3))
    assert all(d.point_clouds.base is None and d.actions.base is None for d in demos)  # owned, not block views
    save_demos(demos, tmp_path / "api.zarr", like=ds)
    by_api = load_dataset(tmp_path / "api.zarr")
    identity = {keys.ATTR_GENERATION, "generation_inputs"}  # what only a run of the command has
    assert set(by_cli.attrs) - set(by_api.attrs) <= identity
    assert_same_dataset(
        dataclasses.replace(by_cli, attrs={k: v for k, v in by_cli.attrs.items() if k not in identity}), by_api
    )
    with pytest.raises(Exception, match="exists"):
        save_demos(demos, tmp_path / "api.zarr", like=ds)


def test_the_source_is_read_once_and_the_output_not_again_for_its_summary(source, tmp_path, monkeypatch, capsys):
    """The input check's load serves the generation; the summary line reads the counts alone."""
    import demogen_gym.cli.generate as generate_cli
    import demogen_gym.data.dataset as dataset_module

    loads = []
    real = dataset_module.load_dataset

    def counting(path, *args, **kwargs):
        loads.append(Path(path).resolve())
        return real(path, *args, **kwargs)

    monkeypatch.setattr(dataset_module, "load_dataset", counting)
    monkeypatch.setattr(generate_cli, "load_dataset", counting)
    out = tmp_path / "g.zarr"
    assert cli(source, out, n=3) == 0
    assert loads == [Path(source).resolve()]
    ds = load_dataset(out)
    assert f"{out}: 3 episodes (3 written now), {ds.num_steps} obs-action pairs" in capsys.readouterr().out


def test_dataset_size_is_what_a_load_counts_and_refuses_a_non_dataset(source, tmp_path):
    from demogen_gym.data.dataset import DemoWriter, dataset_size

    ds = load_dataset(source)
    assert dataset_size(source) == (ds.num_episodes, ds.num_steps)
    out = tmp_path / "d.zarr"
    with DemoWriter.create_like(out, ds) as w:
        w.append(ds.episode(0))
        w._append_rows(keys.META_EPISODE_ENDS, np.array([10**6]), 1)  # an unfinished commit's ends
    assert dataset_size(out) == (1, ds.episode(0).length)
    (tmp_path / "plain").mkdir()
    with pytest.raises(DatasetError, match="plain: not a dataset"):
        dataset_size(tmp_path / "plain")
