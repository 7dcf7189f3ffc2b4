"""Rendering that cannot corrupt another env (issue #10).

An env that is never closed (normal in a notebook after a caught exception) frees its
GL resources whenever the garbage collector gets to it, typically while another env's
GL context is current. These tests build that situation on purpose, with the collector
disabled so that every collection happens where the test puts it, and check that the
live env still renders the same finite, positive depth; and that impossible depth, if it
happens anyway, raises a :class:`~demogen_gym.exceptions.RenderingError` naming the env
and the camera instead of flowing into observations.
"""

import gc
import os
import subprocess
import sys
from collections.abc import Iterator

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.envs import rendering
from demogen_gym.envs.mujoco_task_env import CAMERA_NAME
from demogen_gym.envs.rendering import SceneRenderer
from demogen_gym.exceptions import DemoGenError, RenderingError
from tests.conftest import check_env_without_warnings

METAWORLD_IDS = (
    "DemoGen/PickCube-v0",
    "DemoGen/DrawerClose-v0",
    "DemoGen/StackCube-v0",
    "DemoGen/HandlePress-v0",
    "DemoGen/BoxLid-v0",
)
ROBOSUITE_IDS = ("DemoGen/RobosuiteLift-v0", "DemoGen/RobosuiteStack-v0")
STEPS = 3


class _NotebookCellError(Exception):
    """What the user's code raises after building an env; caught, the env left unclosed."""


@pytest.fixture
def collector_off() -> Iterator[None]:
    """Disable automatic garbage collection: the test says where collections happen."""
    gc.collect()  # leftovers of earlier tests are not this test's business
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def _hold(env: gym.Env) -> NDArray[np.float32]:
    """The action that keeps the EE where it is, gripper open (deterministic, unlike sampling)."""
    base = env.unwrapped
    return np.concatenate([base.ee_pose(), [-1.0]]).astype(np.float32)


def _assert_raw_sane(env: gym.Env, raw: dict[str, NDArray], where: str) -> None:
    depth = raw[keys.DEPTH]
    assert np.isfinite(depth).all(), f"{where}: non-finite depth"
    assert depth.min() > 0, f"{where}: depth down to {depth.min()} m"
    assert (depth < 5.0).mean() > 0.5, f"{where}: the camera sees almost nothing"
    assert raw in env.unwrapped.observation_space, f"{where}: observation outside its space"


def _rollout(env: gym.Env, where: str, steps: int = STEPS) -> NDArray[np.float32]:
    """Reset and step the wrapped env and its task env; check every observation.

    Returns:
        The task env's depth right after ``reset(seed=0)``.
    """
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space, f"{where}: point-cloud observation outside its space"
    for _ in range(steps):
        obs, *_ = env.step(_hold(env))
        assert obs in env.observation_space, f"{where}: point-cloud observation outside its space"
    base = env.unwrapped
    raw, _ = base.reset(seed=0)
    _assert_raw_sane(env, raw, f"{where}, reset")
    first = raw[keys.DEPTH].copy()
    for i in range(steps):
        raw, *_ = base.step(_hold(env))
        _assert_raw_sane(env, raw, f"{where}, step {i}")
    return first


def _unclosed_envs_then_a_fresh_one(env_ids: tuple[str, ...], check: bool) -> None:
    """The reported scenario: each task's env is checked, reset, then abandoned after an error.

    Rebinding ``env`` frees the previous task's env (by reference counting, or at the
    explicit collection if it sits in a cycle) after the next env was built: while the new
    env's GL context is current, where the reported corruption came from.
    """
    reference = None  # what a clean process renders for env_ids[0]
    env = None
    for i, env_id in enumerate(env_ids):
        env = gym.make(env_id, point_labels=True)
        try:
            if check:
                check_env_without_warnings(env.unwrapped)
            env.reset(seed=0)
            raise _NotebookCellError("the user's next line fails")
        except _NotebookCellError:
            pass  # env is never closed
        if i == 0:  # nothing abandoned yet
            reference = _rollout(env, f"{env_id} (first)")
        gc.collect()
        depth = _rollout(env, f"{env_id} after the previous envs were collected")
        if i == 0:
            np.testing.assert_allclose(depth, reference, atol=1e-4, err_msg=env_id)
    env = None
    gc.collect()  # the last task's env, unclosed, goes too
    fresh = gym.make(env_ids[0], point_labels=True)
    try:
        depth = _rollout(fresh, f"fresh {env_ids[0]}", steps=2 * STEPS)
        np.testing.assert_allclose(depth, reference, atol=1e-4, err_msg="fresh env")
    finally:
        fresh.close()


