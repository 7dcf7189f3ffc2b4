"""The twin of a real arm from an installed robot model (robosuite's), without the task env.

A known execution is the truth: targets executed on the twin with known gains and latency are
the "observed" EE of a source; a twin started wrong must fit those back. On a robosuite source
the twin from robosuite's Panda model must be the task env's arm, and generation must carry it.
"""

import pickle

import numpy as np
import pytest

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.config_schema import validate_config
from demogen_gym.generation.source import GenerationError, SourceDemo
from demogen_gym.robots.robot_model_arm import (
    ROBOTS,
    RobotModelArm,
    fit_robot_twin,
    source_targets,
    table_base_pose,
    twin_from_table,
)

KNOWN = {"kp": 150.0, "damping_ratio": 0.7, "latency": 1}


@pytest.fixture(scope="module")
def home_pose():
    """The Panda model's home EE pose 7-vector (base at the origin)."""
    arm = RobotModelArm("Panda")
    q, _ = arm.start()
    return arm._ee_pose(arm._simulation().site_pose())


def motion(start, n=40):
    """Targets 10 cm across and 6 cm up in 12 steps from ``start``, the gripper closing halfway, then held."""
    s = np.clip(np.arange(1, n + 1) / 12, 0, 1)[:, None]
    positions = start[:3] + s * np.array([0.10, -0.04, 0.06])
    quats = np.tile(start[3:], (n, 1))
    grip = (np.arange(n) >= n // 2).astype(float)
    return positions, quats, grip


def source_of(positions, quats, grip, observed):
    """A minimal one-object SourceDemo with these targets and observed EE poses."""
    n = len(positions)
    actions = np.concatenate([positions, quats, np.where(grip > 0.5, 1.0, -1.0)[:, None]], axis=1)
    agent_pos = np.concatenate([observed, (1 - grip)[:, None]], axis=1)
    return SourceDemo(
        actions=actions,
        agent_pos=agent_pos,
        point_clouds=np.zeros((n, 4, 3), np.float32),
        first_frame_labels=np.ones(4, np.int32),
        object_poses=np.array([[0.5, 0, 0, 1, 0, 0, 0]], float),
        object_names=("cube",),
    )


@pytest.fixture(scope="module")
def known_source(home_pose):
    """A source recorded by the twin itself with the gains and latency of :data:`KNOWN`."""
    positions, quats, grip = motion(home_pose)
    truth = RobotModelArm("Panda", initial_pose=tuple(home_pose), **KNOWN)
    p, q = truth.predict(positions, quats, grip)
    return source_of(positions, quats, grip, np.concatenate([p, q], axis=1))


def test_a_known_execution_is_fitted_back_from_a_wrong_start(known_source):
    positions, quats, grip, seen = source_targets(known_source)
    off = RobotModelArm("Panda", kp=600.0, damping_ratio=1.5)
    off_p, _ = replace_start(off, seen).predict(positions, quats, grip)
    assert np.linalg.norm(off_p - seen[:, :3], axis=1).mean() > 3e-3  # the start is really off
    fitted, error = fit_robot_twin(off, known_source, latencies=range(3))
    assert fitted.latency == KNOWN["latency"]
    assert fitted.kp == pytest.approx(KNOWN["kp"], rel=0.05)
    assert fitted.damping_ratio == pytest.approx(KNOWN["damping_ratio"], rel=0.05)
    assert error < 0.1e-3  # m
    p, _ = fitted.predict(positions, quats, grip)
    assert np.linalg.norm(p - seen[:, :3], axis=1).mean() == pytest.approx(error, abs=1e-9)


def replace_start(arm, seen):
    from dataclasses import replace

    return replace(arm, initial_pose=tuple(seen[0]))


def test_generation_refuses_a_twin_above_max_residual_in_one_line(known_source, capsys):
    table = {"robot": "Panda", "kp": 600.0, "max_residual": 0.001}
    with pytest.raises(GenerationError) as err:
        twin_from_table(table, known_source, "source s.zarr")
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("arm_simulation: the Panda twin misses source s.zarr by ")
    assert message.endswith("mm (mean EE residual) > max_residual 1.00 mm: refusing to generate with it")
    # Fitted, the same twin is within the threshold and comes back.
    arm = twin_from_table({**table, "fit": True, "fit_latency": 2}, known_source, "source s.zarr")
    assert arm.latency == 1 and "arm_simulation: Panda twin fitted to source s.zarr" in capsys.readouterr().out
    # A source the model cannot start at is refused before any fit.
    far = source_of(*motion(np.array([3.0, 0, 0, 1, 0, 0, 0]), 3), np.tile([3.0, 0, 0, 1, 0, 0, 0], (3, 1)))
    with pytest.raises(ConfigError, match=r"arm_simulation: source far.zarr starts \d+\.\d mm from the nearest pose"):
        twin_from_table({"robot": "Panda"}, far, "source far.zarr")


def test_the_robot_table_is_checked():
    validate_config({"arm_simulation": {"robot": "Panda", "base_pose": [-0.56, 0, 0.912, 1, 0, 0, 0], "fit": True}})
    validate_config({"arm_simulation": {"env": "DemoGen/RobosuiteLift-v0", "fit": True, "max_residual": 0.002}})
    bad = {
        "robot": ("Pandaa", r"arm_simulation.robot must be one of \['Panda', 'Sawyer'.*, got 'Pandaa'"),
        "base_pose": ([0, 0, 0], "arm_simulation.base_pose must be 7 finite numbers"),
        "control_period": (-0.05, "arm_simulation.control_period must be a positive number"),
        "kp": ("high", "arm_simulation.kp must be a positive number"),
        "fit_latency": (30, "arm_simulation.fit_latency must be a number of control periods, 0-20"),
        "max_residual": (0, "arm_simulation.max_residual must be a positive number"),
        "tool_quat": ([0, 0, 0, 0], "arm_simulation.tool_quat must be 'project', 'first_top_down' or 4 finite"),
        "fit": ("yes", "arm_simulation.fit must be true or false"),
    }
    for key, (value, message) in bad.items():
        table = {"robot": "Panda", key: value}
        with pytest.raises(ConfigError, match=message):
            validate_config({"arm_simulation": table})
    with pytest.raises(ConfigError, match="arm_simulation.max_residual bounds a fitted env twin's residual"):
        validate_config({"arm_simulation": {"env": "DemoGen/RobosuiteLift-v0", "max_residual": 0.002}})
    with pytest.raises(ConfigError, match="arm_simulation: robot and env are exclusive"):
        validate_config({"arm_simulation": {"robot": "Panda", "env": "DemoGen/RobosuiteLift-v0"}})
    with pytest.raises(ConfigError, match=r"unknown arm_simulation keys \['stiffness'\] with robot"):
        validate_config({"arm_simulation": {"robot": "Panda", "stiffness": 2.0}})
    with pytest.raises(ConfigError, match="arm_simulation.robot must be one of"):
        RobotModelArm("Baxter")
    assert "UR5e" in ROBOTS


def test_the_twin_pickles_without_its_model_and_predicts_the_same(known_source):
    positions, quats, grip, seen = source_targets(known_source)
    arm = RobotModelArm("Panda", initial_pose=tuple(seen[0]), **KNOWN)
    before = arm.predict(positions, quats, grip)
    blob = pickle.dumps(arm)
    assert b"MjModel" not in blob and b"MjData" not in blob and len(blob) < 4000
    copy = pickle.loads(blob)
    assert copy._sim is None
    after = copy.predict(positions, quats, grip)
    np.testing.assert_allclose(after[0], before[0], atol=1e-9)
    np.testing.assert_allclose(after[1], before[1], atol=1e-9)


def test_robosuites_mounting_rule_places_the_panda_where_the_lift_env_has_it():
    # robosuite's rule for a table arena of 0.8 m, read from the model's constants.
    assert table_base_pose("Panda") == pytest.approx((-0.56, 0.0, 0.912, 1.0, 0.0, 0.0, 0.0), abs=1e-9)


@pytest.fixture(scope="module")
def lift_source(tmp_path_factory):
    from demogen_gym.experts.collect import collect

    path = tmp_path_factory.mktemp("robot_twin") / "lift.zarr"
    collect("DemoGen/RobosuiteLift-v0", episodes=1, seed=0, out=path, progress=False)
    return path


def test_generation_with_the_panda_models_twin_carries_its_pose(lift_source, tmp_path):
    from demogen_gym.cli.generate import GenerateArgs, main, setup_generation
    from demogen_gym.data.dataset import load_dataset

    table = {"robot": "Panda", "base_pose": list(table_base_pose("Panda")), "max_residual": 0.001}
    setup = setup_generation(GenerateArgs(str(lift_source), 1, config={"arm_simulation": table}))
    arm = setup.config.arm
    assert isinstance(arm, RobotModelArm)
    positions, quats, grip, seen = source_targets(setup.sources[0])
    p, _ = arm.predict(positions, quats, grip)
    # robosuite's Panda model under the controller model is the Lift env's arm: sub-millimetre.
    assert np.linalg.norm(p - seen[:, :3], axis=1).mean() < 0.3e-3
    config = tmp_path / "robot_twin.toml"
    config.write_text(
        'arm_simulation = {robot = "Panda", base_pose = ['
        + ", ".join(f"{v}" for v in table_base_pose("Panda"))
        + "], max_residual = 0.001}\n"
    )
    out = tmp_path / "gen.zarr"
    assert main(["--source", str(lift_source), "--n", "2", "--config", str(config), "--out", str(out)]) == 0
    ds = load_dataset(out)
    assert ds.num_episodes == 2
    ep = ds.episode(1)
    a = np.asarray(ep.action, float)
    predicted, _ = arm.predict(a[:, :3], a[:, 3:7], (a[:, 7] > 0).astype(float))
    # The generated proprio is the twin's pose plus the source's residual (sub-millimetre on Lift).
    assert np.linalg.norm(np.asarray(ep.agent_pos)[:, :3] - predicted, axis=1).mean() < 1e-3
