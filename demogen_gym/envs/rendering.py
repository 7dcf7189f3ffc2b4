"""Cheap offscreen MuJoCo rendering of one camera: depth, colour and object labels.

Rendering is the cost of every step with point-cloud observations, so this module turns
off what a depth camera does not need (multisampling, shadows, reflections, skybox) and
renders colour or segmentation only when asked.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

__all__ = ["SceneRenderer", "geom_label_table", "cheapen_visuals"]


def cheapen_visuals(model: mujoco.MjModel) -> None:
    """Turn off multisampling so offscreen renders are ~10x faster on a software GL."""
    model.vis.quality.offsamples = 0


def geom_label_table(model: mujoco.MjModel, label_roots: list[tuple[str, ...]]) -> NDArray[np.int32]:
    """Per-geom label: ``k`` if the geom's body lies under one of ``label_roots[k - 1]``, else 0.

    Args:
        model: the compiled model.
        label_roots: for each object, the names of the bodies whose subtrees it covers.
    """
    root_label = {}
    for k, roots in enumerate(label_roots, start=1):
        for name in roots:
            root_label[model.body(name).id] = k
    table = np.zeros(model.ngeom, dtype=np.int32)
    for g in range(model.ngeom):
        b = int(model.geom_bodyid[g])
        while b != 0:
            if b in root_label:
                table[g] = root_label[b]
                break
            b = int(model.body_parentid[b])
    return table


class SceneRenderer:
    """Renders depth (always), colour and labels (on request) from one model camera.

    Args:
        model: compiled model (its offscreen buffer must be at least ``width x height``).
        camera: name of the camera to render from.
        width: image width.
        height: image height.
        geom_labels: per-geom label table for :meth:`labels` (see :func:`geom_label_table`).
    """

    def __init__(
        self, model: mujoco.MjModel, camera: str, width: int, height: int, geom_labels: NDArray[np.int32] | None = None
    ) -> None:
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        self._camera = camera
        flags = self._renderer.scene.flags
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
            flags[flag] = False
        self._geom_labels = geom_labels
        # Sites (goal markers) are not physical: keep them out of depth and labels.
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0
        self._closed = False

    def _update(self, data: mujoco.MjData) -> None:
        self._renderer.update_scene(data, camera=self._camera, scene_option=self._option)
        # update_scene resets the scene flags from the default option; keep them off.
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

    def depth(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """Metric depth ``(H, W)`` along the optical axis; row 0 is the image top."""
        self._update(data)
        self._renderer.enable_depth_rendering()
        out = self._renderer.render().astype(np.float32)
        self._renderer.disable_depth_rendering()
        return out

    def rgb(self, data: mujoco.MjData) -> NDArray[np.uint8]:
        """Colour image ``(H, W, 3)``."""
        self._update(data)
        return self._renderer.render().copy()

    def labels(self, data: mujoco.MjData) -> NDArray[np.int32]:
        """Per-pixel object label ``(H, W)`` from MuJoCo's segmentation render."""
        if self._geom_labels is None:
            raise RuntimeError("SceneRenderer was built without a geom label table")
        self._update(data)
        self._renderer.enable_segmentation_rendering()
        seg = self._renderer.render()
        self._renderer.disable_segmentation_rendering()
        ids, types = seg[..., 0], seg[..., 1]
        is_geom = (types == mujoco.mjtObj.mjOBJ_GEOM) & (ids >= 0)
        out = np.zeros(ids.shape, dtype=np.int32)
        out[is_geom] = self._geom_labels[ids[is_geom]]
        return out

    def close(self) -> None:
        """Free the GL context (EGL prints tracebacks at exit otherwise)."""
        if not self._closed:
            self._renderer.close()
            self._closed = True
