"""The docs site: it builds with warnings as errors, and the config reference names every key.

The site (``mkdocs.yml``, ``docs/``) is built here rather than in a CI job of its own, since CI
runs ``make test``; the docs packages are the ``docs`` extra, installed by ``make setup``.
"""

import dataclasses
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from demogen_gym.generation import GenerationConfig
from demogen_gym.generation.adr import ADR_KEYS, AdrConfig
from demogen_gym.generation.config_schema import _OBSTACLE_KEYS, _ROBOT_TWIN_KEYS, SCHEMA, validate_config
from demogen_gym.generation.motion_planning import Obstacles
from demogen_gym.generation.target_configurations import perturb_targets
from demogen_gym.robots.robot_model_arm import DEFAULT_CONTROL_PERIOD, DEFAULT_MAX_RESIDUAL, RobotModelArm

ROOT = Path(__file__).resolve().parents[1]
CONFIG_PAGE = ROOT / "docs" / "generation_config.md"
# The env twin's keys are a literal inside the schema's check, not a constant: the page's
# table is checked against what the schema accepts (below) instead of against a list.
ENV_TWIN_EXAMPLE = {
    "env": "DemoGen/PickCube-v0",
    "fit": True,
    "scales": {"weld_time_constant": 1.0},
    "latency": 0,
    "fit_latency": 2,
    "max_residual": 0.005,
}


def _tables(page: str) -> dict[str, dict[str, list[str]]]:
    """Per heading of ``page``: its table rows, keyed by the row's first cell (a `code` name)."""
    sections: dict[str, dict[str, list[str]]] = {}
    heading = ""
    for line in page.splitlines():
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
            sections.setdefault(heading, {})
        m = re.match(r"\|\s*`([^`]+)`\s*\|(.*)\|\s*$", line)
        if m:
            cells = [c.strip() for c in m.group(2).split("|")]
            sections[heading][m.group(1)] = cells
    return sections


def _toml(value: Any) -> str:
    """``value`` as the page writes it in TOML (an integral float without its ``.0``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return repr(value)


def _default(cls: type, name: str) -> Any:
    return {f.name: f.default for f in dataclasses.fields(cls)}[name]


@pytest.fixture(scope="module")
def tables() -> dict[str, dict[str, list[str]]]:
    return _tables(CONFIG_PAGE.read_text())


def test_config_reference_lists_every_key(tables):
    """Every key ``generate.py --config`` accepts has a row, and every row is a key it accepts."""
    assert set(tables["Top-level keys"]) == set(SCHEMA)
    assert set(tables["`[obstacles]`"]) == set(_OBSTACLE_KEYS)
    assert set(tables["`[adr]`"]) == set(ADR_KEYS)
    assert set(tables["Robot-model twin"]) == set(_ROBOT_TWIN_KEYS)
    env_twin = set(tables["Env twin"])
    assert env_twin == set(ENV_TWIN_EXAMPLE), "update ENV_TWIN_EXAMPLE with the page"
    validate_config({"arm_simulation": ENV_TWIN_EXAMPLE})  # every documented env-twin key is accepted
    check, _ = SCHEMA["arm_simulation"]
    assert not check({**ENV_TWIN_EXAMPLE, "undocumented": 1})  # the schema does refuse unknown keys


def test_config_reference_rows_are_complete(tables):
    """Each row states the value, the default and the paper's value (the paper column may say "—")."""
    for heading in ("Top-level keys", "`[obstacles]`", "`[adr]`", "Env twin", "Robot-model twin"):
        for key, cells in tables[heading].items():
            assert len(cells) == 4 and all(cells), f"{heading}: the row of {key} has an empty cell: {cells}"


def test_config_reference_defaults_match_the_code(tables):
    """The stated defaults are the code's, where the code has them as plain values."""
    top, adr, obstacles, robot = (tables[h] for h in ("Top-level keys", "`[adr]`", "`[obstacles]`", "Robot-model twin"))
    expected = [
        *((top, k, _default(GenerationConfig, k)) for k in ("parse_metric", "motion_length", "visibility")),
        *((top, k, _default(GenerationConfig, k)) for k in ("ee_orientation", "settle_steps", "parse_threshold")),
        (top, "perturb_offset", inspect.signature(perturb_targets).parameters["offset"].default),
        *((adr, k, _default(AdrConfig, k)) for k in ("disturbances", "radius", "window", "hold_steps", "span")),
        *((obstacles, k, _default(Obstacles, k)) for k in ("clearance", "insert_points")),
        *((robot, k, _default(RobotModelArm, k)) for k in ("kp", "damping_ratio", "latency")),
        (robot, "control_period", DEFAULT_CONTROL_PERIOD),
        (robot, "max_residual", DEFAULT_MAX_RESIDUAL),
    ]
    for table, key, value in expected:
        default_cell = table[key][1]
        assert f"`{_toml(value)}`" in default_cell, f"{key}: the code's default is {value!r}, the page: {default_cell}"


def _public_modules() -> list[str]:
    """The dotted names of the package's public modules, as the API pages' generator finds them."""
    names = []
    for path in sorted((ROOT / "demogen_gym").rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        parts = parts[:-1] if parts[-1] == "__init__" else parts
        if not any(p.startswith("_") for p in parts):
            names.append(".".join(parts))
    return names


def test_docs_build_strict(tmp_path):
    """``mkdocs build --strict`` succeeds, and the API reference has a page for every module."""
    site = tmp_path / "site"
    env = {**os.environ, "DISABLE_MKDOCS_2_WARNING": "true", "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"), "-d", str(site)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    # A module's page and a package's (its folder's index.md) both end up as <dotted path>/index.html.
    pages = {name: site / "api" / Path(*name.split(".")) / "index.html" for name in _public_modules()}
    missing = [name for name, page in pages.items() if not page.is_file()]
    assert not missing, f"no API page for {missing}"
    pipeline = (site / "api" / "demogen_gym" / "generation" / "pipeline" / "index.html").read_text()
    assert "GenerationConfig" in pipeline and ":func:" not in pipeline  # docstrings rendered, roles as code
