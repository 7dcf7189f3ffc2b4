"""Argument checks and error handling shared by the command-line scripts (one message, one place).

Every ``main`` runs its work through :func:`run_command`: bad input (a
:class:`~demogen_gym.exceptions.DemoGenError`) and file-system failures (read-only, disk
full) end in one ``error: ...`` line naming the path, exit 1 (an output that would touch an
input, or that exists, exit 2: a usage error); Ctrl-C ends in :data:`INTERRUPTED`, exit 130.
An open progress bar is finished first, so the message starts its own line.

Every script in ``scripts/`` enters through :func:`run_script`, which adds what a ``main``
alone cannot: the input/output check of :data:`COMMANDS` (one table: each command's inputs
and outputs, :func:`~demogen_gym.data.safe_io.check_outputs`) right after its arguments are
parsed, ``--overwrite`` for every command, and Ctrl-C at any moment (start-up, imports,
parsing, work, exit) as one ``interrupted: ...`` line and exit 130, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import logging
import os
import re
import signal
import sys
import tomllib
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from demogen_gym.data.safe_io import Output, OutputExistsError, check_outputs, sigint_point
from demogen_gym.exceptions import DemoGenError, SelfOverwriteError

__all__ = [
    "COMMANDS",
    "INTERRUPTED",
    "USAGE_ERROR",
    "Command",
    "command_main",
    "env_kwargs_arg",
    "env_kwargs_for",
    "unknown_env_keywords",
    "MAX_INT",
    "MAX_SEED",
    "check_values",
    "seed_arg",
    "registered_env_arg",
    "non_negative_arg",
    "positive_arg",
    "describe_os_error",
    "picture_suffix_error",
    "run_command",
    "run_script",
]

INTERRUPTED = "interrupted — rerun the same command to resume"
"""What Ctrl-C prints (exit status 130, as a shell reports SIGINT)."""

USAGE_ERROR = 2
"""Exit status of a usage error (argparse's): bad arguments, an output onto an input or an existing output."""

# What Ctrl-C prints now (the entered command's own line), and whether it was printed already.
_interrupted = {"line": INTERRUPTED, "said": False}

# zarr writes each file to "<name>.<uuid hex>.partial" and renames it: name the real file.
_PARTIAL = re.compile(r"\.[0-9a-f]{32}\.partial$")


def positive_arg(parser: argparse.ArgumentParser, name: str, value: int | None) -> None:
    """A parser error (exit 2) unless ``value`` is None or positive."""
    if value is not None and value <= 0:
        parser.error(f"{name} must be positive, got {value}")


def non_negative_arg(parser: argparse.ArgumentParser, name: str, value: int | None) -> None:
    """A parser error (exit 2) unless ``value`` is None or >= 0."""
    if value is not None and value < 0:
        parser.error(f"{name} must be non-negative, got {value}")


def picture_suffix_error(flag: str, path: str) -> str | None:
    """The one-line error for a picture path whose suffix no plotting command writes, or None."""
    from demogen_gym.experts.collect import PICTURE_SUFFIXES

    if Path(path).suffix.lower() in PICTURE_SUFFIXES:
        return None
    return f"{flag} {path}: the picture's name must end in one of {list(PICTURE_SUFFIXES)}"


def describe_os_error(err: OSError) -> str:
    """``PATH: reason`` for a file-system error (the path zarr meant, not its temp file)."""
    name = err.filename if err.filename is not None else err.filename2
    reason = err.strerror or str(err)
    return f"{_PARTIAL.sub('', str(name))}: {reason}" if name is not None else reason


def _end_progress_bars() -> None:
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()  # finishes the bar's line, so the message starts its own


def run_command(body: Callable[[], int], error_status: int = 1) -> int:
    """Run a command's work; its errors become one line on stderr and an exit status.

    Args:
        body: the command's work, returning its exit status.
        error_status: the status of a DemoGenError or an OSError (evaluate has used 2).

    Returns:
        ``body()``'s status; ``error_status`` after a DemoGenError or an OSError, :data:`USAGE_ERROR`
        after an output refused by :mod:`~demogen_gym.data.safe_io`, 130 after Ctrl-C.
    """
    try:
        return body()
    except KeyboardInterrupt:
        _end_progress_bars()
        _say_interrupted()
        return 130
    except (SelfOverwriteError, OutputExistsError) as err:
        _end_progress_bars()
        print("error: " + " ".join(str(err).split()), file=sys.stderr)
        return USAGE_ERROR
    except DemoGenError as err:
        _end_progress_bars()
        print("error: " + " ".join(str(err).split()), file=sys.stderr)  # one line, even for zarr's
        return error_status
    except OSError as err:
        _end_progress_bars()
        print(f"error: {describe_os_error(err)}", file=sys.stderr)
        return error_status


def _say_interrupted() -> None:
    if not _interrupted["said"]:
        _interrupted["said"] = True
        print(_interrupted["line"], file=sys.stderr)


def env_kwargs_arg(parser: argparse.ArgumentParser, text: str) -> dict[str, Any]:
    """``--env-kwargs`` as a dict; a parser error (exit 2) naming the problem otherwise."""
    try:
        value = json.loads(text)
        if not isinstance(value, dict):
            raise ValueError("not a JSON object")
    except (ValueError, RecursionError) as err:  # RecursionError: nested past json's depth limit
        parser.error(f"--env-kwargs must be a JSON object: {str(err)[:200]}")
    return value


MAX_INT = 2**31 - 1
"""The largest integer any option takes (a count, an index, a seed): past it, a value is a typo, not a
request (counts are stored as int64 attributes and looped over; 2**31 episodes is decades of work)."""


def check_values(parser: argparse.ArgumentParser, ns: argparse.Namespace) -> None:
    """The checks every option of every command gets, before the command's own: a parser error (exit 2).

    An empty value (``--out ''``: the current folder, by accident), an integer past
    :data:`MAX_INT` (or below its negative) and a NaN are refused, naming the option. (An
    infinite float is left to the command: ``--commit-seconds inf`` means "by count only".)
    """
    for action in parser._actions:
        if not action.option_strings or action.dest not in vars(ns):
            continue
        value = getattr(ns, action.dest)
        flag = max(action.option_strings, key=len)
        for item in value if isinstance(value, list) else [value]:
            if isinstance(item, str) and item == "" and action.default != "":
                parser.error(f"{flag}: an empty value; give a path or value (or leave the option out)")
            if isinstance(item, int) and not isinstance(item, bool) and abs(item) > MAX_INT:
                parser.error(f"{flag} {item}: past the largest value any option takes ({MAX_INT})")
            if isinstance(item, float) and item != item:
                parser.error(f"{flag} nan: not a number")


MAX_SEED = MAX_INT
"""The largest ``--seed`` a command takes: seeds are stored as int64 and offset per episode, and the
simulators take 32-bit seeds."""


def seed_arg(parser: argparse.ArgumentParser, name: str, value: int | None) -> None:
    """A parser error (exit 2) unless ``value`` is None or in ``[0, MAX_SEED]``."""
    non_negative_arg(parser, name, value)
    if value is not None and value > MAX_SEED:
        parser.error(f"{name} must be at most {MAX_SEED}, got {value}")


def unknown_env_keywords(env_id: str, kwargs: dict[str, Any]) -> tuple[list[str], list[str]]:
    """The keywords of ``kwargs`` that the registered env's entry point does not take, and those it takes.

    An entry point that takes ``**kwargs`` (or whose signature cannot be read) takes every keyword.
    """
    import inspect

    spec = gym.spec(env_id)
    entry = spec.entry_point
    if isinstance(entry, str):
        module, _, name = entry.partition(":")
        entry = getattr(importlib.import_module(module), name)
    try:
        params = inspect.signature(entry).parameters
    except (TypeError, ValueError):  # a builtin or an odd callable: nothing to tell
        params = {}
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    known = sorted(n for n, p in params.items() if p.kind is not inspect.Parameter.VAR_KEYWORD and n not in spec.kwargs)
    return (sorted(set(kwargs) - set(known)) if params and not takes_any else []), known


def env_kwargs_for(parser: argparse.ArgumentParser, env_id: str, kwargs: dict[str, Any]) -> dict[str, Any]:
    """``--env-kwargs`` checked against the env before any work: a parser error naming the problem otherwise.

    An unknown keyword is named with the env's keywords; a bad value is what making the env says of it
    (the env is made once with them, and closed).
    """
    if not kwargs:
        return kwargs
    unknown, known = unknown_env_keywords(env_id, kwargs)
    if unknown:
        parser.error(f"--env-kwargs: {env_id} takes no keyword {unknown[0]!r}; it takes {known}")
    try:
        env = gym.make(env_id, **kwargs)
    except (TypeError, ValueError, KeyError, DemoGenError) as err:
        first = str(err).split(" was raised from the environment creator")[0].splitlines()[0]
        parser.error(f"--env-kwargs {json.dumps(kwargs)}: {first}")
    env.close()
    return kwargs


def registered_env_arg(parser: argparse.ArgumentParser, env_id: str) -> str:
    """``--env``, checked against Gymnasium's registry; a parser error listing the DemoGen ids otherwise."""
    ids = sorted(k for k in gym.registry if k.startswith("DemoGen/"))
    if env_id in gym.registry and not env_id.startswith("DemoGen/"):
        parser.error(
            f"--env {env_id}: not a DemoGen env (the commands need point-cloud observations, absolute EE-pose "
            f"actions and an expert); DemoGen ids: {ids}"
        )
    if env_id not in gym.registry:
        parser.error(f"--env {env_id!r}: unknown env id; DemoGen ids: {ids}")
    return env_id


# ---------------------------------------------------------------------------------------------
# The commands' inputs and outputs, and the entry of every script.

Paths = list[tuple[str, str]]


def _named(*options: str) -> Callable[[argparse.Namespace], Paths]:
    """``(option, path)`` of each given option (a list option gives one pair per path)."""

    def read(ns: argparse.Namespace) -> Paths:
        pairs = []
        for option in options:
            value = getattr(ns, option.lstrip("-").replace("-", "_"), None)
            for item in value if isinstance(value, list) else [value]:
                if item not in (None, ""):
                    pairs.append((option, str(item)))
        return pairs

    return read


def _generate_inputs(ns: argparse.Namespace) -> Paths:
    """The source, the config and the files the config names (obstacles file, arm model)."""
    pairs = _named("--source", "--config")(ns)
    try:
        text = Path(ns.config).read_text() if ns.config else ""
        table = tomllib.loads(text) if str(ns.config).endswith(".toml") else json.loads(text or "{}")
    except (OSError, ValueError):
        return pairs  # an unreadable config is the command's own error, said naming it
    if not isinstance(table, dict):
        return pairs
    obstacles = table.get("obstacles")
    named = {
        "obstacles.file": obstacles.get("file") if isinstance(obstacles, dict) else None,
        "arm_model": table.get("arm_model"),
    }
    pairs += [(f"--config's {key}", value) for key, value in named.items() if isinstance(value, str) and value]
    return pairs


def _evaluate_inputs(ns: argparse.Namespace) -> Paths:
    """The policy's file (a checkpoint, an sb3 model, any existing path), hold-out datasets, obstacles."""
    spec = str(ns.policy)
    files = []
    if spec.startswith("sb3:"):
        files.append(spec.split(":", 2)[-1])
    elif spec.endswith(".pt") or Path(spec).exists():
        files.append(spec)
    return [("--policy", f) for f in files if f] + _named("--hold-out", "--obstacles")(ns)


def _import_outputs(ns: argparse.Namespace) -> list[Output]:
    out = Path(ns.out)
    config = out.with_name(out.name.removesuffix(".zarr") + ".generate.toml")  # what the import writes beside it
    return [Output("--out", out, "dataset"), Output("--out's generation config", config, "file")]


def _export_outputs(ns: argparse.Namespace) -> list[Output]:
    """Where ``export.py`` writes: the folder or file ``--out``, or (Minari) the dataset id's folder."""
    if ns.format == "minari":
        from demogen_gym.interop.export import minari_dataset_path

        try:
            return [Output("--out", minari_dataset_path(ns.out), "dataset")]
        except (DemoGenError, ImportError):  # a bad id (or no Minari): the export says so in one line
            return []
    return [Output("--out", Path(ns.out), "file" if ns.format == "robomimic" else "dataset")]


def _outputs(*specs: tuple[str, str, bool]) -> Callable[[argparse.Namespace], list[Output]]:
    """An :class:`~demogen_gym.data.safe_io.Output` of ``(option, kind, resumable)`` for each option given."""

    def read(ns: argparse.Namespace) -> list[Output]:
        outs = []
        for option, kind, resumable in specs:
            value = getattr(ns, option.lstrip("-").replace("-", "_"), None)
            if value not in (None, ""):
                outs.append(Output(option, Path(value), kind, resumable))
        return outs

    return read


@dataclass(frozen=True)
class Command:
    """A script's command: where its ``main`` is, what it reads and writes, what Ctrl-C leaves.

    Attributes:
        module: the module whose ``main(argv)`` is the command.
        inputs: ``(option, path)`` of every input, from the parsed arguments.
        outputs: every output, from the parsed arguments.
        interrupted: the line Ctrl-C prints (what was kept, what to rerun).
    """

    module: str
    inputs: Callable[[argparse.Namespace], Paths]
    outputs: Callable[[argparse.Namespace], list[Output]]
    interrupted: str


_RESUME = "rerun the same command to resume"
_NOTHING = "interrupted: the command did not finish; rerun it (with --overwrite if it had begun an output)"
COMMANDS: dict[str, Command] = {
    "generate": Command(
        "demogen_gym.cli.generate",
        _generate_inputs,
        _outputs(("--out", "dataset", True)),
        f"interrupted: the episodes committed so far stay in --out; {_RESUME}",
    ),
    "collect": Command(
        "demogen_gym.cli.collect",
        _named(),
        _outputs(("--out", "dataset", True), ("--png", "file", False)),
        f"interrupted: the episodes committed so far stay in --out; {_RESUME}",
    ),
    "validate": Command(
        "demogen_gym.cli.validate",
        _named("--dataset"),
        _outputs(("--report", "file", False), ("--keep-successful", "dataset", False)),
        "interrupted: no report was written; rerun the command (with --overwrite if --keep-successful had begun)",
    ),
    "evaluate": Command(
        "demogen_gym.cli.evaluate",
        _evaluate_inputs,
        _outputs(("--report", "file", False), ("--heatmap", "file", False)),
        _NOTHING,
    ),
    "import_demogen": Command(
        "demogen_gym.interop.demogen_import",
        _named("--source", "--masks"),
        _import_outputs,
        "interrupted: rerun the command with --overwrite to import again",
    ),
    "export": Command(
        "demogen_gym.interop.export",
        _named("--dataset"),
        _export_outputs,
        "interrupted: nothing was exported (an export appears whole or not at all); rerun the command",
    ),
    "train": Command(
        "demogen_gym.cli.train",
        _named("--dataset"),
        _outputs(("--out", "run", True)),
        f"interrupted: the last checkpoint stays in --out; {_RESUME}",
    ),
    "visualize": Command(
        "demogen_gym.cli.visualize",
        _named("--dataset", "--generated", "--report"),
        _outputs(("--out", "file", False)),
        _NOTHING,
    ),
    "identify_arm": Command(
        "demogen_gym.cli.identify_arm", _named("--source"), _outputs(("--out", "file", False)), _NOTHING
    ),
}
"""Every script's command (``scripts/<name>.py``): the one table of what each reads and writes."""


@contextlib.contextmanager
def _checked_parse(command: Command) -> Iterator[None]:
    """While the command's ``main`` parses its arguments: add ``--overwrite`` and check its inputs and outputs.

    The command's own parser is the one that reads the arguments (its options, abbreviations
    and errors stay as they are); the check runs on what it parsed, before any work.
    """
    real = argparse.ArgumentParser.parse_args

    def parse_args(parser: argparse.ArgumentParser, args: Any = None, namespace: Any = None) -> argparse.Namespace:
        argparse.ArgumentParser.parse_args = real  # the command's first parser only
        if "--overwrite" not in parser._option_string_actions:
            parser.add_argument(
                "--overwrite", action="store_true", help="replace existing outputs (never an input of the command)"
            )
        ns = real(parser, args, namespace)
        check_values(parser, ns)
        check_outputs(command.outputs(ns), command.inputs(ns), bool(ns.overwrite))
        _check_input_datasets(command, ns)
        sigint_point("parsed")
        return ns

    argparse.ArgumentParser.parse_args = parse_args  # type: ignore[method-assign]
    try:
        yield
    finally:
        argparse.ArgumentParser.parse_args = real  # type: ignore[method-assign]


DATASET_INPUTS = ("--source", "--dataset", "--generated", "--hold-out")
"""The options whose paths are this package's datasets, held to :func:`~demogen_gym.data.dataset.check_dataset`."""

_CHECKED = "_checked_input_datasets"  # the namespace's record of what _check_input_datasets loaded


def checked_input(ns: argparse.Namespace, path: str | Path) -> Any:
    """The dataset at ``path`` as the command's input check loaded and checked it, or None.

    A command that reads the same input again may take it from here instead (loading a dataset
    checks every chunk against its digests: a tenth of a second for a small source).
    """
    return getattr(ns, _CHECKED, {}).get(str(Path(path)))


def _check_input_datasets(command: Command, ns: argparse.Namespace) -> None:
    """Every input dataset's content checked before any work (one that does not load: the command says why)."""
    if command.module == "demogen_gym.interop.demogen_import":  # its --source is the official release's format
        return
    from demogen_gym.data.dataset import check_dataset, load_dataset

    checked = {}
    for option, path in command.inputs(ns):
        if option not in DATASET_INPUTS or not Path(path).is_dir():
            continue
        try:
            ds = load_dataset(path)
        except DemoGenError:  # missing, truncated, locked: the command says so in its own words
            continue
        check_dataset(ds)
        _check_dataset_env(ds)
        checked[str(Path(path))] = ds
    setattr(ns, _CHECKED, checked)


def _check_dataset_env(ds: Any) -> None:
    """A dataset's env as this installation knows it: its id registered, its keywords taken by that env.

    (The data layer below cannot ask Gymnasium's registry; every command can.)
    """
    from demogen_gym.data import keys
    from demogen_gym.exceptions import MalformedDatasetError

    env_id = ds.info.env_id
    if env_id not in gym.registry:
        raise MalformedDatasetError(
            f"{ds.path}: root attribute {keys.ATTR_ENV_ID!r} is {env_id!r}, an env this installation does not "
            "register (a plugin not installed, or a damaged attribute)"
        )
    unknown, known = unknown_env_keywords(env_id, dict(ds.info.env_kwargs))
    if unknown:
        raise MalformedDatasetError(
            f"{ds.path}: root attribute {keys.ATTR_ENV_KWARGS!r} holds {unknown[0]!r}, a keyword {env_id} does not "
            f"take (it takes {known})"
        )


def command_main(name: str, argv: list[str] | None = None) -> int:
    """Run the command ``name`` of :data:`COMMANDS` as its script does (the check, Ctrl-C), in this process.

    Returns:
        The command's exit status: its own; :data:`USAGE_ERROR` for an output refused by the
        input/output check (one ``error:`` line); 130 after Ctrl-C (one ``interrupted:`` line).
    """
    command = COMMANDS[name]
    _interrupted.update(line=command.interrupted, said=False)
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # from here a Ctrl-C is a KeyboardInterrupt
        sigint_point("import")
        main = importlib.import_module(command.module).main
        with _checked_parse(command):
            return main(argv)
    except KeyboardInterrupt:
        _end_progress_bars()
        _say_interrupted()
        return 130
    except (SelfOverwriteError, OutputExistsError) as err:
        print("error: " + " ".join(str(err).split()), file=sys.stderr)
        return USAGE_ERROR
    except DemoGenError as err:  # a main that does not run its work through run_command
        print("error: " + " ".join(str(err).split()), file=sys.stderr)
        return 1
    except BrokenPipeError:
        _quiet_stdout()
        return 1
    except OSError as err:
        print(f"error: {describe_os_error(err)}", file=sys.stderr)
        return 1
    finally:
        _interrupted.update(line=INTERRUPTED)


def _quiet_stdout() -> None:
    """Point stdout at /dev/null: its reader is gone (``| head``), and the exit must not flush to it."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _quiet_shutdown() -> None:
    """After Ctrl-C, no more words at exit.

    The work a KeyboardInterrupt cut short (zarr's pending asyncio tasks, objects finalised
    half-built) would each log a line as the interpreter ends.
    """
    logging.getLogger("asyncio").setLevel(logging.CRITICAL + 1)
    sys.unraisablehook = lambda unraisable: None
    # A coroutine the interrupt left unawaited warns when it is collected at exit ("sys:1: RuntimeWarning").
    warnings.filterwarnings("ignore", message="coroutine .* was never awaited", category=RuntimeWarning)


def _exit_interrupted(signum: int, frame: Any) -> None:
    """A Ctrl-C once the command's work is over: its line (if not said yet) and exit 130 at once."""
    with contextlib.suppress(Exception):  # what the command printed is kept (a flush already under way: lost)
        sys.stdout.flush()
    if not _interrupted["said"]:
        os.write(2, (_interrupted["line"] + "\n").encode())
    os._exit(130)


def run_script(name: str) -> int:
    """The entry of ``scripts/<name>.py``: :func:`command_main` on ``sys.argv``, then a clean exit.

    The script itself has already made Ctrl-C during start-up one line (``scripts/_startup.py``,
    before this module's imports); from here on it is a KeyboardInterrupt that the command
    handles, and after the command's work a Ctrl-C ends the process at once, in one line too.
    """
    status = command_main(name)
    if status == 130:
        _quiet_shutdown()
    else:  # the command's work is over: a Ctrl-C now cuts nothing short
        _interrupted["line"] = f"interrupted: while exiting, after the command had ended (status {status})"
    signal.signal(signal.SIGINT, _exit_interrupted)
    try:
        sigint_point("exit")
        sys.stdout.flush()
    except BrokenPipeError:
        _quiet_stdout()
    return status
