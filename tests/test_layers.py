"""Layers only point down: nothing under ``demogen_gym/envs/`` imports the layers above it."""

from __future__ import annotations

import ast
from pathlib import Path

import demogen_gym

ENVS_DIR = Path(demogen_gym.__file__).parent / "envs"
# Collection, learning and evaluation build on the envs; an env importing them is an arrow up.
FORBIDDEN = ("demogen_gym.policies", "demogen_gym.training", "demogen_gym.evaluation")


def _imported_modules(tree: ast.AST) -> list[tuple[int, str]]:
    """Every ``import x`` / ``from x import y`` target (also ``x.y``) in ``tree``, with its line, lazy ones included."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
            # ``from demogen_gym import policies`` names the package in the alias, not the module.
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


def _is_forbidden(module: str) -> bool:
    return any(module == bad or module.startswith(bad + ".") for bad in FORBIDDEN)


def test_envs_import_nothing_from_upper_layers() -> None:
    sources = sorted(ENVS_DIR.rglob("*.py"))
    assert sources, ENVS_DIR
    offences = [
        f"{path.relative_to(ENVS_DIR.parent)}:{line}: {module}"
        for path in sources
        for line, module in _imported_modules(ast.parse(path.read_text(), filename=str(path)))
        if _is_forbidden(module)
    ]
    assert not offences, "envs/ imports an upper layer:\n" + "\n".join(offences)


def test_the_check_sees_lazy_and_from_imports() -> None:
    tree = ast.parse("def f():\n    from demogen_gym import policies\n    import demogen_gym.training.x\n")
    assert [m for _, m in _imported_modules(tree) if _is_forbidden(m)] == [
        "demogen_gym.policies",
        "demogen_gym.training.x",
    ]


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
