"""Generate the API reference: one page per module of ``demogen_gym``, found by walking the package.

Run by the mkdocs-gen-files plugin at build time (``mkdocs.yml``); nothing it writes is committed.
The modules are found on disk, not imported and not listed by hand, so a module that moves to
another sub-package, or one that imports an optional simulator, is documented where it now lies
(mkdocstrings reads the source statically with griffe).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mkdocs_gen_files

PACKAGE = "demogen_gym"
ROOT = Path(mkdocs_gen_files.config["config_file_path"]).parent
API = Path("api")


def module_paths(package_dir: Path) -> list[tuple[str, ...]]:
    """Dotted-name parts of every public module and package under ``package_dir``, sorted.

    A package is its ``__init__.py``; a name starting with ``_`` (private) is skipped, as is
    everything under a private package, and folders without ``__init__.py`` are not packages.
    """
    found = []
    for path in sorted(package_dir.rglob("*.py")):
        rel = path.relative_to(package_dir.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        if any(p.startswith("_") for p in parts):
            continue
        # Every folder up to the module must be a package, or griffe cannot name the module.
        if not all((package_dir.parent.joinpath(*parts[:i]) / "__init__.py").is_file() for i in range(1, len(parts))):
            continue
        found.append(parts)
    return found


def page_path(parts: tuple[str, ...], is_package: bool) -> Path:
    """Where a module's page lies in the site: a package's as the ``index.md`` of its folder."""
    return API.joinpath(*parts, "index.md") if is_package else API.joinpath(*parts[:-1], f"{parts[-1]}.md")


def nav_tree(modules: list[tuple[str, ...]], packages: set[tuple[str, ...]]) -> list[Any]:
    """The API reference's nav entries: one section per package, its page first, then its modules."""
    children: dict[tuple[str, ...], list[Any]] = {(): []}
    for parts in modules:  # sorted: a package comes before its modules
        if parts in packages:
            children[parts] = [page_path(parts, True).as_posix()]
            children[parts[:-1]].append({parts[-1]: children[parts]})
        else:
            children[parts[:-1]].append({parts[-1]: page_path(parts, False).as_posix()})
    return children[()]


def replace_nav_entry(nav: list[Any], target: str, entries: list[Any]) -> bool:
    """Put ``entries`` after the nav item whose page is ``target``, in a section of that item's title."""
    for i, item in enumerate(nav):
        if isinstance(item, dict):
            (title, value), *_ = item.items()
            if value == target:
                nav[i] = {title: [target, *entries]}
                return True
            if isinstance(value, list) and replace_nav_entry(value, target, entries):
                return True
    return False


modules = module_paths(ROOT / PACKAGE)
packages = {p for p in modules if (ROOT.joinpath(*p) / "__init__.py").is_file()}
index_lines = [
    "# API reference",
    "",
    "Generated from the docstrings at every build, one page per module of the package "
    "(found by walking `demogen_gym/`, so it follows modules as they move).",
    "",
]
for parts in modules:
    page = page_path(parts, parts in packages)
    name = ".".join(parts)
    with mkdocs_gen_files.open(page, "w") as f:
        f.write(f"# `{name}`\n\n::: {name}\n")
    index_lines.append(f"{'    ' * (len(parts) - 1)}- [`{name}`]({page.relative_to(API).as_posix()})")

with mkdocs_gen_files.open(API / "index.md", "w") as f:
    f.write("\n".join(index_lines) + "\n")

# The nav is read after the files are generated: the reference's entry (``api/index.md`` in
# mkdocs.yml) becomes a section holding the module tree, so every page is in the sidebar.
nav = mkdocs_gen_files.config["nav"]
if nav is not None and not replace_nav_entry(nav, (API / "index.md").as_posix(), nav_tree(modules, packages)):
    raise SystemExit("mkdocs.yml: the nav has no entry for api/index.md to hang the API reference on")
