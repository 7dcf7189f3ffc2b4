"""Safe outputs: one writer at a time (OS file locks) and no command writing over its own input.

A writer takes an exclusive, non-blocking ``flock`` on ``<output>.lock`` (a sibling of the
output's *resolved* path, so that the lock exists before the output does and covers its
creation, and two spellings of one output, a symlink or ``..``, share one lock). The OS
drops the lock when its holder dies, however it dies, so a lock file left by a killed
process is stale by construction: the next writer simply gets the lock. The holder's pid
is written into the file so that a refused writer can name it.

:func:`check_outputs` is the one input/output check of every command: no output may be,
contain, lie inside or alias one of the command's inputs (compared by resolved path and by
file identity), ``--overwrite`` never lifts that, and an output that exists is refused
without ``--overwrite`` (or, when it is not of the output's kind, even with it).

Example:
    >>> with OutputLock("data/generated/pick_cube.zarr"):  # doctest: +SKIP
    ...     ...  # write the dataset
"""

from __future__ import annotations

import errno
import fcntl
import os
import signal
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from demogen_gym.exceptions import DemoGenError, OutputLockedError, SelfOverwriteError

__all__ = [
    "SIGINT_AT",
    "Output",
    "OutputExistsError",
    "OutputLock",
    "check_outputs",
    "check_writable",
    "lock_path",
    "path_relation",
    "refuse_self_overwrite",
    "sigint_point",
    "write_text_atomic",
]

SIGINT_AT = "DEMOGEN_SIGINT_AT"
"""Fault injection: the environment variable naming the moment at which a command sends
itself SIGINT (a Ctrl-C there, exactly): ``startup``, ``import``, ``parsed``, ``locked``, ``exit``."""


def sigint_point(moment: str) -> None:
    """Send this process SIGINT if :data:`SIGINT_AT` names ``moment`` (a no-op otherwise)."""
    if os.environ.get(SIGINT_AT) == moment:
        os.kill(os.getpid(), signal.SIGINT)


class OutputExistsError(DemoGenError, ValueError):
    """An output exists and ``--overwrite`` was not given, or it is not of the kind the command writes."""


def lock_path(path: str | Path) -> Path:
    """The lock file of an output: ``<resolved output>.lock`` next to it (every spelling of it gets the same)."""
    path = Path(os.path.realpath(path))
    return path.with_name(path.name + ".lock")


def _holder_pid(file: Path) -> str:
    try:
        text = file.read_text().strip()
    except OSError:
        return "unknown"
    return text if text.isdigit() else "unknown"


class OutputLock:
    """An exclusive lock on an output path, held from :meth:`acquire` to :meth:`release`.

    Args:
        path: the output (file or directory) to lock; it need not exist yet.

    Raises:
        OutputLockedError: (from :meth:`acquire`) another process, or another writer in
            this process, holds the lock.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.file = lock_path(self.path)
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def acquire(self) -> OutputLock:
        """Take the lock at once or raise; returns ``self``."""
        if self._fd is not None:
            return self
        self.file.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.file, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as err:
                os.close(fd)
                if err.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
                pid = _holder_pid(self.file)
                who = "this process" if pid == str(os.getpid()) else f"pid {pid}"
                raise OutputLockedError(
                    f"{self.path}: being written by another writer ({who}, lock {self.file}); "
                    "wait for it to finish or use another output"
                ) from None
            # A releasing holder unlinks the file: if ours was unlinked (or replaced) between
            # open and flock, the lock is on an orphan inode that a newcomer would not see.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.file).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        sigint_point("locked")
        return self

    def release(self) -> None:
        """Drop the lock and remove its file (idempotent)."""
        if self._fd is None:
            return
        try:
            self.file.unlink(missing_ok=True)
        except OSError:
            pass  # a read-only parent: the stale file is harmless (the lock is the flock)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _inside(a: Path, ra: Path, b: Path) -> bool:
    """Whether ``a`` (resolved ``ra``) lies inside ``b``, by resolved path or by a parent's file identity."""
    rb = Path(os.path.realpath(b))
    if rb in ra.parents:
        return True
    ident = _identity(b)  # a bind mount or another name of b's folder among a's parents
    return ident is not None and any(_identity(parent) == ident for parent in ra.parents)


def path_relation(output: str | Path, item: str | Path) -> str | None:
    """How ``output`` collides with ``item``, in words, or None when they are apart.

    Paths are compared resolved (symlinks, ``..``, a trailing slash) and by file identity
    (``st_dev``, ``st_ino``: hard links, bind mounts).

    Example:
        >>> path_relation("/data/a.zarr/", "/data/a.zarr")
        'the same path'
        >>> path_relation("/data/b/../a.zarr", "/data/a.zarr")
        'both are /data/a.zarr'
        >>> path_relation("/data", "/data/a.zarr")
        'it contains that path'
    """
    a, b = Path(output), Path(item)
    ra, rb = Path(os.path.realpath(a)), Path(os.path.realpath(b))
    if ra == rb:
        return "the same path" if a == b else f"both are {ra}"
    ia, ib = _identity(a), _identity(b)
    if ia is not None and ia == ib:
        return "the same file by another name"
    if _inside(a, ra, b):
        return "it lies inside that path"
    if _inside(b, rb, a):
        return "it contains that path"
    if ia is not None and a.is_file() and a.stat().st_nlink > 1 and b.is_dir():  # a hard link into a folder input
        for folder, _, files in os.walk(b):
            if any(_identity(Path(folder, f)) == ia for f in files):
                return "it is a hard link to a file inside that path"
    return None


