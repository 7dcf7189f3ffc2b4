"""Scale-out on Ray: ``--workers N`` and ``--ray-address`` of the command-line scripts.

Work is split by episode index into tasks, run on Ray actors (one long-lived worker state
each: parsed sources, or a simulator env), and merged in index order with Ray's
``ActorPool.map``, so a script's output is the same for any number of workers. With
``--workers 1`` and no address nothing of Ray is imported (it is an optional extra).

Example:
    >>> with actor_pool(Worker, 2, None, init_args) as pool:  # doctest: +SKIP
    ...     results = list(pool.map(lambda actor, task: actor.run.remote(task), tasks))
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from demogen_gym.exceptions import DemoGenError

__all__ = ["INSTALL_RAY", "MAX_RESTARTS", "add_worker_args", "uses_ray", "start_ray", "actor_pool"]

INSTALL_RAY = "--workers > 1 and --ray-address need Ray: install the ray extra (pip install -e '.[ray]')"
"""The one-line message when Ray is wanted and not installed."""
MAX_RESTARTS = 3
"""How often Ray restarts a dead actor (a killed or crashed worker process) and retries its tasks.

An actor's state is rebuilt from its constructor arguments and every task is a pure function of
its index, so a retried task gives what the first try would have: the output is the same as a
run without the fault. A worker that dies more often than this ends the run with Ray's error."""

# What a local worker must see as the driver does (headless GL, llvmpipe and BLAS threads).
_ENV_VARS = (
    "MUJOCO_GL",
    "PYOPENGL_PLATFORM",
    "LP_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
)


def add_worker_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--workers`` and ``--ray-address`` to a script's parser."""
    parser.add_argument(
        "--workers", type=int, default=1, help="parallel workers (Ray; >1 needs the ray extra); output is the same"
    )
    parser.add_argument(
        "--ray-address", default=None, help="join this Ray cluster (e.g. ray://head:10001) instead of a local one"
    )


def uses_ray(workers: int, address: str | None) -> bool:
    """Whether a run with these arguments goes through Ray."""
    return workers > 1 or address is not None


def start_ray(workers: int, address: str | None, py_modules: Sequence[str | Path] = ()) -> Any:
    """The ``ray`` module, connected: a local Ray of ``workers`` CPUs, or the cluster at ``address``.

    Args:
        workers: CPUs of a local Ray.
        address: a cluster to join instead.
        py_modules: local package folders the workers must import that are not installed
            (e.g. ``benchmarks/simtable``); Ray ships them to every worker (runtime env).

    Raises:
        DemoGenError: Ray is not installed (:data:`INSTALL_RAY`).
    """
    try:
        import ray
    except ImportError:
        raise DemoGenError(INSTALL_RAY) from None
    if not ray.is_initialized():
        env_vars = {k: os.environ[k] for k in _ENV_VARS if k in os.environ}
        if address is None:
            # llvmpipe (software EGL) renders with one thread per core in every env: N local
            # workers would run N x cores render threads. Measured on 2 shared cores, 48
            # PickCube validations: 2 workers took 1.46x one worker's time, 0.98x with this.
            env_vars.setdefault("LP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // workers)))
        runtime_env: dict[str, Any] = {"env_vars": env_vars} if env_vars else {}
        if py_modules:
            runtime_env["py_modules"] = [str(Path(m).resolve()) for m in py_modules]
        runtime_env = runtime_env or None
        if address is None:
            ray.init(
                num_cpus=workers,
                include_dashboard=False,
                log_to_driver=False,
                runtime_env=runtime_env,
                configure_logging=False,
            )
            _start_watchdog()
        else:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
    return ray


def _start_watchdog() -> None:
    """End the local Ray just started with this process, even if it is killed (:mod:`.watchdog`)."""
    import subprocess
    import sys

    subprocess.Popen(
        [sys.executable, "-m", "demogen_gym.distributed.watchdog", str(os.getpid())],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # not in the driver's process group: a Ctrl-C or a group kill leaves it to clean up
    )


@contextmanager
def actor_pool(cls: type, workers: int, address: str | None, args: Sequence[Any] = ()) -> Iterator[Any]:
    """A Ray ``ActorPool`` of ``workers`` actors of ``cls(*args)``, each holding one CPU.

    ``args`` go through Ray's object store once (``ray.put``), not once per actor. The
    actors are killed when the block ends (they hold their CPUs until then). A Ray that
    has fewer CPUs than ``workers`` (joined, or started earlier by this process) gets one
    actor per CPU: more could never be scheduled. A dead actor is restarted and its tasks
    retried, :data:`MAX_RESTARTS` times at most.
    """
    ray = start_ray(workers, address)
    from ray.util import ActorPool

    n = max(1, min(workers, int(ray.cluster_resources().get("CPU", workers))))
    remote = ray.remote(num_cpus=1, max_restarts=MAX_RESTARTS, max_task_retries=MAX_RESTARTS)(cls)
    refs = [ray.put(a) for a in args]
    actors = [remote.remote(*refs) for _ in range(n)]
    try:
        yield ActorPool(actors)
    finally:
        for actor in actors:
            ray.kill(actor)
