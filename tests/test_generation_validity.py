"""Open-loop validity of generated demos in the simulator, where the timing of motions decides it.

Slow: each test collects a source and replays generated demos in MuJoCo.
"""

import gymnasium as gym
import numpy as np
import pytest

from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.experts.collect import collect
from demogen_gym.generation import GenerationConfig, generate
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset


@pytest.mark.slow
def test_far_edge_pickcube_demos_succeed_with_the_lead_in_and_settle(tmp_path):
    """Open-loop validity where the paper's timing fails: PickCube cubes at the far edge of the range.

    At y >= 0.75 the Sawyer converges slowly to its targets (the edge of its reach); with
    the motion re-planned straight to the grasp and no hold, the far finger comes down on
    the cube (measured: 2/10 succeed). The lead-in (the approach moves with the cube) and
    the hold before the grasp give 10/10.
    """
    src_path = tmp_path / "src.zarr"
    collect("DemoGen/PickCube-v0", episodes=1, seed=0, out=src_path, progress=False)
    ds = load_dataset(src_path)
    source = sources_from_dataset(ds)[0]
    cube = workspace_from_dataset(ds, "generation").objects[0]
    targets = np.stack(
        [[cube.pose(x, y, 0.0)] for y in (0.76, cube.high[1] - 0.005) for x in np.linspace(-0.2, 0.2, 5)]
    )
    threshold = float(ds.attrs[keys.ATTR_PARSE_DISTANCE])
    env = gym.make("DemoGen/PickCube-v0", workspace="generation", terminate_on_success=False).unwrapped
    env.render_observations = False
    wins = {}
    try:
        for name, cfg in (
            ("paper", GenerationConfig(parse_threshold=threshold, settle_steps=0, skill_lead=0)),
            ("default", GenerationConfig(parse_threshold=threshold)),
        ):
            wins[name] = 0
            for target, demo in zip(targets, generate(source, targets, cfg), strict=True):
                env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": target[0].tolist()}})
                success = False
                for action in demo.actions:
                    success = success or bool(env.step(action)[4][keys.IS_SUCCESS])
                wins[name] += success
    finally:
        env.close()
    assert wins["default"] == len(targets), wins
    assert wins["paper"] <= len(targets) // 2, wins  # the edge is where the paper's timing fails