def refuse_self_overwrite(output: str | Path, inputs: Iterable[str | Path | None], what: str = "output") -> None:
    """Refuse an output that is one of the inputs, lies inside one, or contains one.

    Paths are compared resolved (symlinks, ``..``) and by file identity (hard links, bind
    mounts), so the same file reached by two names is caught.

    Raises:
        SelfOverwriteError: naming both paths.
    """
    out = Path(output)
    for item in inputs:
        if item is None:
            continue
        how = path_relation(out, item)
        if how is not None:
            raise SelfOverwriteError(f"{out}: the {what} would overwrite the input {item} ({how})")


@dataclass(frozen=True)
class Output:
    """One output of a command, as :func:`check_outputs` checks it.

    Attributes:
        option: the command-line option that names it (for the message).
        path: where it goes, as given.
        kind: ``"dataset"`` (a zarr folder), ``"file"`` or ``"run"`` (a training run folder).
        resumable: an existing output of this kind is resumed (generate, collect), not refused.
    """

    option: str
    path: Path
    kind: Literal["dataset", "file", "run"] = "file"
    resumable: bool = False


def _is_zarr(path: Path) -> bool:
    return (path / ".zgroup").is_file() or (path / "zarr.json").is_file()


def _refuse_inside_dataset(out: Output) -> None:
    """An output inside an existing dataset (any zarr folder above it) would be taken for part of that dataset."""
    for parent in Path(os.path.abspath(out.path)).parents:
        if parent.is_dir() and _is_zarr(parent):
            raise SelfOverwriteError(
                f"{out.option} {out.path}: lies inside the dataset {parent}; not written there, even with "
                "--overwrite: choose a path outside it"
            )


def _check_existing(out: Output, overwrite: bool) -> None:
    path = out.path
    if not path.exists():  # nothing there (a dangling symlink too: the writer makes its target)
        return
    where = f"{out.option} {path}"
    if out.kind == "file":
        if path.is_dir():
            raise OutputExistsError(f"{where}: is a folder, not a file; not replaced, even with --overwrite")
        if not overwrite:
            raise OutputExistsError(f"{where}: already exists; pass --overwrite to replace it")
        return
    if not path.is_dir():
        raise OutputExistsError(
            f"{where}: is a file, not a {'dataset' if out.kind == 'dataset' else 'run folder'}; "
            "not replaced, even with --overwrite"
        )
    entries = sorted(p.name for p in path.iterdir())
    if not entries:  # an empty folder: nothing to lose
        if not overwrite:
            raise OutputExistsError(f"{where}: already exists (an empty folder); pass --overwrite to use it")
        return
    shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
    if out.kind == "dataset":
        if not _is_zarr(path):
            raise OutputExistsError(
                f"{where}: exists and is not a dataset (it holds {shown}); not replaced, even with --overwrite: "
                "remove it yourself or choose another path"
            )
        if not (overwrite or out.resumable):
            raise OutputExistsError(f"{where}: already exists; pass --overwrite to replace it")
        return
    # a training run folder: a partial run resumes; a finished one is trained again only with --overwrite
    if not {"ckpt.pt", "train_log.json"} & set(entries):
        raise OutputExistsError(
            f"{where}: exists and is not a training run folder (it holds {shown}); not written into, even with "
            "--overwrite: choose another path"
        )
    if "train_log.json" in entries and not overwrite:
        raise OutputExistsError(f"{where}: holds a finished training run; pass --overwrite to train it again")


def check_outputs(outputs: Sequence[Output], inputs: Sequence[tuple[str, str | Path]], overwrite: bool = False) -> None:
    """The input/output check of a command, before it does any work.

    Args:
        outputs: what the command writes.
        inputs: ``(option, path)`` of everything it reads (datasets, configs, files a config
            names, masks, checkpoints, reports).
        overwrite: whether ``--overwrite`` was given (it never lets an output touch an input).

    Raises:
        SelfOverwriteError: an output is an input (by any name), lies inside one or contains
            one, or two outputs collide; one line naming both options and paths.
        OutputExistsError: an output exists and ``overwrite`` is False, or it exists and is
            not of its kind (a folder of notes where a dataset goes is never deleted).
    """
    for i, out in enumerate(outputs):
        for option, item in inputs:
            how = path_relation(out.path, item)
            if how is not None:
                raise SelfOverwriteError(
                    f"{out.option} {out.path}: would overwrite the input {option} {item} ({how}); "
                    "not allowed, even with --overwrite"
                )
        for other in outputs[:i]:
            how = path_relation(out.path, other.path)
            if how is not None:
                raise SelfOverwriteError(
                    f"{out.option} {out.path}: would overwrite the output {other.option} {other.path} ({how})"
                )
    for out in outputs:
        _refuse_inside_dataset(out)
        _check_existing(out, overwrite)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write a text file by a rename: a reader (or a kill) sees the old file or the new, never half.

    Raises:
        OSError: the folder cannot be written (read-only, disk full); the temp file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def check_writable(path: str | Path) -> None:
    """Fail now, not after the work, if ``path``'s folder cannot take a new file.

    Raises:
        OSError: naming the folder (read-only, disk full, not a folder).
    """
    folder = Path(path).parent
    folder.mkdir(parents=True, exist_ok=True)
    probe = folder / f".{Path(path).name}.{os.getpid()}.probe"
    probe.write_bytes(b"\0" * 4096)  # a whole block: a full disk fails here too
    probe.unlink()
