import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.exceptions import DatasetError
from demogen_gym.experts.collect import collect
from demogen_gym.generation import GenerationConfig
from demogen_gym.generation.dataset_io import episode_from_generated, sources_from_dataset
from demogen_gym.generation.pipeline import generate_one, parse_source
from demogen_gym.learning.validation import chamfer_distance, validate_dataset

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("val")
    src_path = tmp / "src.zarr"
    collect("DemoGen/PickCube-v0", episodes=1, seed=0, out=src_path, progress=False)
    ds = load_dataset(src_path)
    source = sources_from_dataset(ds)[0]
    cfg = GenerationConfig(parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]))
    parsed = parse_source(source, cfg)
    shifted = source.object_poses.copy()
    shifted[0, :2] += [0.06, 0.05]
    out = tmp / "gen.zarr"
    writer = DemoWriter.create(out, ds.info)
    for target in (source.object_poses, shifted):
        writer.append(episode_from_generated(generate_one(parsed, target, cfg), source.first_frame_labels))
    return src_path, out, tmp


def test_chamfer_distance_basics():
    a = np.random.default_rng(0).normal(size=(100, 3))
    assert chamfer_distance(a, a) == 0.0
    assert chamfer_distance(a, a + [0.01, 0, 0]) == pytest.approx(0.01, rel=1e-6)


def test_validation_replays_and_measures(generated, tmp_path):
    _, gen, _ = generated
    report = validate_dataset(gen, keep_successful=tmp_path / "kept.zarr", progress=False)
    assert report["episodes"] == 2 and report["successes"] == 2 and report["success_rate"] == 1.0
    zero, moved = report["per_episode"]
    # The untransformed demo is the source itself: synthetic clouds equal the re-rendered ones.
    assert zero["chamfer_mean"] == 0.0
    # A moved demo is close to what the simulator renders, within a few centimetres.
    assert 0.0 < moved["chamfer_mean"] < 0.04
    stages = report["chamfer_m"]
    assert {"all", "cube=to-do", "cube=doing"} <= set(stages)
    assert stages["all"]["frames"] == sum(load_dataset(gen).episode(i).length for i in range(2))
    assert load_dataset(tmp_path / "kept.zarr").num_episodes == 2


def test_floors_measure_or_say_they_cannot(generated):
    """The sampling floor never reads 0 for want of points; the one-step floor is the scene's own motion."""
    _, gen, _ = generated
    report = validate_dataset(gen, chamfer_every=1, progress=False, alternatives={"again": gen})
    for stage, row in report["chamfer_m"].items():
        # PickCube's crop holds ~250-620 points for 512 sampled: a floor only where it holds more.
        assert row["sampling_floor"] is None or row["sampling_floor"] > 0.0, stage
        assert 0 <= row["sampling_floor_frames"] <= row["frames"]
        assert row["one_step_floor"] > 0.0
        assert row["synthetic_over_one_step"] == pytest.approx(row["synthetic"] / row["one_step_floor"])
        # An alternative that is the same dataset is compared with the same render.
        assert row["again"] == pytest.approx(row["synthetic"])
    all_ = report["chamfer_m"]["all"]
    assert all_["sampling_floor_frames"] < all_["frames"]  # some frames hold fewer points than sampled
    # One control step of a moving arm changes the scene by millimetres, not centimetres.
    assert 0.0005 < all_["one_step_floor"] < 0.02


def test_alternatives_must_be_the_same_demos(generated, tmp_path):
    src, gen, _ = generated
    ds = load_dataset(gen)
    one = tmp_path / "one.zarr"
    writer = DemoWriter.create(one, ds.info)
    writer.append(ds.episode(0))
    with pytest.raises(DatasetError, match="alternative 'short' has 1 episodes"):
        validate_dataset(gen, progress=False, alternatives={"short": one})
    swapped = tmp_path / "swapped.zarr"
    writer = DemoWriter.create(swapped, ds.info)
    writer.append(ds.episode(1))
    writer.append(ds.episode(0))
    with pytest.raises(DatasetError, match="episode 0 is not the same demo"):
        validate_dataset(gen, progress=False, alternatives={"swapped": swapped})


def test_cli_writes_report_and_rejects_source_datasets(generated, tmp_path):
    src, gen, _ = generated
    report = tmp_path / "r.json"
    cmd = [
        sys.executable,
        str(ROOT / "scripts" / "validate.py"),
        "--dataset",
        str(gen),
        "--report",
        str(report),
        "--chamfer-every",
        "5",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "2/2 generated demos succeed open-loop" in proc.stdout
    assert json.loads(report.read_text())["successes"] == 2
    with pytest.raises(DatasetError, match="not a generated dataset"):
        validate_dataset(src, progress=False)


def test_source_vs_generated_picture(generated, tmp_path):
    from demogen_gym.learning.visualize import plot_generation

    src, gen, _ = generated
    report = validate_dataset(gen, chamfer_every=0, progress=False)
    out = plot_generation(src, gen, tmp_path / "gen.png", report=report)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
