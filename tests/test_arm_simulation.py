"""The simulated arm against the simulator's own execution of the same targets.

Ground truth is the task env itself: the targets executed open-loop from the reset, with the
objects where the generated demo puts them, and the EE pose read before every step (what the
env's proprio and a re-rendering would hold). The simulated arm must be that pose without
the scene, and a demo generated with it must carry it.
"""

import pickle
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.cli.generate import GenerateArgs, setup_generation
from demogen_gym.data import keys
from demogen_gym.exceptions import ConfigError
from demogen_gym.experts.collect import collect
from demogen_gym.generation.config_schema import validate_config
from demogen_gym.generation.pipeline import generate_one, target_seed
from demogen_gym.generation.target_configurations import random_targets
from demogen_gym.geometry.pose import quat_angle
from demogen_gym.robots.arm_simulation import SimulatedArm

ENV_ID = "DemoGen/PickCube-v0"


@pytest.fixture(scope="module")
def source_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("simarm") / "source.zarr"
    collect(ENV_ID, episodes=1, seed=0, out=path, progress=False)
    return path


def executed(actions, object_poses=None, seed=0):
    """EE poses ``(T, 7)`` before each action of ``actions`` executed in the full env (the truth)."""
    env = gym.make(ENV_ID, workspace="generation", terminate_on_success=False).unwrapped
    env.render_observations = False
    options = None if object_poses is None else {keys.OPT_OBJECT_POSES: object_poses, keys.OPT_CHECK_RANGE: False}
    try:
        env.reset(seed=seed, options=options)
        poses = []
        for a in actions:
            poses.append(env.ee_pose())
            env.step(a)
    finally:
        env.close()
    return np.asarray(poses)


def free_motion(n=50):
    """Targets from the rest pose 12 cm across and 8 cm up in 20 steps, then held: fast enough to lag."""
    env = gym.make(ENV_ID).unwrapped
    env.reset(seed=0)
    start = env.ee_pose()
    env.close()
    s = np.clip(np.arange(n) / 20, 0, 1)[:, None]
    pos = start[:3] + s * np.array([0.12, 0.0, 0.08])
    quat = np.tile(start[3:7], (n, 1))
    return np.concatenate([pos, quat, -np.ones((n, 1))], axis=1).astype(np.float32)


def test_the_simulated_arm_is_the_envs_arm_away_from_the_objects():
    actions = free_motion()
    arm = SimulatedArm(ENV_ID)
    pos, quat = arm.predict(actions[:, :3], actions[:, 3:7], np.zeros(len(actions)))
    truth = executed(actions)
    assert np.abs(pos - truth[:, :3]).max() < 1e-9
    assert np.degrees(quat_angle(quat, truth[:, 3:7])).max() < 1e-4  # arccos rounding near 1
    # The arm really trails its targets here: predicting the targets themselves would be centimetres off.
    assert np.linalg.norm(actions[:, :3] - truth[:, :3], axis=1).max() > 0.01
    # Each execution starts from the reset, whatever ran before: a demo regenerated alone (a resumed run, a
    # relabelling tool) is bit for bit the one generated in a batch.
    other = free_motion(30)[::-1].copy()
    arm.predict(other[:, :3], other[:, 3:7], np.ones(len(other)))
    np.testing.assert_array_equal(arm.predict(actions[:, :3], actions[:, 3:7], np.zeros(len(actions)))[0], pos)
    # A copy shipped elsewhere (pickled: a Ray worker) makes its own env and predicts the same.
    copy = pickle.loads(pickle.dumps(arm))
    assert copy._env is None
    np.testing.assert_array_equal(copy.predict(actions[:, :3], actions[:, 3:7], np.zeros(len(actions)))[0], pos)
    arm.close()
    copy.close()


