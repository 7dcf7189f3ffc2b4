"""The generation config's schema, checked in one place.

A config (TOML or JSON, see ``scripts/generate.py --config``) is a table of the keys in
:data:`SCHEMA`. :func:`validate_config` checks every key before anything runs; each message
names the key, the value and what is allowed, e.g.
``tracking_lag must be an integer in [0, 1000] (steps) or null, got -2``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.adr import ADR_KEYS, adr_config_from_table
from demogen_gym.generation.observation_synthesis import EE_ORIENTATIONS
from demogen_gym.generation.obstacles import load_obstacles, shapes_from_table
from demogen_gym.generation.visibility import VISIBILITY_MODES

__all__ = ["SCHEMA", "validate_config"]


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return (isinstance(v, int | float) and not isinstance(v, bool)) and math.isfinite(v)


def _non_negative_int(v: Any) -> bool:
    return _is_int(v) and v >= 0


MAX_SETTLE_STEPS = 1000
"""The most frames a demo may hold before a skill: more than any task's episode (250 steps at most),
so a larger value can only make demos no env replays (and, at 10^9, arrays no memory holds)."""


def _steps(v: Any) -> bool:
    """A settle, lag or lead in steps: at most MAX_SETTLE_STEPS (longer than any episode shifts every frame out)."""
    return _non_negative_int(v) and v <= MAX_SETTLE_STEPS


def _point(v: Any) -> bool:
    return isinstance(v, list | tuple) and len(v) == 3 and all(_is_number(x) for x in v)


def _threshold(v: Any) -> bool:
    if isinstance(v, list):
        return bool(v) and all(_is_number(x) and x > 0 for x in v)
    return _is_number(v) and v > 0


def _segments(v: Any) -> bool:
    return isinstance(v, list) and all(
        isinstance(r, list | tuple) and len(r) == 2 and all(_non_negative_int(x) for x in r) and r[0] < r[1] for r in v
    )


def _yaw_pair(v: Any) -> bool:
    return (
        isinstance(v, list | tuple)
        and len(v) == 2
        and all(_is_number(x) and -180 <= x <= 180 for x in v)
        and v[0] <= v[1]
    )


def _object_yaw(v: Any) -> bool:
    if isinstance(v, Mapping):
        return bool(v) and all(isinstance(k, str) and _yaw_pair(p) for k, p in v.items())
    return _yaw_pair(v)


ROBOT_MODELS = ("Panda", "Sawyer", "UR5e", "IIWA", "Kinova3", "Jaco")
"""robosuite's single-arm robot models an ``arm_simulation = {robot = ...}`` twin may name
(:class:`~demogen_gym.robots.robot_model_arm.RobotModelArm` loads each with its default gripper)."""
_ROBOT_TWIN_KEYS = (
    "robot",
    "base_pose",
    "control_period",
    "kp",
    "damping_ratio",
    "latency",
    "tool_quat",
    "fit",
    "fit_latency",
    "max_residual",
)
"""The keys of an ``arm_simulation`` table with ``robot`` (:mod:`demogen_gym.robots.robot_model_arm`)."""


def _robot_twin(v: Mapping[str, Any]) -> bool:
    """Check a robot-model twin's table; a bad value is a ConfigError naming its key."""

    def fail(key: str, allowed: str) -> ConfigError:
        return _fail(f"arm_simulation.{key}", v[key], allowed)

    if "env" in v or "scales" in v:
        raise ConfigError(
            f"arm_simulation: robot and {'env' if 'env' in v else 'scales'} are exclusive "
            "(a twin is a robot model or a task env's arm)"
        )
    unknown = sorted(set(v) - set(_ROBOT_TWIN_KEYS))
    if unknown:
        raise ConfigError(f"unknown arm_simulation keys {unknown} with robot; allowed: {list(_ROBOT_TWIN_KEYS)}")
    if v["robot"] not in ROBOT_MODELS:
        raise fail("robot", f"one of {list(ROBOT_MODELS)}")
    base = v.get("base_pose", [0, 0, 0, 1, 0, 0, 0])
    if not (isinstance(base, list | tuple) and len(base) == 7 and all(_is_number(x) for x in base)) or not any(
        base[3:]
    ):
        raise fail("base_pose", "7 finite numbers [x, y, z, qw, qx, qy, qz] with a non-zero quaternion")
    tool = v.get("tool_quat", "project")
    if tool not in ("project", "first_top_down") and not (
        isinstance(tool, list | tuple) and len(tool) == 4 and all(_is_number(x) for x in tool) and any(tool)
    ):
        raise fail("tool_quat", "'project', 'first_top_down' or 4 finite numbers [qw, qx, qy, qz]")
    for key in ("control_period", "kp", "damping_ratio", "max_residual"):
        if key in v and not (_is_number(v[key]) and v[key] > 0):
            raise fail(key, "a positive number" + (" (s)" if key == "control_period" else ""))
    for key in ("latency", "fit_latency"):
        if key in v and not (_is_int(v[key]) and 0 <= v[key] <= 20):
            raise fail(key, "a number of control periods, 0-20")
    if not isinstance(v.get("fit", False), bool):
        raise fail("fit", "true or false")
    return True