def test_unclosed_metaworld_envs_do_not_corrupt_live_ones(collector_off):
    _unclosed_envs_then_a_fresh_one(METAWORLD_IDS, check=True)


def test_unclosed_robosuite_envs_do_not_corrupt_live_ones(collector_off):
    pytest.importorskip("robosuite")
    pytest.importorskip("mink")
    # check_env builds and closes one more env per task (~2 s each on robosuite): the
    # corruption does not need it, the MetaWorld test covers it.
    _unclosed_envs_then_a_fresh_one(ROBOSUITE_IDS, check=False)
    # The depth camera is ours: robosuite itself holds no GL context that could leak.
    env = gym.make(ROBOSUITE_IDS[0])
    try:
        rs = env.unwrapped._rs
        assert rs.sim._render_context_offscreen is None and rs.viewer is None
    finally:
        env.close()


# --- renderer-level: order of frees ---------------------------------------------------

_SCENE = """
<mujoco>
  <visual><global offwidth="64" offheight="48"/></visual>
  <worldbody>
    <camera name="top" pos="0 0 2"/>
    <geom type="plane" size="2 2 .1"/>
    <geom type="box" size=".2 .2 .2" pos="0 0 .2"/>
  </worldbody>
</mujoco>
"""


@pytest.fixture
def scene() -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(_SCENE)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _make(model: mujoco.MjModel) -> SceneRenderer:
    return SceneRenderer(model, "top", 64, 48, np.zeros(model.ngeom, np.int32), name="tiny")


def _depth_at_box_height(
    renderer: SceneRenderer, model: mujoco.MjModel, data: mujoco.MjData, z: float
) -> NDArray[np.float32]:
    model.geom_pos[1, 2] = z
    mujoco.mj_forward(model, data)
    return renderer.depth(data)


@pytest.mark.parametrize("how", ["close", "refcount", "cycle"])
def test_freeing_a_renderer_leaves_another_intact(scene, how, collector_off):
    model, data = scene
    live = _make(model)
    # Two scenes, so that a render that silently fails (and would give the last frame back)
    # cannot pass for a sound one.
    expected = {z: _depth_at_box_height(live, model, data, z) for z in (0.2, 0.5)}
    np.testing.assert_allclose(expected[0.2][24, 32], 1.6, atol=1e-4)  # the box top, 2 m - 0.4 m
    doomed = _make(model)
    doomed.depth(data)
    live.depth(data)  # the live renderer's context is the current one
    if how == "close":
        doomed.close()
    elif how == "cycle":
        doomed.cycle = doomed  # only the collector can free it
    if how != "close":
        del doomed
        gc.collect()
    for z in (0.5, 0.2, 0.5):
        np.testing.assert_array_equal(_depth_at_box_height(live, model, data, z), expected[z])
    live.close()


def test_a_renderer_collected_mid_frame_leaves_that_frame_intact(scene, monkeypatch):
    """The collector may run a finalizer between a renderer's make_current and its draw."""
    model, data = scene
    live, doomed = _make(model), _make(model)
    expected = _depth_at_box_height(live, model, data, 0.5)
    _depth_at_box_height(live, model, data, 0.2)
    real = live._gl.make_current

    def make_current_then_collect() -> None:
        real()
        doomed.close()  # what the collector would do at the next allocation

    monkeypatch.setattr(live._gl, "make_current", make_current_then_collect)
    np.testing.assert_array_equal(_depth_at_box_height(live, model, data, 0.5), expected)
    monkeypatch.undo()
    live.close()


@pytest.mark.skipif(os.environ.get("MUJOCO_GL", "egl") != "egl", reason="checks EGL's current context")
def test_freeing_a_renderer_keeps_the_current_context_current(scene):
    from mujoco.egl import egl_ext as EGL

    model, data = scene
    live, doomed = _make(model), _make(model)
    live.depth(data)
    before = EGL.eglGetCurrentContext()
    doomed.close()
    after = EGL.eglGetCurrentContext()
    assert after and after.address == before.address
    live.close()