def test_generated_proprio_is_the_replayed_arms_pose_and_the_default_is_not(source_path):
    runs = {
        name: setup_generation(GenerateArgs(str(source_path), 3, config=config))
        for name, config in (("default", {}), ("simulated", {"arm_simulation": True}))
    }
    parsed = {name: setup.parsed[0] for name, setup in runs.items()}
    errors = {"default": [], "simulated": []}
    angles = {"default": [], "simulated": []}
    for i, target in enumerate(random_targets(runs["default"].workspace, 3, seed=0)):
        demos = {}
        for name, setup in runs.items():
            demos[name] = generate_one(parsed[name], target, replace(setup.config, seed=target_seed(0, i)))
        np.testing.assert_array_equal(demos["default"].actions, demos["simulated"].actions)  # observations only
        truth = executed(demos["default"].actions, {"cube": target[0].tolist()}, seed=i)
        for name, demo in demos.items():
            errors[name].append(np.linalg.norm(demo.agent_pos[:, :3] - truth[:, :3], axis=1))
            angles[name].append(np.degrees(quat_angle(demo.agent_pos[:, 3:7], truth[:, 3:7])))
    err = {k: np.concatenate(v) for k, v in errors.items()}
    ang = {k: np.concatenate(v) for k, v in angles.items()}
    # The grasp's contacts are the source's residual, added back: sub-millimetre where the default is millimetres.
    assert err["simulated"].mean() < 0.5e-3 and np.percentile(err["simulated"], 90) < 1.5e-3
    assert err["default"].mean() > 2e-3
    assert ang["simulated"].mean() < 0.2 and ang["default"].mean() > 1.0


def test_a_zero_change_gives_the_source_pose_back(source_path):
    setup = setup_generation(GenerateArgs(str(source_path), 1, config={"arm_simulation": True}))
    parsed = setup.parsed[0]
    demo = generate_one(parsed, parsed.source.object_poses, setup.config)
    seen = parsed.source.agent_pos[demo.source_frame]
    assert np.linalg.norm(demo.agent_pos[:, :3] - seen[:, :3], axis=1).max() < 1e-3
    assert np.degrees(quat_angle(demo.agent_pos[:, 3:7], seen[:, 3:7])).max() < 0.1


def test_the_config_is_checked_and_bad_sources_are_refused(source_path, tmp_path):
    validate_config({"arm_simulation": True})
    validate_config({"arm_simulation": False, "arm_model": "arm.json"})
    with pytest.raises(ConfigError, match="arm_simulation must be true, false or a table"):
        validate_config({"arm_simulation": "yes"})
    with pytest.raises(ConfigError, match="arm_simulation and arm_model = 'arm.json' are two arm models"):
        validate_config({"arm_simulation": True, "arm_model": "arm.json"})
    with pytest.raises(ConfigError, match="ee_orientation = 'response' both set the synthetic EE orientation"):
        validate_config({"arm_simulation": True, "ee_orientation": "response"})
    # A source that does not start where the arm resets: the simulated arm would start elsewhere.
    arm = SimulatedArm(ENV_ID)
    start = executed(free_motion(1))[0]
    arm.check_source(start, "source s.zarr")
    with pytest.raises(ConfigError, match=r"arm_simulation: source s.zarr starts 5.0 mm from where the"):
        arm.check_source(start + np.array([0.005, 0, 0, 0, 0, 0, 0]), "source s.zarr")
    arm.close()
    with pytest.raises(ConfigError, match="arm_simulation: cannot make the twin env 'DemoGen/NoSuchArm-v0'"):
        SimulatedArm("DemoGen/NoSuchArm-v0").predict(np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, 1)), [0])
    # An env whose action is not one arm's EE pose.
    with pytest.raises(ConfigError, match="DemoGen/BimanualBasket-v0 has no single-arm EE-pose action"):
        SimulatedArm("DemoGen/BimanualBasket-v0").predict(np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, 1)), [0])


def test_generate_cli_writes_the_simulated_arms_proprio(source_path, tmp_path):
    from demogen_gym.cli.generate import main
    from demogen_gym.data.dataset import load_dataset

    config = tmp_path / "simarm.toml"
    config.write_text("arm_simulation = true\n")
    out = tmp_path / "gen.zarr"
    argv = ["--source", str(source_path), "--n", "2", "--config", str(config), "--out", str(out)]
    assert main(argv) == 0
    ds = load_dataset(out)
    assert ds.num_episodes == 2 and ds.attrs["generation"]["config"] == {"arm_simulation": True}
    ep = ds.episode(1)
    target = np.asarray(ep.extras["target_object_poses"], float)[0]
    truth = executed(ep.action, {"cube": target.tolist()}, seed=1)
    assert np.linalg.norm(ep.agent_pos[:, :3] - truth[:, :3], axis=1).mean() < 0.5e-3
    assert main(argv) == 0  # a rerun of the same run resumes (nothing left to do)