def _arm_simulation(v: Any) -> bool:
    if isinstance(v, bool):
        return True
    if isinstance(v, Mapping) and "robot" in v:  # a robot model's twin, no task env
        return _robot_twin(v)
    if not isinstance(v, Mapping) or set(v) - {"env", "fit", "scales", "latency", "fit_latency", "max_residual"}:
        return False
    if "max_residual" in v and v.get("fit") is not True:
        raise ConfigError("arm_simulation.max_residual bounds a fitted env twin's residual: set fit = true with it")
    scales = v.get("scales", {})
    periods = [v.get(k, 0) for k in ("latency", "fit_latency")]
    return (
        isinstance(v.get("env", ""), str)
        and all(isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= 20 for n in periods)
        and isinstance(v.get("fit", False), bool)
        and isinstance(scales, Mapping)
        and all(isinstance(k, str) and _is_number(f) and f > 0 for k, f in scales.items())
        and (_is_number(v.get("max_residual", 1.0)) and v.get("max_residual", 1.0) > 0)
    )


_OBSTACLE_KEYS = ("points", "boxes", "cylinders", "cones", "file", "clearance", "insert_points")

SCHEMA: dict[str, tuple[Callable[[Any], bool], str]] = {
    "parse_threshold": (_threshold, "a positive number (m) or a list of them, one per object"),
    "parse_metric": (lambda v: v in ("centre", "nearest"), "'centre' or 'nearest'"),
    "manual_segments": (_segments, "a list of [start, end] frame pairs with 0 <= start < end"),
    "motion_length": (lambda v: v in ("source", "speed"), "'source' or 'speed'"),
    "obstacles": (lambda v: isinstance(v, dict), f"a table with keys {list(_OBSTACLE_KEYS)}"),
    "perturb_offset": (lambda v: _is_number(v) and v >= 0, "a non-negative number (m)"),
    "tracking_lag": (lambda v: v is None or _steps(v), f"an integer in [0, {MAX_SETTLE_STEPS}] (steps) or null"),
    "visibility": (lambda v: v in VISIBILITY_MODES, f"one of {list(VISIBILITY_MODES)}"),
    "ee_orientation": (lambda v: v in EE_ORIENTATIONS, f"one of {list(EE_ORIENTATIONS)}"),
    "arm_model": (lambda v: v is None or (isinstance(v, str) and bool(v)), "the path of an arm model (.json) or null"),
    "arm_simulation": (
        _arm_simulation,
        "true, false or a table with keys env (the twin's env id), fit (true or false), scales "
        "(a table of positive factors), latency and fit_latency (control periods, 0-20), max_residual (m); "
        f"or one with robot (a robot model's twin) and {list(_ROBOT_TWIN_KEYS[1:])}",
    ),
    "settle_steps": (_steps, f"an integer in [0, {MAX_SETTLE_STEPS}]"),
    "skill_lead": (lambda v: v == "lag" or _steps(v), f"'lag' or an integer in [0, {MAX_SETTLE_STEPS}]"),
    "object_yaw": (
        _object_yaw,
        "[lo, hi] degrees with -180 <= lo <= hi <= 180, or a table {object = [lo, hi]} of them",
    ),
    "adr": (lambda v: isinstance(v, Mapping), f"a table with keys {list(ADR_KEYS)}"),
}
"""Per key: a check and what is allowed (the message)."""


