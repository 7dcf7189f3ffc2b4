"""The real-robot recipe's data path: a source recorded through RealRobotEnv(SimDriver), generated and trained on
with the simulators made unimportable (nothing privileged is read after the recording)."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import demogen_gym  # noqa: F401
from demogen_gym.data.dataset import load_dataset
from demogen_gym.envs.real_robot import make_real_robot_env
from demogen_gym.envs.sim_driver import SimDriver
from demogen_gym.exceptions import DatasetError
from demogen_gym.experts import make_expert
from demogen_gym.robots.driver_recording import REAL_ENV_ID, initial_poses_from_labels, record_source

ENV = "DemoGen/PickCube-v0"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("recipe") / "source.zarr"
    driver = SimDriver(ENV, seed=0)
    calls: list[bool] = []  # the operator's "done" answers, one per step
    try:
        driver.reset()
        env = make_real_robot_env(driver, **driver.env_kwargs(), labels=True, terminate_on_success=False)
        prompts = {"cube": driver.benchmark_click("cube")}
        truth = np.asarray(driver.benchmark_state()["object_poses"]["cube"])
        driver.arrange(0)
        expert = make_expert(driver.env, ENV)
        record_source(
            env,
            lambda obs: expert(driver.operator_view()),
            out,
            prompts,
            driver.task.workspace("generation"),
            done=lambda: calls.append(bool(driver.benchmark_state()["is_success"])) or calls[-1],
            max_steps=150,
            extra_steps=EXTRA,
            parse_threshold=0.05,
            parse_metric="nearest",
        )
        assert driver.benchmark_state()["is_success"]
        env.close()
    finally:
        driver.close()
    return out, truth, calls


EXTRA = 5


def test_the_recorded_source_holds_what_the_env_returned_and_the_labelled_centre(recorded):
    out, truth, _ = recorded
    ds = load_dataset(out)
    assert ds.info.env_id == REAL_ENV_ID and ds.num_episodes == 1 and 30 < ds.num_steps < 150
    assert ds.data["data/point_cloud"].shape[1:] == (1024, 3)  # the real env's clouds, not the sim's 512
    labels = np.asarray(ds.meta["meta/first_frame_point_labels"])[0]
    assert 20 < int((labels == 1).sum()) < 1024
    pose = np.asarray(ds.meta["meta/initial_object_poses"])[0, 0]
    # The centre of the visible points: within 2 cm of the cube's true centre (a camera sees one side).
    assert np.linalg.norm(pose[:2] - truth[:2]) < 0.02 and pose[2] == pytest.approx(0.02)


def test_the_stated_parse_is_stored_and_the_operator_holds_extra_steps_after_done(recorded):
    out, _, calls = recorded
    ds = load_dataset(out)
    assert ds.attrs["parse_distance"] == 0.05 and ds.attrs["parse_metric"] == "nearest"
    first_done = calls.index(True) + 1  # the step after which the operator first said "done"
    assert ds.num_steps == first_done + EXTRA and calls[first_done:] == []  # done is not asked once it was said


def test_a_recording_the_stated_parse_cannot_split_is_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "source.zarr"
    driver = SimDriver(ENV, seed=1)
    try:
        driver.reset()
        env = make_real_robot_env(driver, **driver.env_kwargs(), labels=True, terminate_on_success=False)
        prompts = {"cube": driver.benchmark_click("cube")}
        driver.arrange(1)
        expert = make_expert(driver.env, ENV)
        with pytest.raises(DatasetError, match=r"does not parse with parse_threshold=0.001.*no skill segment"):
            record_source(
                env,
                lambda obs: expert(driver.operator_view()),
                out,
                prompts,
                driver.task.workspace("generation"),
                max_steps=20,
                parse_threshold=0.001,
            )
        assert not out.exists()
        for bad, match in (
            ({"parse_metric": "median"}, "parse_metric must be one of"),
            ({"parse_threshold": -1}, "positive"),
        ):
            with pytest.raises(ValueError, match=match):
                record_source(env, lambda obs: None, out, prompts, driver.task.workspace("generation"), **bad)
        env.close()
    finally:
        driver.close()


@pytest.mark.parametrize("task", ["DemoGen/ButtonSmall-v0", "DemoGen/HandlePress-v0"])
def test_an_articulated_task_recorded_through_the_driver_parses_with_the_parse_its_user_states(task, tmp_path):
    """The recipe's source of a button or a toaster: its initial pose is the visible points' centre, and it must
    still parse into a skill per object with the task's stated parse (it did not with the generation's default)."""
    sys.path.insert(0, str(Path(__file__).parents[1]))
    from benchmarks.simtable.core import EXTRA_STEPS, record_through_driver
    from demogen_gym.envs.sim_driver import SensorFaults
    from demogen_gym.generation.dataset_io import source_from_dataset
    from demogen_gym.generation.parsing import parse_segments

    out, tried = record_through_driver(task, range(0, 3), 1, tmp_path / "src.zarr", SensorFaults())
    ds = load_dataset(out)
    segments = parse_segments(source_from_dataset(ds, 0), ds.attrs["parse_distance"], metric=ds.attrs["parse_metric"])
    assert [s.kind for s in segments] == ["motion", "skill"] and tried == 1
    assert segments[-1].end - segments[-1].start > EXTRA_STEPS  # the skill runs through the held frames


def test_an_object_without_a_labelled_point_is_a_one_line_error():
    from demogen_gym.geometry.workspace import ObjectRange, Workspace

    ws = Workspace((ObjectRange("cube", (0.0, 0.6), (0.4, 0.4), 0.02),))
    with pytest.raises(DatasetError, match="no point labelled 'cube'"):
        initial_poses_from_labels(np.zeros((5, 3)), np.zeros(5), ("cube",), ws)


BLIND = """
import importlib.abc, sys
class Blind(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("metaworld", "robosuite") or name == "demogen_gym.envs.sim_driver":
            raise ImportError(f"{name} is blinded: the recipe must not read the simulator")
sys.meta_path.insert(0, Blind())
import json
import torch
torch.set_num_threads(1)
from demogen_gym.cli.generate import GenerateArgs, run_generation
from demogen_gym.policies.dp3 import get_config
from demogen_gym.learning.training import train
src, root = sys.argv[1], sys.argv[2]
run_generation(GenerateArgs(src, 4, "random", False, 0, {"visibility": "none"}), root + "/gen.zarr", progress=False)
tiny = dict(down_dims=(16, 32), encoder_channels=(16, 32), encoder_output_dim=16, state_mlp_dims=(16,),
            diffusion_step_embed_dim=16, batch_size=16, lr_warmup_steps=5)
result = train([root + "/gen.zarr"], root + "/run", get_config("cpu", **tiny), 10 * 16, seed=0, progress=False)
blinded = sorted(m for m in sys.modules if m.split(".")[0] in ("metaworld", "robosuite"))
print(json.dumps({"steps": result.steps, "blinded_loaded": blinded}))
"""


def test_generation_and_training_read_nothing_but_what_the_driver_returned(recorded, tmp_path):
    out, _, _ = recorded
    script = tmp_path / "blind.py"
    script.write_text(textwrap.dedent(BLIND))
    proc = subprocess.run(
        [sys.executable, str(script), str(out), str(tmp_path)], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result == {"steps": 10, "blinded_loaded": []}
    assert load_dataset(tmp_path / "gen.zarr").num_episodes == 4
    assert Path(tmp_path / "run" / "ckpt.pt").is_file()
