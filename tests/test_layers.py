"""The package's layers are its folders, and imports only point down (issue 35).

Every module of ``demogen_gym`` belongs to the layer its folder names (:data:`LAYERS`); a module
may import from its own layer and the layers below, never from one above, and no module imports
itself back through others (no circle). Lazy imports inside functions count; imports under
``if TYPE_CHECKING:`` do not (they never run). A bare ``import demogen_gym`` is the package root,
which Python runs before any of its modules anyway (it registers the env ids).

The generation core also imports no simulator, no Ray and no command-line parsing.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import demogen_gym

PACKAGE = Path(demogen_gym.__file__).parent
ENVS_DIR = PACKAGE / "envs"
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("errors", ("exceptions",)),
    ("geometry", ("geometry",)),
    ("data", ("data",)),
    ("generation core", ("generation",)),
    ("simulation and robots", ("envs", "wrappers", "robots", "distributed")),
    ("learning", ("experts", "policies", "learning", "interop")),
    ("applications", ("cli",)),
)
"""Bottom to top: the layer's name and the top-level modules / sub-packages of ``demogen_gym`` in it."""
CORE_FORBIDDEN = ("mujoco", "gymnasium", "metaworld", "robosuite", "gymnasium_robotics", "ray", "torch", "argparse")
"""Third-party (and CLI) modules the generation core must not import: it is numpy/scipy over typed records."""


