"""Builds a registered DemoGen env: the task env plus the point-cloud wrapper stack.

``gym.make("DemoGen/PickCube-v0", **kwargs)`` (and every other sim id) calls :func:`make_env`; every
keyword below can be passed through ``gym.make`` and is recorded in ``env.spec.kwargs``
(so collected datasets can rebuild exactly the env they came from).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym

from demogen_gym.envs.registry import ENVS, require_backend
from demogen_gym.envs.task import range_name
from demogen_gym.envs.tasks import task_class
from demogen_gym.geometry.camera import CameraSpec
from demogen_gym.wrappers.point_cloud import (
    BackprojectDepth,
    CropPointCloud,
    FilterPointCloudOutliers,
    SamplePointCloud,
)

__all__ = ["camera_spec", "make_env", "make_task_env", "point_cloud_stack"]


def camera_spec(camera: CameraSpec | Mapping[str, Any] | None) -> CameraSpec:
    """A :class:`CameraSpec` from a spec, a mapping of its fields (as ``gym.make`` passes), or None."""
    if camera is None or isinstance(camera, CameraSpec):
        return camera or CameraSpec()
    if not isinstance(camera, Mapping):
        raise TypeError(f"camera must be a CameraSpec or a mapping of its fields, got {type(camera).__name__}")
    fields = {k: tuple(v) if isinstance(v, Sequence) and not isinstance(v, str) else v for k, v in camera.items()}
    try:
        return CameraSpec(**fields)
    except TypeError as err:
        raise TypeError(f"bad camera options {dict(camera)}: {err}") from None


def make_task_env(
    env_id: str,
    ranges: str | None = None,
    camera: CameraSpec | Mapping[str, Any] | None = None,
    rgb: bool = False,
    labels: bool = False,
    terminate_on_success: bool = True,
    render_mode: str | None = None,
    show_arm: bool = False,
    obstacles: str | Sequence[Mapping[str, Any]] | None = None,
    workspace: str | None = None,
) -> gym.Env:
    """The unwrapped task env of ``env_id`` (raw depth observations), of whichever backend.

    The keywords are :func:`make_env`'s.

    Raises:
        DependencyNotInstalled: ``env_id``'s backend is not installed.
    """
    # Before any simulator import: a missing backend is one DependencyNotInstalled line.
    require_backend(env_id)
    backend = ENVS[env_id].backend if env_id in ENVS else None
    if backend in ("gymnasium_robotics", "robosuite_bimanual"):
        # The dexterous and two-arm tasks: one task each, no obstacle geoms (yet).
        if obstacles is not None:
            raise ValueError(f"{env_id} takes no obstacles= (only the MetaWorld and single-arm robosuite tasks do)")
        common = {
            "camera": None if camera is None else camera_spec(camera),  # None: the task's own camera
            "rgb": rgb,
            "labels": labels,
            "terminate_on_success": terminate_on_success,
            "render_mode": render_mode,
            "show_arm": show_arm,
        }
        if backend == "gymnasium_robotics":
            from demogen_gym.envs.adroit_env import AdroitRelocateEnv

            return AdroitRelocateEnv(ranges=range_name(ranges, workspace), **common)
        from demogen_gym.envs.bimanual_env import BimanualBasketEnv

        return BimanualBasketEnv(ranges=range_name(ranges, workspace), **common)
    if backend == "robosuite":
        from demogen_gym.envs.robosuite_env import ROBOSUITE_TASKS, RobosuiteTaskEnv

        return RobosuiteTaskEnv(
            ROBOSUITE_TASKS[env_id](),
            ranges=range_name(ranges, workspace),
            camera=None if camera is None else camera_spec(camera),  # None: the task's own camera
            rgb=rgb,
            labels=labels,
            terminate_on_success=terminate_on_success,
            render_mode=render_mode,
            show_arm=show_arm,
            obstacles=obstacles,
        )
    from demogen_gym.envs.metaworld_env import MetaWorldTaskEnv

    return MetaWorldTaskEnv(
        task_class(env_id)(),
        ranges=range_name(ranges, workspace),
        camera=camera_spec(camera),
        rgb=rgb,
        labels=labels,
        terminate_on_success=terminate_on_success,
        render_mode=render_mode,
        show_arm=show_arm,
        obstacles=obstacles,
    )


def point_cloud_stack(
    env: gym.Env,
    num_points: int = 512,
    crop: tuple[Sequence[float], Sequence[float]] | None = None,
    dbscan: bool = False,
) -> gym.Env:
    """Wrap an env with the depth → crop → (DBSCAN) → FPS observation stack."""
    env = BackprojectDepth(env)
    if crop is None:
        bounds = env.unwrapped.task.crop
        crop = (bounds.low, bounds.high)
    env = CropPointCloud(env, tuple(crop[0]), tuple(crop[1]))
    if dbscan:
        env = FilterPointCloudOutliers(env)
    return SamplePointCloud(env, num_points)


def make_env(
    task: str,
    ranges: str | None = None,
    num_points: int = 512,
    rgb: bool = False,
    point_labels: bool = False,
    dbscan: bool = False,
    crop: tuple[Sequence[float], Sequence[float]] | None = None,
    camera: CameraSpec | Mapping[str, Any] | None = None,
    terminate_on_success: bool = True,
    render_mode: str | None = None,
    show_arm: bool = False,
    obstacles: str | Sequence[Mapping[str, Any]] | None = None,
    workspace: str | None = None,
) -> gym.Env:
    """Entry point of the ``DemoGen/<Task>-v0`` sim ids, whatever their backend.

    Args:
        task: the env id of the task (set by the registration).
        ranges: ``"evaluation"`` (default) or ``"generation"``: which of the task's two object
            ranges resets sample from (``env.unwrapped.workspace``).
        num_points: points per observation after FPS.
        rgb: add colour to the points (``point_cloud`` becomes ``(N, 6)``).
        point_labels: add ``point_labels`` ``(N,)`` from MuJoCo's segmentation.
        dbscan: remove outliers with DBSCAN before sampling.
        crop: ``(low, high)`` point-cloud crop box; the task's own by default.
        camera: a :class:`~demogen_gym.geometry.camera.CameraSpec` or a dict of its fields (default:
            the MetaWorld camera; a robosuite task's own).
        terminate_on_success: end episodes at the first success.
        render_mode: ``"rgb_array"`` to render camera images.
        show_arm: let the camera see the arm's links behind the wrist (hidden by default:
            see :func:`~demogen_gym.envs.rendering.hide_arm`).
        obstacles: static obstacles in the scene, a ``.json``/``.toml`` path or a list of
            shape tables (:mod:`demogen_gym.generation.obstacles`); every step's
            ``info[keys.INFO_OBSTACLE_CONTACTS]`` counts their contacts.
        workspace: the former name of ``ranges``, still accepted (``gym.make(id,
            workspace="generation")``, and datasets recorded with it).

    Returns:
        The wrapped env; ``env.unwrapped`` is the task env.
    """
    ranges = range_name(ranges, workspace)
    env = make_task_env(task, ranges, camera, rgb, point_labels, terminate_on_success, render_mode, show_arm, obstacles)
    return point_cloud_stack(env, num_points, crop, dbscan)
