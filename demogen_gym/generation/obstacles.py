"""Obstacles: simple static shapes that generation plans around, shows in the clouds and the sim builds.

The paper's obstacle augmentation places "boxes and cones" in the scene: motions are
re-planned around them and their points are fused into the synthetic clouds, so that a
policy trained on the data sees what it avoids. One shape list serves the three places
that need it:

* **generation** — :class:`Box`, :class:`Cylinder` and :class:`Cone` give the distance of
  points to the solid (the planner keeps the hand and the held object ``clearance`` away,
  :mod:`~.motion_planning`); :func:`visible_points` ray-casts the source's camera against
  the shapes (open3d's ``RaycastingScene``), one ray per pixel, so the points are those a
  depth camera of that resolution sees, at its density; :func:`fuse_obstacle_points`
  fuses them into every synthetic frame — the moved scene hides obstacle points in front
  of which it passes and the obstacle hides the scene points behind it (the per-pixel depth
  test of :mod:`~.visibility`), then farthest point sampling brings the frame back to its
  N points, as the sim's point-cloud pipeline samples the crop of its depth image;
* **simulation** — :mod:`demogen_gym.envs.obstacle_geoms` adds the same shapes to the
  simulators as static geoms (named with :data:`OBSTACLE_GEOM_PREFIX`) and counts their
  contacts: the simulator side lives in the simulation layer, this module stays numpy;
* **datasets** — :func:`obstacles_to_json` / :func:`load_obstacles` (the dataset attribute
  :data:`~demogen_gym.data.keys.ATTR_OBSTACLES`, ``gym.make(id, obstacles=...)``).

Shape format (JSON/TOML, or a list of dicts): each shape is a table with ``type`` and its
fields — ``{"type": "box", "low": [x, y, z], "high": [x, y, z]}`` (axis-aligned),
``{"type": "cylinder", "centre": [x, y, z], "radius": r, "height": h}`` (upright, ``centre``
mid-height) or ``{"type": "cone", "base": [x, y, z], "radius": r, "height": h}`` (upright,
base disc centred at ``base``, apex ``h`` above). A file (``.json`` or ``.toml``) holds such a
list, or a table with ``boxes`` / ``cylinders`` / ``cones`` lists of the same tables less
``type`` (the generation config's ``[obstacles]`` form).

Example:
    >>> shapes = load_obstacles([{"type": "box", "low": [-0.05, 0.45, 0.0], "high": [0.05, 0.5, 0.12]}])
    >>> float(shapes[0].distance([[0.0, 0.4, 0.05]])[0])
    0.05
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.exceptions import ConfigError
from demogen_gym.generation.visibility import PinholeCamera, occluded_by_other_segments
from demogen_gym.geometry.pointcloud import Bounds, farthest_point_sample

if TYPE_CHECKING:
    import open3d as o3d

    from demogen_gym.geometry.workspace import Workspace

__all__ = [
    "Box",
    "Cylinder",
    "Cone",
    "Shape",
    "OBSTACLE_GEOM_PREFIX",
    "OBSTACLE_RGBA",
    "clear_targets",
    "fuse_obstacle_points",
    "load_obstacles",
    "obstacles_to_json",
    "overlapping_obstacle",
    "shapes_from_table",
    "visible_points",
]

OBSTACLE_GEOM_PREFIX = "demogen_obstacle_"
"""Name prefix of the obstacle geoms the simulators get (:mod:`demogen_gym.envs.obstacle_geoms`)."""
OBSTACLE_RGBA = (0.35, 0.45, 0.75, 1.0)
"""Colour of obstacle geoms (and of fused obstacle points in RGB clouds)."""
CONE_SEGMENTS = 32
"""Sides of the polygonal cone (MuJoCo has no cone primitive: a convex mesh, exact for collision)."""


def _vec3(value: Any, name: str) -> tuple[float, float, float]:
    ok = isinstance(value, list | tuple) and len(value) == 3
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v) for v in value)
    if not ok:
        raise ConfigError(f"{name} must be [x, y, z] (3 finite numbers), got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def _positive(value: Any, name: str) -> float:
    if not (isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a positive number (m), got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box (world frame)."""

    low: tuple[float, float, float]
    high: tuple[float, float, float]
    kind: ClassVar[str] = "box"

    def __post_init__(self) -> None:
        if not all(lo < hi for lo, hi in zip(self.low, self.high, strict=True)):
            raise ConfigError(f"box low must be < high on every axis, got low={list(self.low)} high={list(self.high)}")

    def distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """Euclidean distance of each row of ``points`` ``(Q, 3)`` to the solid (0 inside)."""
        p = np.atleast_2d(np.asarray(points, float))
        gap = np.maximum(np.maximum(np.asarray(self.low) - p, p - np.asarray(self.high)), 0.0)
        return np.linalg.norm(gap, axis=1)

    def to_dict(self) -> dict[str, Any]:
        """The shape as its JSON table."""
        return {"type": self.kind, "low": list(self.low), "high": list(self.high)}

    def mesh(self) -> o3d.geometry.TriangleMesh:
        """The surface as an open3d triangle mesh (world frame)."""
        import open3d as o3d

        size = np.subtract(self.high, self.low)
        m = o3d.geometry.TriangleMesh.create_box(*size)
        return m.translate(np.asarray(self.low, float))


