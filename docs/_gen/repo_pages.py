"""A MkDocs hook: render the repository's Markdown files that live outside ``docs/`` into the site.

The benchmark results (``benchmarks/RESULTS.md``) and the validity notes are written by the
benchmark scripts next to their data, and the docs pages link to them by their place in the
repository (``../benchmarks/RESULTS.md``), which is right when the pages are read on a code
host. MkDocs only knows files under ``docs/``, so this hook adds each file of
:data:`REPO_GLOBS` to the site under ``repo/`` (read in place: nothing is copied into the
repository) and points such links at it. Any other link that leaves ``docs/`` is left alone,
so the strict build still reports it.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

REPO_GLOBS = (
    "benchmarks/RESULTS.md",
    "benchmarks/validity_notes.md",
    "benchmarks/results/*.md",
    "studies/README.md",
    "studies/*/README.md",
)
"""Repository files (globs from the root) rendered into the site: the benchmarks' index and pages, the studies."""


def _repo_pages(root: Path) -> tuple[str, ...]:
    return tuple(sorted({p.relative_to(root).as_posix() for pattern in REPO_GLOBS for p in root.glob(pattern)}))


SITE_DIR = "repo"
"""Where in the site they are rendered."""

# A Markdown link or image target: ](target) or ](target#anchor), no spaces or title.
_LINK = re.compile(r"\]\((?P<path>[^)\s#]+)(?P<anchor>#[^)\s]*)?\)")


def _root(config: Any) -> Path:
    return Path(config["config_file_path"]).parent


def on_files(files: Files, config: Any) -> Files:
    """Add every file of :data:`REPO_GLOBS` as a page under :data:`SITE_DIR`."""
    for rel in _repo_pages(_root(config)):
        path = _root(config) / rel
        files.append(File.generated(config, f"{SITE_DIR}/{rel}", abs_src_path=str(path)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    """Point links from a docs page to a file of :data:`REPO_GLOBS` at its page in the site."""
    docs = Path(config["docs_dir"]).resolve().relative_to(_root(config).resolve()).as_posix()
    if page.file.src_uri.startswith(f"{SITE_DIR}/"):
        return markdown  # a repository page itself: its links are relative to its own folder
    here = posixpath.dirname(page.file.src_uri)

    def repoint(m: re.Match[str]) -> str:
        target = posixpath.normpath(posixpath.join(docs, here, m["path"]))
        if target not in _repo_pages(_root(config)):
            return m[0]
        new = posixpath.relpath(f"{SITE_DIR}/{target}", here or ".")
        return f"]({new}{m['anchor'] or ''})"

    return _LINK.sub(repoint, markdown)
