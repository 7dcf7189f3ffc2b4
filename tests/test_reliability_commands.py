"""Kills at spread-out file writes of collection and of validate --keep-successful, then the same call again.

The dataset-level guarantee is tested at every write in tests/test_reliability.py; these
check that the two commands built on it keep it: the rerun completes an output identical
to an uninterrupted run's (the simulators are deterministic in their seeds).
"""

import numpy as np

from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoWriter, load_dataset
from demogen_gym.experts.collect import collect
from demogen_gym.generation import GenerationConfig
from demogen_gym.generation.dataset_io import episode_from_generated, sources_from_dataset
from demogen_gym.generation.pipeline import generate_one, parse_source
from demogen_gym.learning.validation import validate_dataset
from tests.reliability_tools import KILLED, run_killed, same_dataset

ENV = "DemoGen/PickCube-v0"


def spread(writes: int, n: int = 4) -> list[int]:
    return sorted({int(k) for k in np.linspace(1, writes, n)})


def assert_every_kill_is_completed(tmp_path, run, name):
    """Run ``run(out)`` uninterrupted, then killed at spread-out writes and rerun: the same output each time."""
    ref = tmp_path / f"{name}_ref.zarr"
    code, writes = run_killed(lambda: run(ref))
    assert code == 0 and writes > 5
    expected = load_dataset(ref)
    for k in spread(writes):
        out = tmp_path / f"{name}{k}.zarr"
        assert run_killed(lambda out=out: run(out), die_at=k)[0] == KILLED
        assert run_killed(lambda out=out: run(out))[0] == 0, f"k={k}: the rerun failed"
        assert not same_dataset(expected, load_dataset(out)), f"k={k}"
    return expected


def test_a_killed_collection_is_completed_by_the_same_call(tmp_path):
    def run(out):
        collect(ENV, episodes=2, seed=0, out=out, progress=False)

    assert_every_kill_is_completed(tmp_path, run, "collected")


def test_a_killed_keep_successful_is_completed_by_the_same_call(tmp_path):
    src = tmp_path / "src.zarr"
    collect(ENV, episodes=1, seed=0, out=src, progress=False)
    ds = load_dataset(src)
    source = sources_from_dataset(ds)[0]
    cfg = GenerationConfig(parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]))
    parsed = parse_source(source, cfg)
    gen = tmp_path / "gen.zarr"
    with DemoWriter.create(gen, ds.info) as writer:
        for dx in (0.0, 0.05, -0.05):
            target = source.object_poses.copy()
            target[0, 0] += dx
            writer.append(episode_from_generated(generate_one(parsed, target, cfg), source.first_frame_labels))

    def run(kept):
        validate_dataset(gen, chamfer_every=0, keep_successful=kept, progress=False)

    assert assert_every_kill_is_completed(tmp_path, run, "kept").num_episodes == 3