@dataclass(frozen=True)
class Cylinder:
    """An upright cylinder: ``centre`` at mid-height, axis along world z."""

    centre: tuple[float, float, float]
    radius: float
    height: float
    kind: ClassVar[str] = "cylinder"

    def distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """Euclidean distance of each row of ``points`` ``(Q, 3)`` to the solid (0 inside)."""
        p = np.atleast_2d(np.asarray(points, float)) - np.asarray(self.centre)
        radial = np.maximum(np.linalg.norm(p[:, :2], axis=1) - self.radius, 0.0)
        axial = np.maximum(np.abs(p[:, 2]) - self.height / 2, 0.0)
        return np.hypot(radial, axial)

    def to_dict(self) -> dict[str, Any]:
        """The shape as its JSON table."""
        return {"type": self.kind, "centre": list(self.centre), "radius": self.radius, "height": self.height}

    def mesh(self) -> o3d.geometry.TriangleMesh:
        """The surface as an open3d triangle mesh (world frame)."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh.create_cylinder(self.radius, self.height, resolution=64)
        return m.translate(np.asarray(self.centre, float))


@dataclass(frozen=True)
class Cone:
    """An upright cone: base disc centred at ``base``, apex ``height`` above it."""

    base: tuple[float, float, float]
    radius: float
    height: float
    kind: ClassVar[str] = "cone"

    def distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """Euclidean distance of each row of ``points`` ``(Q, 3)`` to the solid (0 inside).

        In the half-plane (r = distance from the axis, z = height above the base) the cone
        is the triangle (0, 0), (R, 0), (0, H); outside it the nearest point lies on the
        base segment or on the slant segment.
        """
        p = np.atleast_2d(np.asarray(points, float)) - np.asarray(self.base)
        r, z = np.linalg.norm(p[:, :2], axis=1), p[:, 2]
        R, H = self.radius, self.height
        inside = (z >= 0) & (z <= H) & (r <= R * (1 - z / H))
        # Base segment from (0, 0) to (R, 0).
        base = np.hypot(np.maximum(r - R, 0.0), z)
        # Slant segment from (R, 0) to (0, H): project and clamp.
        d = np.array([-R, H]) / np.hypot(R, H)
        t = np.clip((r - R) * d[0] + z * d[1], 0.0, np.hypot(R, H))
        slant = np.hypot(r - (R + t * d[0]), z - t * d[1])
        return np.where(inside, 0.0, np.minimum(base, slant))

    def to_dict(self) -> dict[str, Any]:
        """The shape as its JSON table."""
        return {"type": self.kind, "base": list(self.base), "radius": self.radius, "height": self.height}

    def vertices(self) -> NDArray[np.float64]:
        """``(CONE_SEGMENTS + 1, 3)`` world vertices of the polygonal cone (base ring, then apex)."""
        a = np.linspace(0, 2 * np.pi, CONE_SEGMENTS, endpoint=False)
        ring = np.stack([self.radius * np.cos(a), self.radius * np.sin(a), np.zeros_like(a)], axis=1)
        return np.concatenate([ring, [[0.0, 0.0, self.height]]]) + np.asarray(self.base)

    def mesh(self) -> o3d.geometry.TriangleMesh:
        """The surface as an open3d triangle mesh (world frame), the same polygon as the sim's."""
        import open3d as o3d

        m = o3d.geometry.TriangleMesh.create_cone(self.radius, self.height, resolution=CONE_SEGMENTS)
        return m.translate(np.asarray(self.base, float))


