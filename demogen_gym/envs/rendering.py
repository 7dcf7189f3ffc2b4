"""Cheap offscreen MuJoCo rendering of one camera: depth, object labels and colour.

Rendering is the cost of every step with point-cloud observations, so this renderer
(built on MuJoCo's public GL API rather than ``mujoco.Renderer``) renders depth and
per-pixel segmentation in *one* pass — the segmentation colours come from the same draw
that fills the depth buffer — and maps segmentation ids to labels with a table cached per
scene layout instead of walking the scene's geoms in Python every frame. Multisampling,
shadows, reflections, skybox and sites are off: a depth camera needs none of them.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

__all__ = ["HIDDEN_GROUP", "SceneRenderer", "geom_label_table", "cheapen_visuals", "hide_arm"]

HIDDEN_GROUP = 3
"""A geom group MuJoCo's default visual options do not draw (they draw groups 0-2)."""

_OFF = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX)


def cheapen_visuals(model: mujoco.MjModel) -> None:
    """Turn off multisampling so offscreen renders are ~10x faster on a software GL."""
    model.vis.quality.offsamples = 0


def _in_subtree(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body != root and body != 0:
        body = int(model.body_parentid[body])
    return body == root


def hide_arm(model: mujoco.MjModel, base: str, wrist: str) -> int:
    """Hide from the camera the robot's links from ``base`` up to, not including, ``wrist``.

    Segment-and-transform moves the robot's points with the EE, which is right for the
    parts rigidly attached to it (the wrist's last link, hand and fingers) and wrong for
    the arm's other links, whose pose depends on the joint configuration. Kept in view,
    those links are most of the cloud (MetaWorld's Sawyer: ~440 of ~670 points in the
    crop), and synthetic clouds show them where the real arm never is — a DP3 policy
    trained on DemoGen data then keys on an arm that looks different at test time. A real
    setup does the same by masking the arm out of the depth image (robot-model rendering
    or a mask network) or by placing the camera so that only the gripper is seen.

    Args:
        model: the compiled model; geom groups are rendering-only (physics ignores them).
        base: the robot's root body.
        wrist: the first body that moves rigidly with the EE.

    Returns:
        The number of geoms hidden.
    """
    b, w = model.body(base).id, model.body(wrist).id
    hidden = 0
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        if _in_subtree(model, body, b) and not _in_subtree(model, body, w):
            model.geom_group[g] = HIDDEN_GROUP
            hidden += 1
    return hidden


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
    """Renders one model camera: depth always, labels and colour on request.

    Args:
        model: compiled model (its offscreen buffer must be at least ``width x height``).
        camera: name of the camera to render from.
        width: image width.
        height: image height.
        geom_labels: per-geom label table (see :func:`geom_label_table`).
    """

    def __init__(
        self, model: mujoco.MjModel, camera: str, width: int, height: int, geom_labels: NDArray[np.int32] | None = None
    ) -> None:
        from mujoco import gl_context

        self._model = model
        self._width, self._height = width, height
        self._gl = gl_context.GLContext(width, height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed Z: precise far away
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = model.camera(camera).id
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0  # goal markers are not physical
        self._geom_labels = geom_labels
        self._segid_labels: dict[int, NDArray[np.int32]] = {}
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)
        extent = model.stat.extent
        near, far = np.float32(model.vis.map.znear * extent), np.float32(model.vis.map.zfar * extent)
        # MuJoCo renders reversed-Z; these undo its projection (as mujoco.Renderer does).
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        self._c, self._d = np.float32(-0.5) * c - np.float32(0.5), np.float32(-0.5) * d
        self._closed = False

    def _draw(self, data: mujoco.MjData, segment: bool) -> None:
        if self._closed:
            raise RuntimeError("renderer is closed")
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self._model, data, self._option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        for flag in _OFF:
            self._scene.flags[flag] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        mujoco.mjr_render(self._rect, self._scene, self._ctx)

    def _read_depth(self) -> NDArray[np.float32]:
        mujoco.mjr_readPixels(None, self._depth, self._rect, self._ctx)
        metric = (self._d / (self._depth.astype(np.float64) + self._c)).astype(np.float32)
        return np.flipud(metric).copy()

    def _labels_from_ids(self) -> NDArray[np.int32]:
        rgb = self._rgb.astype(np.int32)
        segid = rgb[..., 0] + (rgb[..., 1] << 8) + (rgb[..., 2] << 16)  # 0 = background
        table = self._segid_table()
        segid = np.minimum(segid, len(table) - 1)
        return np.flipud(table[segid]).copy()

    def _segid_table(self) -> NDArray[np.int32]:
        # The scene's geom list depends only on the model and the (fixed) visual options,
        # so the segid -> label table is built once per layout.
        n = self._scene.ngeom
        if n not in self._segid_labels:
            assert self._geom_labels is not None
            table = np.zeros(n + 2, np.int32)
            for i in range(n):
                g = self._scene.geoms[i]
                if g.segid >= 0 and g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid >= 0:
                    table[g.segid + 1] = self._geom_labels[g.objid]
            self._segid_labels[n] = table
        return self._segid_labels[n]

    def depth(self, data: mujoco.MjData) -> NDArray[np.float32]:
        """Metric depth ``(H, W)`` along the optical axis; row 0 is the image top."""
        self._draw(data, segment=True)  # flat id colours draw fastest and give exact depth
        return self._read_depth()

    def depth_and_labels(self, data: mujoco.MjData) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Depth and per-pixel object labels ``(H, W)`` from a single render pass."""
        if self._geom_labels is None:
            raise RuntimeError("SceneRenderer was built without a geom label table")
        self._draw(data, segment=True)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._ctx)
        metric = (self._d / (self._depth.astype(np.float64) + self._c)).astype(np.float32)
        return np.flipud(metric).copy(), self._labels_from_ids()

    def labels(self, data: mujoco.MjData) -> NDArray[np.int32]:
        """Per-pixel object label ``(H, W)``: 0 robot/other/background, k for object k."""
        return self.depth_and_labels(data)[1]

    def rgb(self, data: mujoco.MjData) -> NDArray[np.uint8]:
        """Colour image ``(H, W, 3)``."""
        self._draw(data, segment=False)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        return np.flipud(self._rgb).copy()

    def close(self) -> None:
        """Free the GL context (EGL prints tracebacks at exit otherwise)."""
        if not self._closed:
            self._ctx.free()
            self._gl.free()
            self._closed = True

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may already be gone
            pass
