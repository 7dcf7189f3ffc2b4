"""Obstacles in the simulators: the generation's shapes as static geoms, and their contacts.

The shapes are :mod:`demogen_gym.generation.obstacles`'s (numpy, in the core); here they become
MuJoCo geoms, and :class:`ContactCounter` counts their contacts with anything that moves.

:func:`add_to_spec` edits a MuJoCo ``MjSpec`` (MetaWorld, the MuJoCo scenes), :func:`add_to_mjcf`
robosuite's MJCF tree; both name the geoms ``OBSTACLE_GEOM_PREFIX + i`` so that
:class:`ContactCounter` finds them in the compiled model.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from demogen_gym.generation.obstacles import OBSTACLE_GEOM_PREFIX, OBSTACLE_RGBA, Box, Cylinder, Shape

if TYPE_CHECKING:
    import mujoco

__all__ = ["ContactCounter", "add_to_mjcf", "add_to_spec"]


def add_to_spec(spec: mujoco.MjSpec, shapes: Sequence[Shape], group: int = 0) -> list[str]:
    """Add ``shapes`` to a MuJoCo spec as static world geoms; returns their geom names."""
    import mujoco

    names = []
    for i, s in enumerate(shapes):
        name = f"{OBSTACLE_GEOM_PREFIX}{i}"
        geom = spec.worldbody.add_geom(name=name, rgba=list(OBSTACLE_RGBA), group=group, contype=1, conaffinity=1)
        if isinstance(s, Box):
            geom.type = mujoco.mjtGeom.mjGEOM_BOX
            geom.pos = list((np.asarray(s.low) + s.high) / 2)
            geom.size = list((np.asarray(s.high) - s.low) / 2)
        elif isinstance(s, Cylinder):
            geom.type = mujoco.mjtGeom.mjGEOM_CYLINDER
            geom.pos = list(s.centre)
            geom.size = [s.radius, s.height / 2, 0.0]
        else:
            mesh = spec.add_mesh(name=f"{name}_mesh")
            mesh.uservert = (s.vertices() - np.asarray(s.base)).reshape(-1).tolist()
            geom.type = mujoco.mjtGeom.mjGEOM_MESH
            geom.meshname = mesh.name
            geom.pos = list(s.base)
        names.append(name)
    return names


def add_to_mjcf(worldbody: Any, asset: Any, shapes: Sequence[Shape], group: int = 1) -> list[str]:
    """Add ``shapes`` to an MJCF tree (``xml.etree`` elements, as robosuite builds its model); returns geom names."""
    import xml.etree.ElementTree as ET

    def fmt(v: ArrayLike) -> str:
        return " ".join(f"{x:.6f}" for x in np.asarray(v, float).reshape(-1))

    names = []
    for i, s in enumerate(shapes):
        name = f"{OBSTACLE_GEOM_PREFIX}{i}"
        attrs = {"name": name, "rgba": fmt(OBSTACLE_RGBA), "group": str(group), "contype": "1", "conaffinity": "1"}
        if isinstance(s, Box):
            attrs.update(
                type="box", pos=fmt((np.asarray(s.low) + s.high) / 2), size=fmt((np.asarray(s.high) - s.low) / 2)
            )
        elif isinstance(s, Cylinder):
            attrs.update(type="cylinder", pos=fmt(s.centre), size=fmt([s.radius, s.height / 2]))
        else:
            asset.append(ET.Element("mesh", name=f"{name}_mesh", vertex=fmt(s.vertices() - np.asarray(s.base))))
            attrs.update(type="mesh", mesh=f"{name}_mesh", pos=fmt(s.base))
        worldbody.append(ET.Element("geom", **attrs))
        names.append(name)
    return names


class ContactCounter:
    """Counts contacts between obstacle geoms and anything that moves (robot, objects).

    Obstacles are world-fixed, so MuJoCo never reports their contacts with the table or
    other static geoms: every contact it reports is with a moving body — the arm, the
    gripper, or an object (held, or pushed into the obstacle).

    Args:
        model: the compiled model holding the geoms of :func:`add_to_spec` / :func:`add_to_mjcf`.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        import mujoco

        names = (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom))
        self.geom_ids = np.array([g for g, n in enumerate(names) if n.startswith(OBSTACLE_GEOM_PREFIX)], np.int64)
        self._pairs: set[tuple[int, int]] = set()

    def start_step(self) -> None:
        """Forget the pairs seen so far (call before the step's first physics substep)."""
        self._pairs = set()

    def observe(self, data: mujoco.MjData) -> None:
        """Record the obstacle contacts of the current physics state (call after each substep)."""
        if data.ncon == 0 or len(self.geom_ids) == 0:
            return
        geoms = data.contact.geom[: data.ncon]
        hit = np.isin(geoms, self.geom_ids).any(axis=1) & (data.contact.dist[: data.ncon] <= 0.0)
        self._pairs.update((int(a), int(b)) for a, b in geoms[hit])

    @property
    def count(self) -> int:
        """Distinct (obstacle geom, other geom) pairs in contact at some substep of this step."""
        return len(self._pairs)