Shape = Box | Cylinder | Cone
"""One obstacle shape."""

_FIELDS = {"box": ("low", "high"), "cylinder": ("centre", "radius", "height"), "cone": ("base", "radius", "height")}
_TABLE_KEYS = {"boxes": "box", "cylinders": "cylinder", "cones": "cone"}


def _shape(table: Any, where: str) -> Shape:
    if not isinstance(table, Mapping) or table.get("type") not in _FIELDS:
        raise ConfigError(f"{where} must be a table with type one of {list(_FIELDS)}, got {table!r}")
    kind = table["type"]
    fields = _FIELDS[kind]
    if set(table) != {"type", *fields}:
        raise ConfigError(f"{where} ({kind}) must have exactly the keys {['type', *fields]}, got {sorted(table)}")
    if kind == "box":
        return Box(_vec3(table["low"], f"{where}.low"), _vec3(table["high"], f"{where}.high"))
    radius, height = _positive(table["radius"], f"{where}.radius"), _positive(table["height"], f"{where}.height")
    if kind == "cylinder":
        return Cylinder(_vec3(table["centre"], f"{where}.centre"), radius, height)
    return Cone(_vec3(table["base"], f"{where}.base"), radius, height)


def shapes_from_table(table: Mapping[str, Any], where: str = "obstacles") -> tuple[Shape, ...]:
    """The shapes of a config-style table: its ``boxes``, ``cylinders`` and ``cones`` lists (other keys ignored)."""
    shapes: list[Shape] = []
    for key, kind in _TABLE_KEYS.items():
        items = table.get(key, [])
        if not isinstance(items, list):
            raise ConfigError(f"{where}.{key} must be a list of tables, got {items!r}")
        for i, item in enumerate(items):
            if not isinstance(item, Mapping):
                raise ConfigError(f"{where}.{key}[{i}] must be a table with {list(_FIELDS[kind])}, got {item!r}")
            shapes.append(_shape({"type": kind, **item}, f"{where}.{key}[{i}]"))
    return tuple(shapes)


