"""What every script does first, before its heavy imports (not a command itself).

A Ctrl-C while Python imports the package (seconds: gymnasium, MuJoCo, torch) would end in a
``KeyboardInterrupt`` traceback from deep inside an import; :func:`guard` makes it one line and
exit 130 instead. Nothing is written before the command starts, so there is nothing to keep.
Only the standard library is used here: importing ``demogen_gym`` is itself the slow part.
Once the command is entered, :func:`demogen_gym.cli.args.run_script` takes over Ctrl-C.
"""

import os
import signal

STARTUP_LINE = b"interrupted: during start-up, before any output was written; rerun the command\n"


def _interrupted(signum, frame):  # noqa: ANN001
    os.write(2, STARTUP_LINE)
    os._exit(130)


def guard() -> None:
    """Make Ctrl-C from now until the command starts one line on stderr and exit status 130."""
    signal.signal(signal.SIGINT, _interrupted)
    if os.environ.get("DEMOGEN_SIGINT_AT") == "startup":  # fault injection (demogen_gym.data.safe_io.SIGINT_AT)
        os.kill(os.getpid(), signal.SIGINT)