def _fail(key: str, value: Any, allowed: str) -> ConfigError:
    return ConfigError(f"{key} must be {allowed}, got {value!r}")


def _validate_obstacles(o: Mapping[str, Any]) -> None:
    unknown = sorted(set(o) - set(_OBSTACLE_KEYS))
    if unknown:
        raise ConfigError(f"unknown obstacles keys {unknown}; allowed: {list(_OBSTACLE_KEYS)}")
    points = o.get("points")
    if points is not None and not (isinstance(points, list) and all(_point(p) for p in points)):
        raise _fail("obstacles.points", points, "a list of [x, y, z] points")
    boxes = o.get("boxes", [])
    if not isinstance(boxes, list):
        raise _fail("obstacles.boxes", boxes, "a list of tables with low and high")
    for i, box in enumerate(boxes):
        name = f"obstacles.boxes[{i}]"
        if not isinstance(box, dict) or set(box) != {"low", "high"}:
            raise _fail(name, box, "a table with exactly 'low' and 'high', each [x, y, z]")
        for corner in ("low", "high"):
            if not _point(box[corner]):
                raise _fail(f"{name}.{corner}", box[corner], "[x, y, z] (3 finite numbers)")
        if not all(lo < hi for lo, hi in zip(box["low"], box["high"], strict=True)):
            raise _fail(f"{name}", box, "low < high on every axis")
    clearance = o.get("clearance", 0.03)
    if not (_is_number(clearance) and clearance >= 0):
        raise _fail("obstacles.clearance", clearance, "a non-negative number (m)")
    if not isinstance(o.get("insert_points", False), bool):
        raise _fail("obstacles.insert_points", o["insert_points"], "true or false")
    # Cylinders and cones (and a shapes file) are checked by the module that reads them.
    shapes_from_table({k: o[k] for k in ("cylinders", "cones") if k in o})
    if "file" in o:
        if not isinstance(o["file"], str):
            raise _fail("obstacles.file", o["file"], "the path of a .json or .toml shapes file")
        load_obstacles(o["file"])


def validate_config(cfg: Mapping[str, Any]) -> None:
    """Check a generation config against :data:`SCHEMA`.

    Raises:
        ConfigError: the first bad key, naming it, its value and what is allowed.
    """
    if not isinstance(cfg, Mapping):
        raise ConfigError(f"the generation config must be a table of keys, got {type(cfg).__name__}")
    unknown = sorted(set(cfg) - set(SCHEMA))
    if unknown:
        raise ConfigError(f"unknown config keys {unknown}; allowed: {sorted(SCHEMA)}")
    for key, value in cfg.items():
        check, allowed = SCHEMA[key]
        if not check(value):
            raise _fail(key, value, allowed)
    if "obstacles" in cfg:
        _validate_obstacles(cfg["obstacles"])
    if "adr" in cfg:
        adr_config_from_table(cfg["adr"])  # every [adr] key and value, named in its message
    simulated = cfg.get("arm_simulation") is True or isinstance(cfg.get("arm_simulation"), Mapping)
    if simulated and cfg.get("arm_model") is not None:
        raise ConfigError(f"arm_simulation and arm_model = {cfg['arm_model']!r} are two arm models; set one")
    if simulated and cfg.get("ee_orientation", "source") != "source":
        raise ConfigError(
            f"arm_simulation and ee_orientation = {cfg['ee_orientation']!r} both set the synthetic EE "
            "orientation; set one (the simulated arm predicts it)"
        )
    if cfg.get("arm_model") is not None and cfg.get("ee_orientation", "source") != "source":
        # Both would set the synthetic EE orientation; one would be dropped without a word.
        raise ConfigError(
            f"arm_model and ee_orientation = {cfg['ee_orientation']!r} both set the synthetic EE orientation; "
            "set one (the identified arm predicts it)"
        )
