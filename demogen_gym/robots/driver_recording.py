"""Recording a source demo through the driver protocol: what a user with a real robot records.

:func:`record_source` runs one demonstration through a real-robot env
(:func:`~demogen_gym.envs.real_robot.make_real_robot_env`, over any
:class:`~demogen_gym.envs.robot_driver.RobotDriver`) and writes it as a source dataset that
the generation reads. Everything in it comes from the env's observations and the operator:

* the point clouds and proprio the env returned at every step, and the targets sent;
* the first frame's labels from one click per object (the env's ``prompts`` reset option:
  :func:`~demogen_gym.envs.object_labels.labels_from_prompts`);
* each object's initial pose: the x-y centre of its labelled points, at the resting height and
  orientation the user states for it (the generation range's ``z`` and nominal orientation);
* the generation range the user states (a :class:`~demogen_gym.geometry.workspace.Workspace`);
* the parse the user states (threshold and metric, as a generation config gives them), checked
  on the recorded demo before anything is written: every object must get a skill segment.

No simulator module is read here: the driver may be a simulation (``SimDriver``), a replay or
hardware; ``tests/test_driver_recording.py`` runs this with the simulators made unimportable.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode
from demogen_gym.data.keys import PARSE_METRICS
from demogen_gym.exceptions import DatasetError
from demogen_gym.generation.parsing import parse_segments
from demogen_gym.generation.source import GenerationError, SourceDemo
from demogen_gym.geometry.workspace import Workspace

__all__ = ["REAL_ENV_ID", "check_parse", "initial_poses_from_labels", "record_source"]

REAL_ENV_ID = "DemoGen/RealRobot-v0"
"""The env id a driver-recorded dataset names (the observations are the real-robot env's)."""


def initial_poses_from_labels(
    cloud: ArrayLike, labels: ArrayLike, names: tuple[str, ...], workspace: Workspace
) -> NDArray[np.float64]:
    """``(K, 7)``: each object's x-y centre of its labelled points, at its range's height and orientation.

    Raises:
        DatasetError: an object with no labelled point.
    """
    pts, lab = np.asarray(cloud, np.float64)[:, :3], np.asarray(labels)
    ranges = {o.name: o for o in workspace.objects}
    poses = []
    for k, name in enumerate(names, start=1):
        mine = pts[lab == k]
        if not len(mine):
            raise DatasetError(f"the first frame has no point labelled {name!r}: click on the object")
        obj = ranges[name]
        poses.append([*mine[:, :2].mean(axis=0), obj.z, *obj.nominal_quat])
    return np.asarray(poses, np.float64)


def check_parse(
    clouds: NDArray,
    agent_pos: NDArray,
    actions: NDArray,
    first_labels: NDArray,
    poses: NDArray,
    names: tuple[str, ...],
    threshold: float,
    metric: str,
) -> None:
    """Raise :class:`DatasetError` when the stated parse finds no skill segment for some object.

    A recording the generation cannot parse is refused where the operator can still act on it
    (another threshold or metric, a second click), not at the first ``generate``.
    """
    try:
        source = SourceDemo(
            actions=actions.astype(np.float64),
            agent_pos=agent_pos.astype(np.float64),
            point_clouds=clouds,
            first_frame_labels=first_labels,
            object_poses=poses,
            object_names=names,
        )
        parse_segments(source, threshold, metric=metric)
    except GenerationError as err:
        raise DatasetError(
            f"the recorded demo does not parse with parse_threshold={threshold}, parse_metric={metric!r}: {err}"
        ) from None


def record_source(
    env: Any,
    policy: Callable[[Mapping[str, Any]], ArrayLike],
    out: str | Path,
    prompts: Mapping[str, ArrayLike],
    generation: Workspace,
    *,
    done: Callable[[], bool] | None = None,
    max_steps: int = 500,
    extra_steps: int = 0,
    camera: tuple[ArrayLike, ArrayLike, tuple[int, int]] | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    seed: int = -1,
    parse_threshold: float = 0.05,
    parse_metric: str = "centre",
) -> Path:
    """Record one demonstration through ``env`` and write it as a one-episode source dataset.

    Args:
        env: a real-robot env made with ``labels=True`` (its observations: ``point_cloud``,
            ``agent_pos``, ``point_labels``).
        policy: the operator: ``obs -> action`` (an absolute EE target), called every step.
        out: the ``.zarr`` to write.
        prompts: one world point on each object (``{name: xyz}``), for the first frame's labels.
        generation: the object ranges the generated demos may place the objects in.
        done: the operator's "the demo is over" (checked after each step); None: run
            ``max_steps`` or until the env ends the episode.
        max_steps: the longest demo.
        extra_steps: steps to keep recording once ``done`` says the demo is over (the operator
            holds still), so that a generated demo does not end on the moment of success.
        camera: ``(intrinsics, extrinsics, (width, height))`` stored in the dataset (the
            driver's calibration); the env's when None.
        env_kwargs: stored as the dataset's env arguments (the real env's, for the record).
        overwrite: replace an existing ``out``.
        seed: the episode's reset seed where one is known (a simulated scene), for the record.
        parse_threshold: the EE-to-object distance (m) under which a frame is in contact, stored
            for the generation (one value, as the dataset attribute holds it; per-object values go in
            the generation config's ``parse_threshold``). An object's initial pose here is the centre
            of its visible points: for a large or articulated object (a drawer, a button in its
            housing), measure to its nearest point (``parse_metric="nearest"``) or give a
            threshold that reaches the centre from where the skill happens.
        parse_metric: ``"centre"`` or ``"nearest"``
            (:func:`~demogen_gym.generation.parsing.parse_segments`).

    Returns:
        ``out``.

    Raises:
        DatasetError: the demo is empty, an object got no label, or the stated parse finds no
            skill segment for an object (nothing is written then).
        ValueError: a parse threshold or metric that is not one.
    """
    if extra_steps < 0:
        raise ValueError(f"extra_steps must be non-negative, got {extra_steps}")
    if parse_metric not in PARSE_METRICS:
        raise ValueError(f"parse_metric must be one of {PARSE_METRICS}, got {parse_metric!r}")
    if not isinstance(parse_threshold, (int, float)) or not np.isfinite(parse_threshold) or parse_threshold <= 0:
        raise ValueError(f"parse_threshold must be a positive distance (m), got {parse_threshold!r}")
    stated = float(parse_threshold)
    base = env.unwrapped
    names = tuple(base.object_names)
    obs, _ = env.reset(options={keys.OPT_PROMPTS: {n: np.asarray(prompts[n], np.float64) for n in names}})
    first_cloud = np.asarray(obs[keys.POINT_CLOUD], np.float32)
    first_labels = np.asarray(obs[keys.POINT_LABELS], np.int32)
    poses = initial_poses_from_labels(first_cloud, first_labels, names, generation)
    clouds, agent, actions = [], [], []
    finished = 0  # steps since the operator's "done"
    for _ in range(max_steps):
        action = np.asarray(policy(obs), np.float32)
        clouds.append(np.asarray(obs[keys.POINT_CLOUD], np.float32))
        agent.append(np.asarray(obs[keys.AGENT_POS], np.float32))
        actions.append(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
        if finished or (done is not None and done()):
            finished += 1
        if finished > extra_steps:
            break
    if not actions:
        raise DatasetError(f"{out}: the demonstration has no step")
    check_parse(np.stack(clouds), np.stack(agent), np.stack(actions), first_labels, poses, names, stated, parse_metric)
    if camera is None:
        camera = (base.camera_intrinsics, base.camera_extrinsics, tuple(base.image_size))
    intrinsics, extrinsics, resolution = camera
    info = DatasetInfo(
        env_id=REAL_ENV_ID,
        env_kwargs=dict(env_kwargs or {}),
        object_names=names,
        camera_intrinsics=np.asarray(intrinsics, np.float64),
        camera_extrinsics=np.asarray(extrinsics, np.float64),
        camera_resolution=(int(resolution[0]), int(resolution[1])),
    )
    writer = DemoWriter.create(out, info, overwrite=overwrite)
    writer.set_attr(keys.ATTR_WORKSPACES, {"generation": generation.to_list()})
    writer.set_attr(keys.ATTR_PARSE_DISTANCE, stated)
    writer.set_attr(keys.ATTR_PARSE_METRIC, parse_metric)
    writer.append_many(
        [
            Episode(
                point_cloud=np.stack(clouds),
                agent_pos=np.stack(agent),
                action=np.stack(actions),
                initial_object_poses=poses,
                first_frame_labels=first_labels,
                seed=seed,
            )
        ]
    )
    writer.close()
    return Path(out)
