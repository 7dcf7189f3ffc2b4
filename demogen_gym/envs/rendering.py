"""Cheap offscreen MuJoCo rendering of one camera: depth, object labels and colour.

Rendering is the cost of every step with point-cloud observations, so this renderer
(built on MuJoCo's public GL API rather than ``mujoco.Renderer``) renders depth and
per-pixel segmentation in *one* pass — the segmentation colours come from the same draw
that fills the depth buffer — and maps segmentation ids to labels with a table cached per
scene layout instead of walking the scene's geoms in Python every frame. Multisampling,
shadows, reflections, skybox and sites are off: a depth camera needs none of them.

GL objects are named per context, and MuJoCo's ``mjr_freeContext`` deletes its names in
whatever context is current. Freed that way, a renderer collected late (an env nobody
closed) deleted the framebuffer of the env that was rendering (every context's is number
1), whose reads then wrote nothing: its depth was whatever its buffer held, NaN or
negative in a new renderer. A :class:`SceneRenderer` therefore frees its resources in its own
context, and puts back the context that was current; and it refuses depth that no camera
can see (:class:`~demogen_gym.exceptions.RenderingError`) rather than return it.

GL survives no fork. Mesa's software rasterizer (llvmpipe) runs its draws on a thread
pool that belongs to the EGL display, created with the process's first GL context; a
forked child inherits the display but not the threads, and its first texture upload waits
for them for ever (what hung ``gym.make_vec(..., vectorization_mode="async")``, which
forks its workers, once the parent had rendered). A :class:`SceneRenderer` therefore
creates its GL context on its first draw, in the process that draws; one inherited across
a fork leaves its parent's context alone (never freed in the child) and creates its own;
and the first context of a forked child goes on an EGL display of the child's own.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import sys
import weakref
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from demogen_gym.exceptions import RenderingError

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


def _nothing() -> None:
    pass


def _egl_restorer(gl: Any) -> Callable[[], None]:
    from mujoco.egl import egl_ext as EGL

    EGL.eglBindAPI(EGL.EGL_OPENGL_API)  # the current context is asked per bound API
    current = EGL.eglGetCurrentContext()
    if not current or (gl._context and current.address == gl._context.address):
        return _nothing  # freeing leaves no context current, as it was (or gl's, now gone)
    display = EGL.eglGetCurrentDisplay()
    draw, read = EGL.eglGetCurrentSurface(EGL.EGL_DRAW), EGL.eglGetCurrentSurface(EGL.EGL_READ)

    def restore() -> None:
        # The GLContext's free ends with eglReleaseThread, which also resets the bound API.
        EGL.eglBindAPI(EGL.EGL_OPENGL_API)
        if not EGL.eglMakeCurrent(display, draw, read, current):
            raise RuntimeError("could not make the previous EGL context current again")

    return restore


def _glfw_restorer(gl: Any) -> Callable[[], None]:
    import glfw

    def address(window: Any) -> int | None:
        return ctypes.cast(window, ctypes.c_void_p).value if window else None

    current = glfw.get_current_context()
    if address(current) in (None, address(gl._context)):
        return _nothing
    return lambda: glfw.make_context_current(current)


def _current_context_restorer(gl: Any) -> Callable[[], None]:
    """A function that makes current again the GL context current now, unless it is ``gl``'s.

    Needed even though every renderer makes its own context current before drawing: the
    collector can run a finalizer between that and the draw or the read (any allocation
    can trigger it), and other GL users in the process (``mujoco.Renderer``, viewers) may
    not. EGL and GLFW only: OSMesa binds a context to a caller's buffer, which cannot be
    asked for.
    """
    module = type(gl).__module__
    if module == "mujoco.egl":
        return _egl_restorer(gl)
    if module == "mujoco.glfw":
        return _glfw_restorer(gl)
    return _nothing


_UNFREED: list[tuple[Any, mujoco.MjrContext]] = []
"""GL resources that cannot be freed here: their context is current in another thread,
EGL is already terminated, or they were created by the process this one was forked from
(their context lives on the parent's display). Kept alive on purpose: ``MjrContext``'s
destructor would free them in whatever context is current then — the corruption this
module guards against."""

_EGL_PLATFORM_SURFACELESS_MESA = 0x31DD
_egl_display_inherited = False
"""True in a process forked from one that had initialised ``mujoco.egl``'s display."""


def _after_fork_in_child() -> None:
    global _egl_display_inherited
    egl = sys.modules.get("mujoco.egl")
    _egl_display_inherited = egl is not None and egl.EGL_DISPLAY is not None


os.register_at_fork(after_in_child=_after_fork_in_child)


def _own_egl_display() -> None:
    """In a forked child, put ``mujoco.egl``'s contexts on an EGL display of the child's own.

    The inherited display's rasterizer threads do not exist in the child, and asking EGL
    for the device's display again gives back the same, initialised one. Mesa's
    surfaceless platform gives a new display (a new driver screen, whose threads are
    started in this process). Without that platform (not Mesa) the inherited display is
    kept, as MuJoCo itself would. Contexts created before the switch (inherited ones) are
    never used or freed here.
    """
    global _egl_display_inherited
    if not _egl_display_inherited:
        return
    _egl_display_inherited = False
    import mujoco.egl as mujoco_egl
    from mujoco.egl import egl_ext as EGL

    extensions = (EGL.eglQueryString(EGL.EGL_NO_DISPLAY, EGL.EGL_EXTENSIONS) or b"").split()
    if b"EGL_MESA_platform_surfaceless" not in extensions:
        return
    display = EGL.eglGetPlatformDisplayEXT(_EGL_PLATFORM_SURFACELESS_MESA, None, None)
    if not display or not EGL.eglInitialize(display, None, None):
        return
    mujoco_egl.EGL_DISPLAY = display
    # The parent's exit hooks came along: its display's eglTerminate must not run here,
    # this display's must, and after the live renderers are closed (atexit is LIFO).
    atexit.unregister(EGL.eglTerminate)
    atexit.unregister(_close_live_renderers)
    atexit.register(EGL.eglTerminate, display)
    atexit.register(_close_live_renderers)


def _release(gl: Any, ctx: mujoco.MjrContext, pid: int) -> None:
    """Free ``ctx`` in its own context ``gl``, then ``gl``; leave the current context as it was.

    The finalizer of every :class:`SceneRenderer`: it holds ``gl`` and ``ctx`` itself, so
    neither can be collected (and their own destructors run) before it has run, whatever
    order the garbage collector finalizes a cycle in. In a process forked from the one
    that created them (``pid``), they are the parent's: kept, untouched.
    """
    if os.getpid() != pid:
        _UNFREED.append((gl, ctx))
        return
    restore = _current_context_restorer(gl)
    try:
        gl.make_current()
    except Exception:  # a context current in another thread cannot be made current here
        _UNFREED.append((gl, ctx))
        return
    try:
        ctx.free()
    finally:
        gl.free()
        restore()


_LIVE: weakref.WeakSet[SceneRenderer] = weakref.WeakSet()
_exit_hook_registered = False


def _close_live_renderers() -> None:
    # Registered after the first GL context exists, hence after mujoco.egl registered its
    # eglTerminate: atexit runs this first, while the contexts can still be made current.
    # Unclosed and uncollected renderers are freed here, or by EGL's destructors after
    # eglTerminate (which print tracebacks).
    for renderer in list(_LIVE):
        try:
            renderer.close()
        except Exception:  # one renderer's failure must not leave the others unfreed
            pass


class SceneRenderer:
    """Renders one model camera: depth always, labels and colour on request.

    Depth is checked every frame: a non-finite value, or one outside the camera's
    ``[znear, zfar]`` range (what a corrupted GL context gives), raises
    :class:`~demogen_gym.exceptions.RenderingError` naming ``name`` and the camera.

    The GL context is created by the first draw, in the process that draws (so building
    an env in a parent that forks workers, or never renders, creates none), and again
    by the first draw after a fork.

    Args:
        model: compiled model (its offscreen buffer must be at least ``width x height``).
        camera: name of the camera to render from.
        width: image width.
        height: image height.
        geom_labels: per-geom label table (see :func:`geom_label_table`).
        name: what error messages call the renderer's owner (an env id).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str,
        width: int,
        height: int,
        geom_labels: NDArray[np.int32] | None = None,
        name: str | None = None,
    ) -> None:
        self._model = model
        self._camera_name = camera
        self._name = name
        self._width, self._height = width, height
        self._gl: Any = None
        self._ctx: mujoco.MjrContext | None = None
        self._pid: int | None = None  # the process that created _gl
        self._finalizer: weakref.finalize | None = None
        self._closed = False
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
        # The depth of buffer values 1 (near plane) and 0 (far plane), computed as frames
        # are: the exact bounds of a sound frame, no tolerance needed.
        self._near, self._far = self._to_metric(np.array([1.0, 0.0], np.float32))

    def _open(self) -> None:
        """Create the GL context and MuJoCo's GL resources in this process."""
        from mujoco import gl_context

        global _exit_hook_registered
        if self._finalizer is not None:  # inherited across a fork: the parent's to free
            info = self._finalizer.detach()
            if info is not None:
                _UNFREED.append((self._gl, self._ctx))
        _own_egl_display()
        gl = gl_context.GLContext(self._width, self._height)
        gl.make_current()
        ctx = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_150)
        self._gl, self._ctx, self._pid = gl, ctx, os.getpid()
        # Not __del__: the finalizer holds the GL context and the MjrContext, so both are
        # alive when it runs; atexit=False: _close_live_renderers runs it at exit instead,
        # before EGL is terminated.
        self._finalizer = weakref.finalize(self, _release, gl, ctx, self._pid)
        self._finalizer.atexit = False
        _LIVE.add(self)
        if not _exit_hook_registered:
            atexit.register(_close_live_renderers)
            _exit_hook_registered = True
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, ctx)
        ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # reversed Z: precise far away

    def _to_metric(self, raw: NDArray[np.float32]) -> NDArray[np.float32]:
        return (self._d / (raw.astype(np.float64) + self._c)).astype(np.float32)

    def _draw(self, data: mujoco.MjData, segment: bool) -> None:
        if self._closed:
            raise RuntimeError("renderer is closed")
        if self._pid != os.getpid():  # first draw, or first in a forked child
            self._open()
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self._model, data, self._option, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        for flag in _OFF:
            self._scene.flags[flag] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        mujoco.mjr_render(self._rect, self._scene, self._ctx)

    def _read_depth(self, rgb: bool) -> NDArray[np.float32]:
        """Metric depth of the frame just drawn (and its colours into ``_rgb``), checked."""
        # NaN first: a read that writes nothing is then caught, not the previous frame.
        self._depth.fill(np.nan)
        mujoco.mjr_readPixels(self._rgb if rgb else None, self._depth, self._rect, self._ctx)
        metric = self._to_metric(self._depth)
        # Two reductions, one per bound; NaN fails both comparisons, so it is caught too.
        if not (metric.min() >= self._near and metric.max() <= self._far):
            raise RenderingError(self._bad_depth_message(metric))
        return np.flipud(metric).copy()

    def _bad_depth_message(self, metric: NDArray[np.float32]) -> str:
        finite = np.isfinite(metric)
        near, far = finite & (metric < self._near), finite & (metric > self._far)
        bad = int((~finite).sum() + near.sum() + far.sum())
        lowest = f", lowest {metric[finite].min():.4g} m" if finite.any() else ""
        owner = f"{self._name}: " if self._name else ""
        return (
            f"{owner}camera {self._camera_name!r} rendered impossible depth in {bad} of {metric.size} pixels "
            f"({int((~finite).sum())} non-finite, {int(near.sum())} nearer than its near plane at "
            f"{self._near:.4g} m, {int(far.sum())} beyond its far plane at {self._far:.4g} m{lowest}); its GL "
            "buffers are likely corrupt (was another renderer freed while this one's GL context was current?)"
        )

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
        return self._read_depth(rgb=False)

    def depth_and_labels(self, data: mujoco.MjData) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Depth and per-pixel object labels ``(H, W)`` from a single render pass."""
        if self._geom_labels is None:
            raise RuntimeError("SceneRenderer was built without a geom label table")
        self._draw(data, segment=True)
        return self._read_depth(rgb=True), self._labels_from_ids()

    def labels(self, data: mujoco.MjData) -> NDArray[np.int32]:
        """Per-pixel object label ``(H, W)``: 0 robot/other/background, k for object k."""
        return self.depth_and_labels(data)[1]

    def rgb(self, data: mujoco.MjData) -> NDArray[np.uint8]:
        """Colour image ``(H, W, 3)``."""
        self._draw(data, segment=False)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._ctx)
        return np.flipud(self._rgb).copy()

    def close(self) -> None:
        """Free the GL resources in their own context; idempotent.

        Unclosed renderers are freed the same way when collected, or at exit.
        """
        # detach, not a call: weakref.finalize stops calling its callbacks once its own exit
        # hook has run, which may be before _close_live_renderers.
        self._closed = True
        info = self._finalizer.detach() if self._finalizer is not None else None
        _LIVE.discard(self)
        if info is not None:
            _, release, args, _ = info
            release(*args)


# --- colours of the pictures of clouds (the env's rgb render and demogen_gym.learning.visualize) ---
ROBOT_COLOUR = (0.55, 0.55, 0.55)
"""Grey: the robot's and the unlabelled points."""


def object_colours() -> tuple[tuple[float, float, float], ...]:
    """The tab10 colours of matplotlib, one colour per object label (label 1 takes the first)."""
    from matplotlib import pyplot as plt  # only pictures need matplotlib

    return tuple(plt.get_cmap("tab10").colors)


def label_colours(labels: NDArray[np.integer]) -> NDArray[np.float64]:
    """RGB per point: grey for robot/other (0), a tab10 colour per object label."""
    colours = object_colours()
    out = np.tile(np.asarray(ROBOT_COLOUR), (len(labels), 1))
    for k in np.unique(labels[labels > 0]):
        out[labels == k] = colours[(int(k) - 1) % len(colours)]
    return out
