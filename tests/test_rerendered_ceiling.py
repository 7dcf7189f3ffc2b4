"""benchmarks/rerendered_ceiling.py: replaying a demo re-renders the observations the simulator gave it."""

import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
from benchmarks import rerendered_ceiling  # noqa: E402
from demogen_gym import keys  # noqa: E402
from demogen_gym.collect import collect  # noqa: E402
from demogen_gym.dataset import DatasetInfo, DemoWriter, load_dataset  # noqa: E402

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
