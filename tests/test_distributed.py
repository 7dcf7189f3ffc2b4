"""Scale-out on Ray: validate.py --workers N gives the report of one process (generate.py: test_generate_cli)."""

import os
import sys

import numpy as np
import pytest

from demogen_gym.cli.generate import GenerateArgs, run_generation
from demogen_gym.cli.validate import main as validate_main
from demogen_gym.data.dataset import load_dataset
from demogen_gym.distributed import INSTALL_RAY
from demogen_gym.experts.collect import collect
from demogen_gym.learning.validation import validate_dataset


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dist")
    collect("DemoGen/PickCube-v0", episodes=1, seed=0, out=tmp / "src.zarr", progress=False)
    run_generation(GenerateArgs(str(tmp / "src.zarr"), 5, seed=0), tmp / "gen.zarr", progress=False)
    return tmp / "gen.zarr"


def test_two_ray_workers_give_the_report_and_kept_dataset_of_one_process(generated, tmp_path):
    ray = pytest.importorskip("ray")
    one = validate_dataset(generated, chamfer_every=3, keep_successful=tmp_path / "one.zarr", progress=False)
    try:
        two = validate_dataset(
            generated, chamfer_every=3, keep_successful=tmp_path / "two.zarr", progress=False, workers=2
        )
    finally:
        ray.shutdown()  # the local Ray would otherwise run until the test session ends
    assert one["kept"] != two["kept"]
    one.pop("kept"), two.pop("kept")
    assert one == two  # every mean, floor and per-episode row, in episode order
    assert one["episodes"] == 5 and one["chamfer_m"]["all"]["frames"] > 0
    a, b = load_dataset(tmp_path / "one.zarr"), load_dataset(tmp_path / "two.zarr")
    assert a.num_episodes == b.num_episodes == one["successes"]
    for key in a.data:
        assert np.array_equal(a.data[key], b.data[key]), key


def test_validate_workers_without_ray_say_install_the_extra(generated, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as when it is not installed
    assert validate_main(["--dataset", str(generated), "--workers", "2"]) == 1
    assert capsys.readouterr().err.strip() == f"error: {INSTALL_RAY}"


class _DiesOnce:
    """A worker whose process dies (as a killed one does) the first time it is given task ``fatal``."""

    def __init__(self, marker: str, fatal: int) -> None:
        self.marker, self.fatal = marker, fatal

    def run(self, task: int) -> tuple[int, int]:
        import os
        from pathlib import Path

        if task == self.fatal and not Path(self.marker).exists():
            Path(self.marker).write_text(str(os.getpid()))
            os._exit(1)  # no cleanup, no exception: the process is gone
        return task, task * task


def test_a_worker_that_dies_is_restarted_and_its_task_retried_in_order(tmp_path):
    ray = pytest.importorskip("ray")
    from demogen_gym.distributed import actor_pool

    marker = tmp_path / "died"
    try:
        with actor_pool(_DiesOnce, 2, None, (str(marker), 5)) as pool:
            out = list(pool.map(lambda actor, task: actor.run.remote(task), range(12)))
    finally:
        ray.shutdown()
    assert marker.exists()  # a worker did die
    assert out == [(t, t * t) for t in range(12)]  # and every result came back, in order


DRIVER = """
import os, sys, time, psutil
from demogen_gym.distributed import start_ray
start_ray(1, None)
me = psutil.Process()
daemons = [p.pid for p in me.children() if "ray_watchdog" not in " ".join(p.cmdline())]
print(" ".join(map(str, daemons)), flush=True)
time.sleep(600)
"""


def test_a_killed_driver_leaves_no_ray_process_behind(tmp_path):
    pytest.importorskip("ray")
    import signal
    import subprocess

    import psutil

    script = tmp_path / "driver.py"
    script.write_text(DRIVER)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        daemons = [psutil.Process(int(pid)) for pid in proc.stdout.readline().split()]
        assert daemons  # the local Ray's GCS server and raylet
        os.kill(proc.pid, signal.SIGKILL)  # no ray.shutdown(), no atexit
        proc.wait(timeout=30)
        _, alive = psutil.wait_procs(daemons, timeout=30)  # the watchdog ends them within seconds
        assert not alive, [p.cmdline()[:2] for p in alive]
    finally:
        if proc.poll() is None:
            proc.kill()