def test_a_mis_set_twin_is_fitted_back_from_the_one_source(source_path, capsys):
    from demogen_gym.robots.arm_simulation import fit_twin

    source = setup_generation(GenerateArgs(str(source_path), 1)).sources[0]
    a = source.actions.astype(float)
    off = SimulatedArm(ENV_ID, scales=(("weld_time_constant", 2.0), ("joint_damping", 0.5)))
    pos, _ = off.predict(a[:, :3], a[:, 3:7], (a[:, 7] > 0).astype(float))
    assert np.linalg.norm(pos - source.agent_pos[:, :3], axis=1).mean() > 2e-3  # the twin is really off
    fitted, error = fit_twin(off, source)
    factors = dict(fitted.scales)
    assert abs(factors["weld_time_constant"] - 1.0) < 0.05 and abs(factors["joint_damping"] - 1.0) < 0.05
    assert error < 0.5e-3
    pos, _ = fitted.predict(a[:, :3], a[:, 3:7], (a[:, 7] > 0).astype(float))
    assert np.linalg.norm(pos - source.agent_pos[:, :3], axis=1).mean() == pytest.approx(error, abs=1e-9)
    # The same through the generation config: the fitted twin is the run's arm.
    table = {"scales": {"weld_time_constant": 2.0, "joint_damping": 0.5}, "fit": True}
    setup = setup_generation(GenerateArgs(str(source_path), 1, config={"arm_simulation": table}))
    assert dict(setup.config.arm.scales)["weld_time_constant"] == pytest.approx(1.0, abs=0.05)
    assert "arm_simulation: twin fitted to source episode 0: weld_time_constant x" in capsys.readouterr().out
    off.close()
    fitted.close()


def test_the_twin_table_is_checked():
    validate_config({"arm_simulation": {"fit": True, "scales": {"joint_damping": 2.0}, "env": ENV_ID}})
    for bad in ({"fit": "yes"}, {"scales": {"joint_damping": -1.0}}, {"scales": [2.0]}, {"stiffness": 2.0}):
        with pytest.raises(
            ConfigError, match=r"arm_simulation must be true, false or a table with keys env \(the twin.s env id\), fit"
        ):
            validate_config({"arm_simulation": bad})
    with pytest.raises(ConfigError, match="unknown twin parameter 'stiffness'; known: "):
        SimulatedArm(ENV_ID, scales=(("stiffness", 2.0),))
    with pytest.raises(ConfigError, match="the scale of joint_damping must be a positive number, got 0.0"):
        SimulatedArm(ENV_ID, scales=(("joint_damping", 0.0),))


def test_a_controllers_latency_is_fitted_from_a_source_recorded_through_a_lagging_driver(tmp_path):
    """SimDriver executes every target 2 periods late; the twin's fit finds the 2 and tracks the source again."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from simtable import core

    from demogen_gym.data.dataset import load_dataset
    from demogen_gym.envs.sim_driver import SensorFaults
    from demogen_gym.generation.dataset_io import sources_from_dataset
    from demogen_gym.robots.arm_simulation import fit_twin

    env = "DemoGen/PickCube-v0"
    path, _ = core.record_through_driver(env, range(0, 1), 1, tmp_path / "late.zarr", SensorFaults(latency=2))
    (source,) = sources_from_dataset(load_dataset(path))
    prompt, prompt_error = fit_twin(SimulatedArm(env), source)
    late, late_error = fit_twin(SimulatedArm(env), source, latencies=range(4))
    assert late.latency == 2 and late_error < 1.5e-3 and late_error < prompt_error / 2
    assert prompt.latency == 0
    with pytest.raises(ConfigError, match="latency must be a non-negative number of periods"):
        SimulatedArm(env, latency=-1)
    validate_config({"arm_simulation": {"fit": True, "fit_latency": 3}})  # accepted
    with pytest.raises(ConfigError, match="fit_latency"):
        validate_config({"arm_simulation": {"fit": True, "fit_latency": -1}})
