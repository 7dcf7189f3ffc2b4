"""Recording sim episodes for :class:`~demogen_gym.envs.replay_driver.ReplayDriver`.

Running a task with its scripted expert is collection, so it lives here, beside
:mod:`demogen_gym.experts.collect`, and not under ``envs/``: the env layer reads recordings
(:func:`~demogen_gym.envs.replay_driver.load_recording`) and imports nothing from
``policies``. The file layout is documented in :mod:`demogen_gym.envs.replay_driver`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.data import keys
from demogen_gym.envs.factory import make_task_env
from demogen_gym.envs.replay_driver import RECORDING_FORMAT_VERSION
from demogen_gym.envs.tasks import task_class
from demogen_gym.experts import make_expert
from demogen_gym.geometry.camera import CameraSpec
from demogen_gym.geometry.pose import ACTION_DIM

__all__ = ["record_sim_episode"]


def _write_atomically(path: Path, arrays: dict[str, ArrayLike]) -> None:
    """Save ``arrays`` to ``path`` so that a crash leaves the old file or the new one, never half."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        # A file object, not a name: np.savez_compressed would append ".npz" to the tmp name.
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def record_sim_episode(
    env_id: str,
    seed: int,
    out_path: str | os.PathLike[str],
    policy: Callable[[dict[str, NDArray]], ArrayLike] | None = None,
    camera: CameraSpec | None = None,
    max_steps: int | None = None,
) -> Path:
    """Run one sim episode and save it as a recording that a ``ReplayDriver`` plays back.

    The episode ends at the first success (the task env terminates there) or after
    ``max_steps`` (the task's ``max_episode_steps`` by default). A PickCube episode at the
    default 128x128 camera is ~50 steps and ~1.5 MB.

    Args:
        env_id: a sim task id, e.g. ``"DemoGen/PickCube-v0"``.
        seed: reset seed.
        out_path: the ``.npz`` to write (replaced atomically).
        policy: ``obs -> action`` on the raw task-env observation (with an optional
            ``reset()``); the task's scripted expert by default.
        camera: the sim camera (the default :class:`~demogen_gym.geometry.camera.CameraSpec` if None).
        max_steps: step limit.

    Returns:
        ``out_path`` as a :class:`~pathlib.Path`.
    """
    out = Path(out_path)
    task = task_class(env_id)
    max_steps = task.max_episode_steps if max_steps is None else max_steps
    env = make_task_env(env_id, camera=camera, rgb=True, labels=True)
    try:
        policy = policy if policy is not None else make_expert(env, env_id)
        obs, info = env.reset(seed=seed)
        if hasattr(policy, "reset"):
            policy.reset()
        names = env.object_names
        first_segmentation = obs[keys.SEGMENTATION]
        frames: dict[str, list[Any]] = {
            k: []
            for k in (
                "rgb",
                "depth",
                "timestamps",
                "ee_pose",
                "gripper_opening",
                "agent_pos",
                "is_success",
                "object_poses",
            )
        }
        actions = []

        def keep(obs: dict[str, NDArray], info: dict[str, Any]) -> None:
            frames["rgb"].append(obs[keys.RGB])
            frames["depth"].append(obs[keys.DEPTH])
            frames["timestamps"].append(float(env.data.time))
            frames["ee_pose"].append(env.ee_pose())
            frames["gripper_opening"].append(env.gripper_opening())
            frames["agent_pos"].append(obs[keys.AGENT_POS])
            frames["is_success"].append(bool(info[keys.IS_SUCCESS]))
            frames["object_poses"].append(np.stack([info[keys.OBJECT_POSES][n] for n in names]))

        keep(obs, info)
        for _ in range(max_steps):
            action = np.asarray(policy(obs), dtype=np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            actions.append(action)
            keep(obs, info)
            if terminated or truncated:
                break
        arrays: dict[str, ArrayLike] = {k: np.asarray(v) for k, v in frames.items()}
        arrays.update(
            actions=np.asarray(actions, dtype=np.float32).reshape(-1, ACTION_DIM),
            intrinsics=env.camera_intrinsics,
            extrinsics=env.camera_extrinsics,
            first_segmentation=first_segmentation,
            workspace_low=np.asarray(task.reach_low, dtype=np.float64),
            workspace_high=np.asarray(task.reach_high, dtype=np.float64),
            crop_low=np.asarray(task.crop.low, dtype=np.float64),
            crop_high=np.asarray(task.crop.high, dtype=np.float64),
            object_names=np.asarray(names, dtype=str),
            env_id=np.asarray(env_id),
            seed=np.asarray(seed),
            format_version=np.asarray(RECORDING_FORMAT_VERSION),
        )
    finally:
        env.close()
    _write_atomically(out, arrays)
    return out
