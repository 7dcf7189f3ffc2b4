"""Ends a local Ray with the process that started it, however that process ends.

``ray.init()`` starts Ray's daemons (the GCS server, the raylet, their workers) as children of
the driver. When the driver exits normally it shuts them down; when it is killed (SIGKILL, an
out-of-memory kill, a lost terminal) they are left running, holding CPUs and memory, for a
minute or more. :func:`demogen_gym.distributed.start_ray` starts this watchdog right after a
local ``ray.init()``: it notes the driver's child processes (the daemons), waits for the driver
to go, then terminates the daemons and everything under them (SIGTERM, then SIGKILL after
:data:`GRACE_S`). It ignores Ctrl-C (the driver handles that) and never touches a process that
was not the driver's child when it started, so another Ray on the machine is left alone.

Usage (internal): ``python -m demogen_gym.distributed.watchdog <driver pid>``.
"""

from __future__ import annotations

import os
import signal
import sys
import time

GRACE_S = 3.0
"""Seconds between SIGTERM and SIGKILL of the orphaned daemons."""
POLL_S = 0.5
"""How often the driver is looked for."""


def _alive(proc: object) -> bool:
    import psutil

    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def watch(driver_pid: int) -> int:
    """Wait for ``driver_pid`` to end, then end the processes it had started; the number ended."""
    import psutil

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        driver = psutil.Process(driver_pid)
        daemons = [p for p in driver.children() if p.pid != os.getpid()]
    except psutil.Error:
        return 0
    while _alive(driver):
        time.sleep(POLL_S)
    tree = []
    for daemon in daemons:
        if _alive(daemon):
            try:
                tree += [daemon, *daemon.children(recursive=True)]
            except psutil.Error:
                continue
    for proc in tree:
        try:
            proc.terminate()
        except psutil.Error:
            pass
    _, left = psutil.wait_procs(tree, timeout=GRACE_S)
    for proc in left:
        try:
            proc.kill()
        except psutil.Error:
            pass
    return len(tree)


if __name__ == "__main__":
    sys.exit(0 if watch(int(sys.argv[1])) >= 0 else 1)