def module_name(path: Path) -> str:
    """``demogen_gym/a/b.py`` -> ``demogen_gym.a.b`` (a package's ``__init__`` is the package)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer_of(module: str) -> int | None:
    """The index in :data:`LAYERS` of a ``demogen_gym`` module; None for the package root."""
    parts = module.split(".")
    if parts[0] != "demogen_gym":
        raise ValueError(module)
    if len(parts) == 1:
        return None
    for i, (_, members) in enumerate(LAYERS):
        if parts[1] in members:
            return i
    raise LookupError(f"{module} is in no layer: put it in a layer's folder (tests/test_layers.py LAYERS)")


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for n in ast.walk(node))
    return skip


def _imported_modules(tree: ast.AST, here: str = "demogen_gym", package: bool = False) -> list[tuple[int, str]]:
    """Every module an ``import`` / ``from ... import`` that can run names, with its line, lazy ones included.

    ``from a import b`` yields ``a`` and ``a.b`` (``b`` may be a submodule); relative imports are
    resolved against ``here`` (a package's ``__init__`` when ``package``).
    """
    skip = _type_checking_nodes(tree)
    found = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = here.split(".") if package else here.split(".")[:-1]
                parent = parent[: len(parent) - (node.level - 1)]
                base = ".".join([*parent, *([node.module] if node.module else [])])
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
    return found


def _modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _internal_imports() -> dict[str, list[tuple[int, str]]]:
    """Per module, the package's modules it imports (an ``a.b`` that is a name in ``a`` counts as ``a``)."""
    modules = _modules()
    out = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        targets = []
        for line, target in _imported_modules(tree, name, path.name == "__init__.py"):
            if target.split(".")[0] != "demogen_gym":
                continue
            while target not in modules and "." in target:
                target = target.rsplit(".", 1)[0]
            if target != name and target in modules:
                targets.append((line, target))
        out[name] = sorted(set(targets))
    return out


def test_every_module_is_in_a_layer() -> None:
    homeless = []
    for name in _modules():
        try:
            layer_of(name)
        except LookupError as err:
            homeless.append(str(err))
    assert not homeless, "\n".join(homeless)


def test_imports_only_point_down() -> None:
    offences = []
    for name, targets in _internal_imports().items():
        mine = layer_of(name)
        for line, target in targets:
            theirs = layer_of(target)
            if mine is not None and theirs is not None and theirs > mine:
                offences.append(
                    f"{name}:{line} ({LAYERS[mine][0]}) imports {target} ({LAYERS[theirs][0]}), a layer above it"
                )
    assert not offences, "imports upward:\n" + "\n".join(offences)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_no_module_imports_itself_back() -> None:
    graph = {name: {t for _, t in targets if t != "demogen_gym"} for name, targets in _internal_imports().items()}
    assert not _cycles(graph), f"import circles: {_cycles(graph)}"


def test_the_cycle_finder_finds_a_circle_and_only_it() -> None:
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_core_imports_no_simulator_ray_or_cli() -> None:
    offences = []
    for path in sorted((PACKAGE / "generation").rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for line, target in _imported_modules(tree, module_name(path), path.name == "__init__.py"):
            if target.split(".")[0] in CORE_FORBIDDEN:
                offences.append(f"{path.relative_to(PACKAGE)}:{line}: {target}")
    assert not offences, "the generation core imports a simulator / Ray / the CLI:\n" + "\n".join(offences)


def test_importing_the_core_loads_no_simulator() -> None:
    """What runs: the core in a fresh interpreter loads none of them (but gymnasium: the root registers the ids)."""
    heavy = [m for m in CORE_FORBIDDEN if m not in ("gymnasium", "argparse")]
    code = (
        "import sys, demogen_gym.generation, demogen_gym.generation.pipeline, demogen_gym.generation.bimanual\n"
        f"print(sorted(m for m in {heavy!r} if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def test_the_import_check_sees_lazy_relative_and_from_imports_not_type_checking_ones() -> None:
    tree = ast.parse(
        "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from demogen_gym.cli import args\n"
        "def f():\n    from demogen_gym import learning\n    import demogen_gym.learning.training\n"
        "from . import pose\nfrom ..data import keys\n"
    )
    names = [m for _, m in _imported_modules(tree, "demogen_gym.geometry.camera")]
    assert "demogen_gym.cli.args" not in names
    assert {"demogen_gym.learning", "demogen_gym.learning.training", "demogen_gym.geometry.pose"} <= set(names)
    assert "demogen_gym.data.keys" in names


def test_a_module_outside_every_layer_is_named() -> None:
    with pytest.raises(LookupError, match="demogen_gym.stray is in no layer"):
        layer_of("demogen_gym.stray")
    assert layer_of("demogen_gym.cli.generate") == len(LAYERS) - 1
    assert layer_of("demogen_gym.generation.pipeline") < layer_of("demogen_gym.envs.factory")


def test_old_module_paths_import_the_moved_module_with_a_warning() -> None:
    code = (
        "import warnings, demogen_gym\n"
        "from demogen_gym.data import keys\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    import demogen_gym.keys as old\n"
        "    from demogen_gym.evaluation import evaluate\n"
        "print(old is keys, evaluate.__module__, [str(x.message) for x in w])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.startswith("True demogen_gym.learning.evaluation"), out
    assert "demogen_gym.keys moved to demogen_gym.data.keys" in out
    assert "demogen_gym.evaluation moved to demogen_gym.learning.evaluation" in out


def test_every_old_path_points_at_a_module_that_exists() -> None:
    modules = _modules()
    missing = sorted(f"{old} -> {new}" for old, new in demogen_gym.MOVED.items() if new not in modules)
    assert not missing, missing
    assert not set(demogen_gym.MOVED) & set(modules), "an old path is a module again"


# The envs whose spaces and action parsing must be the shared ones (the adroit hand's 31-D
# layout is its own: it is not in this list).
SHARED_SPACES = ("mujoco_task_env.py", "metaworld_env.py", "robosuite_env.py", "real_robot.py")


def _calls(tree: ast.AST) -> list[tuple[int, str]]:
    """``a.b(...)`` and ``f(...)`` calls in ``tree`` as ``"a.b"`` / ``"f"``, with their lines."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
                found.append((node.lineno, f"{func.value.id}.{func.attr}"))
            elif isinstance(func, ast.Name):
                found.append((node.lineno, func.id))
    return found


def test_sim_and_real_envs_build_spaces_and_parse_actions_in_one_place() -> None:
    own = ("spaces.Box", "spaces.Dict", "check_action")  # envs/spaces.py's job
    offences = [
        f"{name}:{line}: {call}"
        for name in SHARED_SPACES
        for line, call in _calls(ast.parse((ENVS_DIR / name).read_text()))
        if call in own
    ]
    assert not offences, "build spaces / parse actions with demogen_gym.envs.spaces:\n" + "\n".join(offences)


def test_the_space_check_sees_calls() -> None:
    tree = ast.parse("x = spaces.Box(0, 1)\ny = check_action(a)\nz = spaces_box()\n")
    assert [c for _, c in _calls(tree)] == ["spaces.Box", "check_action", "spaces_box"]