def test_envs_left_open_are_freed_at_exit_before_egl_goes():
    """Left open at exit, renderers used to be freed after ``eglTerminate`` (a traceback)."""
    code = (
        "import gymnasium as gym, demogen_gym\n"
        "kept = gym.make('DemoGen/PickCube-v0'); kept.reset(seed=0)\n"
        "lost = gym.make('DemoGen/PickCube-v0'); lost.reset(seed=0); lost.unwrapped.me = lost; del lost\n"
        "print('rendered')\n"
    )
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "rendered" in out.stdout, out.stderr
    assert "Exception ignored" not in out.stderr and "EGLError" not in out.stderr, out.stderr


def test_close_is_idempotent_and_a_closed_renderer_says_so(scene):
    model, data = scene
    r = _make(model)
    r.close()
    r.close()
    with pytest.raises(RuntimeError, match="closed"):
        r.depth(data)


# --- impossible depth is an error, not an observation ----------------------------------


def _corrupt_depth_reads(monkeypatch: pytest.MonkeyPatch, raw_value: float) -> None:
    """Make every depth read return ``raw_value`` in the depth buffer, as a broken GL context does."""
    real = mujoco.mjr_readPixels

    def read(rgb: NDArray | None, depth: NDArray | None, rect: mujoco.MjrRect, ctx: mujoco.MjrContext) -> None:
        real(rgb, depth, rect, ctx)
        if depth is not None:
            depth[...] = raw_value

    monkeypatch.setattr(rendering.mujoco, "mjr_readPixels", read)


# Raw values of the depth buffer: NaN, below 0 (a negative metric depth, as reported:
# -11 m) and above 1 (closer than the near plane).
BAD_RAW = {"nan": np.nan, "negative": -0.5, "inside-near-plane": 1.5}


@pytest.mark.parametrize("bad", sorted(BAD_RAW))
@pytest.mark.parametrize("labels", [False, True])
def test_impossible_depth_raises_naming_env_and_camera(make_env, monkeypatch, bad, labels):
    env = make_env("DemoGen/PickCube-v0", point_labels=labels)
    env.reset(seed=0)
    _corrupt_depth_reads(monkeypatch, BAD_RAW[bad])
    with pytest.raises(RenderingError, match=rf"DemoGen/PickCube-v0.*camera '{CAMERA_NAME}'") as err:
        env.reset(seed=0)
    assert "\n" not in str(err.value)
    assert isinstance(err.value, DemoGenError)
    with pytest.raises(RenderingError):
        env.step(_hold(env))


def test_impossible_depth_raises_on_robosuite_too(monkeypatch):
    pytest.importorskip("robosuite")
    pytest.importorskip("mink")
    env = gym.make("DemoGen/RobosuiteLift-v0")
    try:
        env.reset(seed=0)
        _corrupt_depth_reads(monkeypatch, np.nan)
        with pytest.raises(RenderingError, match=rf"DemoGen/RobosuiteLift-v0.*camera '{CAMERA_NAME}'"):
            env.reset(seed=0)
    finally:
        monkeypatch.undo()
        env.close()


def test_a_context_corrupted_anyway_raises_instead_of_giving_the_last_frame(scene):
    """The real failure, not a patched one: GL names are per context, so an ``MjrContext``
    freed while another renderer's context is current deletes that renderer's framebuffer
    (both are framebuffer 1); its reads then write nothing."""
    from mujoco import gl_context

    model, data = scene
    live = _make(model)
    live.depth(data)
    foreign_gl = gl_context.GLContext(64, 48)
    foreign_gl.make_current()
    foreign = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
    assert foreign.offFBO == live._ctx.offFBO
    live.depth(data)
    foreign.free()  # in live's context: what the unfixed renderer did when collected
    foreign_gl.free()
    with pytest.raises(RenderingError, match=r"tiny: camera 'top' .* in 3072 of 3072 pixels \(3072 non-finite"):
        live.depth(data)
    with pytest.raises(RenderingError):
        live.depth_and_labels(data)
    live.close()


def test_depth_render_mode_is_checked_too(make_env, monkeypatch):
    env = make_env("DemoGen/PickCube-v0", render_mode="depth_array")
    env.reset(seed=0)
    assert np.isfinite(env.render()).all()
    _corrupt_depth_reads(monkeypatch, np.nan)
    with pytest.raises(RenderingError, match="DemoGen/PickCube-v0"):
        env.render()
