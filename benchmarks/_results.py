"""Shared helper: each benchmark rewrites its own sections, on its page and in the index.

``benchmarks/RESULTS.md`` is the index: the headline DP3 table first, then one short section per
benchmark (by hand: what it measures) holding, for each section of the benchmark's page, an entry the
script writes: its key figures, the commit and a link. The full sections live on the benchmark's page,
``benchmarks/results/<page>.md`` (one page per script; obstacle_policies.py shares obstacles.py's). A
rerun replaces only what lies between a section's markers (``<!-- NAME:start -->`` ...
``<!-- NAME:end -->``), on the page and in the index, so the notes written by hand around them stay.

A study (``studies/<name>/``) writes its section into its own README: no ``page``, ``path`` the README.
"""

from __future__ import annotations

import os
import platform
import re
import subprocess
import time
from collections.abc import Iterable
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")
HEADER = "# Benchmark results\n\nEach section is written by the script named in it; rerun that command to reproduce.\n"
PAGE_HEADER = (
    "# Benchmark results: {page}\n\n"
    "Each section is written by the script named in it; rerun that command to reproduce. "
    "Index: [RESULTS.md](../RESULTS.md).\n"
)


def commit() -> str:
    """The checkout's short commit hash, or ``"?"`` outside a git checkout."""
    out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=RESULTS.parent)
    return out.stdout.strip() or "?"


def machine() -> str:
    """The cores, CPU, Python, commit and date of a run, for a section's ``Machine:`` line."""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown CPU"
    when = time.strftime("%Y-%m-%d")
    return f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, commit {commit()}, {when}"


def page_path(page: str, index: Path = RESULTS) -> Path:
    """The page ``page`` of the index ``index``: ``results/<page>.md`` beside it."""
    return index.parent / "results" / f"{page}.md"


def anchor(heading: str) -> str:
    """The fragment a Markdown renderer (GitHub's) gives a heading: lower case, punctuation dropped, '-' for ' '."""
    return re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")


def spread(values: Iterable[float], fmt: str = "{:.0f}") -> str:
    """``"a"`` when the values print alike, else ``"lo-hi"``: a summary's range over tasks or seeds."""
    values = list(values)
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo}-{hi}"


def _replace(path: Path, name: str, block: str, header: str) -> None:
    """Replace the text between ``name``'s markers in ``path`` by ``block`` (appended when it has none)."""
    text = path.read_text() if path.exists() else header
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    section = f"{start}\n{block}\n{end}"
    pattern = re.compile(re.escape(start) + ".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _: section, text) if pattern.search(text) else text.rstrip() + "\n\n" + section + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def write_section(
    name: str, command: str, body: str, path: Path = RESULTS, *, page: str | None = None, summary: str | None = None
) -> None:
    """Replace (or append) the section ``name``: on ``page`` with its index entry, or in ``path`` itself.

    Args:
        name: the section's heading, which also names its markers.
        command: the command line that reproduces it (shown in backquotes).
        body: the section's figures and their description.
        path: with ``page``, the index (RESULTS.md; another file in tests); without, the file the section
            goes to (a study's README).
        page: the benchmark's page, ``results/<page>.md`` beside the index: the section goes there and an
            entry for it, linking to it, to the index.
        summary: the entry's key figures: one line (a list item), or a block shown as it is (the headline
            table). None: the entry only links to the page.
    """
    section = f"## {name}\n\nReproduce: `{command}`  \nMachine: {machine()}\n\n{body.strip()}"
    if page is None:
        _replace(path, name, section, HEADER)
        return
    target = page_path(page, path)
    _replace(target, name, section, PAGE_HEADER.format(page=page))
    link = f"[{name}]({target.relative_to(path.parent).as_posix()}#{anchor(name)})"
    when = f"commit {commit()}, {time.strftime('%Y-%m-%d')}"
    if summary is None:
        entry = f"- {link}: figures on its page ({when})."
    elif "\n" in summary.strip():
        entry = f"{summary.strip()}\n\nThe whole section: {link} ({when})."
    else:
        entry = f"- {link}: {summary.strip()} ({when})."
    _replace(path, name, entry, HEADER)