def load_obstacles(spec: str | Path | Sequence[Any] | Mapping[str, Any] | None) -> tuple[Shape, ...]:
    """Shapes from a ``.json``/``.toml`` file path, a list of shape tables, a config-style table or shapes.

    Raises:
        ConfigError: naming the file or entry and what is expected.
    """
    if spec is None:
        return ()
    if isinstance(spec, str | Path):
        path = Path(spec)
        if not path.is_file():
            raise ConfigError(f"obstacles file {str(path)!r} does not exist")
        try:
            if path.suffix == ".toml":
                data: Any = tomllib.loads(path.read_text())
            elif path.suffix == ".json":
                data = json.loads(path.read_text())
            else:
                raise ConfigError(f"obstacles file {str(path)!r} must end in .json or .toml")
        except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError, RecursionError) as err:
            what = str(err) if not isinstance(err, RecursionError) else "nested too deeply"
            raise ConfigError(f"obstacles file {str(path)!r} is not valid {path.suffix[1:].upper()}: {what}") from None
        # A TOML file cannot hold a bare list: its shapes sit in a table.
        if isinstance(data, Mapping) and "obstacles" in data and not set(data) & set(_TABLE_KEYS):
            data = data["obstacles"]
        if isinstance(data, str | Path):
            return ()
        try:
            return load_obstacles(data)
        except ConfigError as err:  # the entry's error, said with the file it is in
            raise ConfigError(f"obstacles file {str(path)!r}: {err}") from None
    if isinstance(spec, Mapping):
        unknown = sorted(set(spec) - set(_TABLE_KEYS) - {"points", "clearance", "insert_points", "file"})
        if unknown:
            raise ConfigError(f"unknown obstacles keys {unknown}; shapes go in {sorted(_TABLE_KEYS)}")
        return shapes_from_table(spec)
    if isinstance(spec, Sequence):
        return tuple(
            s if isinstance(s, Box | Cylinder | Cone) else _shape(s, f"obstacles[{i}]") for i, s in enumerate(spec)
        )
    raise ConfigError(f"obstacles must be a file path, a list of shape tables or a table, got {type(spec).__name__}")


def overlapping_obstacle(shapes: Sequence[Shape], position: ArrayLike, radius: float) -> int | None:
    """Index of the first shape nearer than ``radius`` to an object centred at ``position``, or None.

    An object's footprint is a disc of ``radius`` (:class:`~demogen_gym.geometry.workspace.ObjectRange`)
    around its centre: it overlaps a shape whose solid comes that near the centre.
    """
    p = np.asarray(position, float)[:3]
    for i, s in enumerate(shapes):
        if s.distance(p)[0] < radius:
            return i
    return None


def clear_targets(
    targets: ArrayLike, workspace: Workspace, shapes: Sequence[Shape], margin: float, seed: int
) -> NDArray[np.float64]:
    """``targets`` ``(M, K, 7)`` with every configuration that puts an object near an obstacle resampled.

    An object is near when a shape comes within its footprint radius plus ``margin`` of its
    centre (:func:`overlapping_obstacle`). Replacements are drawn from ``workspace`` by a
    generator seeded by ``seed`` and the target's index, so the kept targets and their
    indices stay those of the run without obstacles.

    Raises:
        ConfigError: when 1000 draws find no clear configuration (the obstacles cover the range).
    """
    out = np.array(targets, float)
    names = workspace.names
    radius = [workspace.range_of(n).radius + margin for n in names]

    def clear(config: NDArray[np.float64]) -> bool:
        return all(overlapping_obstacle(shapes, config[k], radius[k]) is None for k in range(len(names)))

    for i, config in enumerate(out):
        if clear(config):
            continue
        rng = np.random.default_rng([seed, i, 0x0B57])
        for _ in range(1000):
            poses = workspace.sample(rng)
            candidate = np.stack([poses[n] for n in names])
            if clear(candidate):
                out[i] = candidate
                break
        else:
            raise ConfigError(
                f"no configuration of {list(names)} keeps {margin} m plus the footprint clear of the obstacles "
                f"{[s.to_dict() for s in shapes]} in 1000 draws"
            )
    return out


def obstacles_to_json(shapes: Sequence[Shape]) -> str:
    """The shapes as a JSON list (what datasets store and :func:`load_obstacles` reads back)."""
    return json.dumps([s.to_dict() for s in shapes])


