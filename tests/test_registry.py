"""The one id table (import cost, task limits, spec round-trips, missing backends) and the task contract."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import pytest

from demogen_gym.envs.registry import ENVS, backend_missing, resolve
from demogen_gym.envs.task import Task
from demogen_gym.exceptions import WorkspaceError
from demogen_gym.geometry.pointcloud import Bounds
from demogen_gym.geometry.workspace import ObjectRange, Workspace


def _run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_import_loads_no_simulator_and_no_torch() -> None:
    proc = _run(
        "import sys, demogen_gym\n"
        "print(sorted(m for m in ('mujoco', 'metaworld', 'robosuite', 'mink', 'torch') if m in sys.modules))"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_every_id_is_registered_with_the_table_limit() -> None:
    for env_id, entry in ENVS.items():
        assert gym.registry[env_id].max_episode_steps == entry.max_episode_steps


@pytest.mark.parametrize("env_id", [e for e, row in ENVS.items() if row.task is not None])
def test_table_limit_is_the_task_limit(env_id: str) -> None:
    if backend_missing(env_id) is not None:
        pytest.skip(f"{env_id}: {backend_missing(env_id)} is not installed")
    assert resolve(ENVS[env_id].task).max_episode_steps == ENVS[env_id].max_episode_steps


@pytest.mark.parametrize("env_id", [e for e, row in ENVS.items() if row.task is not None])
def test_every_task_record_keeps_the_contract(env_id: str) -> None:
    if backend_missing(env_id) is not None:
        pytest.skip(f"{env_id}: {backend_missing(env_id)} is not installed")
    task = resolve(ENVS[env_id].task)()  # the constructor checks the record
    assert isinstance(task, Task)
    assert task.env_id == env_id
    assert task.workspace("evaluation").names == task.workspace("generation").names == task.object_names


class _Cube(Task):
    env_id = "Test/Cube-v0"
    objects = {"cube": None}
    evaluation = Workspace((ObjectRange("cube", (0.0, 0.6), (0.1, 0.1), 0.02),))
    generation = Workspace((ObjectRange("cube", (0.0, 0.6), (0.2, 0.2), 0.02),))
    reach_low = (-0.5, 0.4, 0.0)
    reach_high = (0.5, 1.0, 0.5)
    crop = Bounds((-0.6, 0.3, 0.0), (0.6, 1.0, 0.4))
    max_episode_steps = 100

    def is_success(self, sim: object, gripper_command: float) -> bool:
        return False


def test_a_complete_record_constructs() -> None:
    assert _Cube().object_names == ("cube",)


@pytest.mark.parametrize(
    ("change", "error", "words"),
    [
        ({"objects": {"cube": None, "ball": None}}, WorkspaceError, "evaluation ranges are for ['cube']"),
        ({"reach_high": (0.5, 0.3, 0.5)}, ValueError, "must be below reach_high"),
        ({"parse_metric": "mean"}, ValueError, "parse_metric must be one of"),
        ({"max_episode_steps": 0}, ValueError, "must be positive"),
    ],
)
def test_a_bad_record_fails_in_one_line(change: dict, error: type, words: str) -> None:
    bad = type("Bad", (_Cube,), change)
    with pytest.raises(error) as info:
        bad()
    assert words in str(info.value) and "Bad" in str(info.value) and "\n" not in str(info.value)


def test_a_record_missing_an_attribute_names_it() -> None:
    class NoCrop(Task):
        env_id = "Test/NoCrop-v0"
        objects = _Cube.objects
        evaluation = _Cube.evaluation
        generation = _Cube.generation
        reach_low, reach_high, max_episode_steps = _Cube.reach_low, _Cube.reach_high, 10

        def is_success(self, sim: object, gripper_command: float) -> bool:
            return False

    with pytest.raises(TypeError, match=r"NoCrop does not set \['crop'\]"):
        NoCrop()


def test_ranges_pick_the_object_ranges_and_workspace_still_works() -> None:
    pytest.importorskip("metaworld")
    envs = {
        "default": gym.make("DemoGen/PickCube-v0", disable_env_checker=True),
        "ranges": gym.make("DemoGen/PickCube-v0", ranges="generation", disable_env_checker=True),
        "former": gym.make("DemoGen/PickCube-v0", workspace="generation", disable_env_checker=True),
    }
    try:
        task = envs["default"].unwrapped.task
        assert envs["default"].unwrapped.range_name == "evaluation"
        assert envs["default"].unwrapped.workspace == task.evaluation
        for name in ("ranges", "former"):
            base = envs[name].unwrapped
            assert base.range_name == base.workspace_name == "generation" and base.workspace == task.generation
    finally:
        for env in envs.values():
            env.close()
    with pytest.raises(TypeError, match="ranges='generation' and its former name workspace='evaluation' disagree"):
        gym.make("DemoGen/PickCube-v0", ranges="generation", workspace="evaluation")


@pytest.mark.parametrize("env_id", ["DemoGen/PickCube-v0", "DemoGen/RobosuiteLift-v0"])
def test_make_spec_round_trips(env_id: str) -> None:
    if backend_missing(env_id) is not None:
        pytest.skip(f"{env_id}: {backend_missing(env_id)} is not installed")
    env = gym.make(env_id, disable_env_checker=True)
    again = gym.make(env.spec, disable_env_checker=True)
    try:
        assert again.spec == env.spec
    finally:
        env.close()
        again.close()


def test_missing_backend_is_one_line_at_make() -> None:
    proc = _run(
        "import sys; sys.modules['robosuite'] = None\n"
        "import gymnasium as gym, demogen_gym\n"
        "from gymnasium.error import DependencyNotInstalled\n"
        "try:\n"
        "    gym.make('DemoGen/RobosuiteLift-v0')\n"
        "except DependencyNotInstalled as err:\n"
        "    print(err)\n"
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1, proc.stdout
    assert "install the robosuite extra: pip install demogen-gym[robosuite]" in lines[0]


@pytest.mark.parametrize("env_id", ["DemoGen/AdroitRelocate-v0", "DemoGen/BimanualBasket-v0"])
def test_make_task_env_builds_the_own_entry_point_tasks(env_id):
    # sim_recording and the other library paths build unwrapped envs through make_task_env:
    # it must give the env gym.make wraps, on the range asked for, for every backend.
    pytest.importorskip("robosuite" if "Bimanual" in env_id else "gymnasium_robotics")
    from demogen_gym.envs.factory import make_task_env

    env = make_task_env(env_id, ranges="generation")
    made = gym.make(env_id, ranges="generation")
    try:
        assert type(env) is type(made.unwrapped) and env.range_name == "generation"
        assert env.workspace.to_list() == made.unwrapped.workspace.to_list()
        with pytest.raises(ValueError, match="takes no obstacles"):
            make_task_env(env_id, obstacles=[{"type": "box", "centre": [0, 0.6, 0.05], "size": [0.02, 0.02, 0.02]}])
    finally:
        env.close()
        made.close()