# --- point clouds ----------------------------------------------------------------------
def visible_points(shapes: Sequence[Shape], camera: PinholeCamera, crop: Bounds | None = None) -> NDArray[np.float32]:
    """``(P, 3)`` points of ``shapes`` a depth camera sees: one ray per pixel, nearest hit.

    The shapes hide each other and their own far sides (a ray stops at its first hit), and
    there is one point per pixel the obstacle covers: the density of the camera's own cloud.

    Args:
        shapes: the obstacles.
        camera: the camera (intrinsics, extrinsics in OpenCV axes, resolution).
        crop: keep only points inside these bounds (the point-cloud pipeline's crop).
    """
    import open3d as o3d

    if not shapes:
        return np.zeros((0, 3), np.float32)
    scene = o3d.t.geometry.RaycastingScene()
    for s in shapes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(s.mesh()))
    w, h = int(camera.width), int(camera.height)
    # Rays through the pixel centres, as a depth image backprojected at its pixels.
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    K = np.asarray(camera.intrinsics, float)
    T = np.asarray(camera.extrinsics, float)
    dirs_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    dirs = dirs_cam @ T[:3, :3].T
    rays = np.concatenate([np.broadcast_to(T[:3, 3], dirs.shape), dirs], 1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    hit = np.isfinite(t_hit)
    points = (rays[hit, :3] + t_hit[hit, None] * rays[hit, 3:]).astype(np.float32)
    if crop is not None:
        points = points[crop.contains(points)]
    return points


def fuse_obstacle_points(
    clouds: NDArray[np.floating],
    obstacle_points: NDArray[np.floating],
    camera: PinholeCamera,
    splat_radius: int = 1,
    depth_tolerance: float = 0.01,
) -> NDArray[np.float32]:
    """Every frame of ``clouds`` with the obstacle's visible points fused in, N points kept.

    Per frame: the scene's points and the obstacle's (:func:`visible_points`) are
    depth-tested against each other from the camera
    (:func:`~.visibility.occluded_by_other_segments`: the hand passing in front of the
    obstacle hides its points there, the obstacle hides the scene behind it); what stays
    visible is brought back to N points by farthest point sampling seeded at the first
    point (deterministic), as the sim samples its cropped depth cloud — so the obstacle
    ends up at the frame's own density.

    Args:
        clouds: ``(F, N, D)`` synthetic clouds, D = 3 or 6 (xyz + rgb as the clouds store it).
        obstacle_points: ``(P, 3)`` the obstacle as the camera sees it.
        camera: the source's camera.
        splat_radius: pixels each point covers in the depth test.
        depth_tolerance: how far (m) in front a point must be to hide another.

    Returns:
        ``(F, N, D)`` float32 clouds.
    """
    clouds = np.asarray(clouds, np.float32)
    f_len, n, dim = clouds.shape
    obs = np.asarray(obstacle_points, np.float32)[:, :3]
    if len(obs) == 0:
        return clouds.copy()
    if dim > 3:
        colour = np.asarray(OBSTACLE_RGBA[:3], np.float32)
        # RGB clouds store colour as the sim's backprojection does: keep its scale.
        colour = colour * 255.0 if clouds[..., 3:6].max(initial=0.0) > 1.0 else colour
        obs = np.concatenate([obs, np.broadcast_to(colour, (len(obs), 3))], 1)
    out = np.empty_like(clouds)
    segment = np.concatenate([np.zeros(n, np.int64), np.ones(len(obs), np.int64)])
    chunk = 32  # frames per depth test: bounds the per-pixel buffers to ~4 MB per segment
    for lo in range(0, f_len, chunk):
        hi = min(lo + chunk, f_len)
        both = np.concatenate([clouds[lo:hi], np.broadcast_to(obs, (hi - lo, *obs.shape))], 1)
        hidden = occluded_by_other_segments(
            both, np.broadcast_to(segment, (hi - lo, len(segment))), camera, splat_radius, depth_tolerance
        )
        for f in range(hi - lo):
            kept = both[f][~hidden[f]]
            out[lo + f] = kept[farthest_point_sample(kept, n)]
    return out
