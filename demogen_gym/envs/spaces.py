"""The observation and action spaces of every DemoGen env, and the parsing of its actions.

One place for what the sim task envs (:class:`~demogen_gym.envs.mujoco_task_env.MujocoTaskEnv`)
and the real robot (:class:`~demogen_gym.envs.real_robot.RealRobotEnv`) share, so that a
policy, a wrapper or a recorder cannot tell them apart by their spaces:

* :func:`observation_space`: ``agent_pos`` (``(8,)``, or its
  :class:`~demogen_gym.data.layout.Layout`'s width) and ``depth`` ``(H, W)``, plus ``rgb`` and
  ``segmentation`` when asked;
* :func:`action_space`: the absolute EE target (position inside a box, quaternion,
  gripper command; or every part of a layout);
* :func:`parse_action`: an action checked and split into an :class:`ActionTarget`; what
  to do with a position outside the box is the env's (the sim clips, the real robot
  refuses).

Example:
    >>> space = action_space((-0.5, 0.4, 0.0), (0.5, 1.0, 0.5))
    >>> target = parse_action([0.0, 0.6, 0.2, 2.0, 0.0, 0.0, 0.0, 3.0])
    >>> target.quat.tolist(), target.gripper
    ([1.0, 0.0, 0.0, 0.0], 1.0)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

from demogen_gym.data import keys
from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.geometry.camera import MAX_DEPTH
from demogen_gym.geometry.pose import GRIPPER, POS, QUAT, check_action

__all__ = ["ActionTarget", "action_space", "observation_space", "parse_action"]

_ZERO_QUAT = 1e-6
"""A target quaternion shorter than this is 'keep the previous orientation' (all zeros)."""


def observation_space(
    height: int, width: int, rgb: bool = False, num_labels: int | None = None, layout: Layout = SINGLE_ARM
) -> spaces.Dict:
    """The raw observation space: ``agent_pos``, ``depth`` (+ ``rgb``, ``segmentation``).

    Args:
        height: image height (pixels).
        width: image width (pixels).
        rgb: add ``rgb`` ``(H, W, 3)`` uint8.
        num_labels: add ``segmentation`` ``(H, W)`` int32 in ``[0, num_labels]`` (label k is
            the k-th object); None for no segmentation.
        layout: the parts of ``agent_pos``; its bounds are the layout's (``SINGLE_ARM``:
            ``pose.AGENT_POS_LOW/HIGH``).
    """
    agent_low, agent_high = layout.bounds()
    obs: dict[str, spaces.Space] = {
        keys.AGENT_POS: spaces.Box(agent_low, agent_high, dtype=np.float32),
        keys.DEPTH: spaces.Box(0.0, MAX_DEPTH, (height, width), np.float32),
    }
    if rgb:
        obs[keys.RGB] = spaces.Box(0, 255, (height, width, 3), np.uint8)
    if num_labels is not None:
        obs[keys.SEGMENTATION] = spaces.Box(0, num_labels, (height, width), np.int32)
    return spaces.Dict(obs)


def action_space(
    low: Sequence[float] | ArrayLike, high: Sequence[float] | ArrayLike, layout: Layout = SINGLE_ARM
) -> spaces.Box:
    """The absolute EE-pose action space: position in ``[low, high]``, quaternion and gripper in ``[-1, 1]``.

    With a ``layout``, every pose part's position is in ``[low, high]`` and its joints parts
    take the part's bounds (:meth:`~demogen_gym.data.layout.Layout.action_bounds`).
    """
    lo, hi = layout.action_bounds(np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64))
    return spaces.Box(lo, hi, dtype=np.float32)


@dataclass(frozen=True)
class ActionTarget:
    """One action, checked and split.

    Attributes:
        position: the EE target position as given (not yet clipped or refused).
        quat: the unit target quaternion, or None where the action's was all zeros (keep
            the previous orientation target).
        gripper: the gripper command clipped to ``[-1, 1]`` (+1 closes).
    """

    position: NDArray[np.float64]
    quat: NDArray[np.float64] | None
    gripper: float

    def orientation(self, previous: NDArray[np.float64]) -> NDArray[np.float64]:
        """The orientation target: :attr:`quat`, or ``previous`` where the action keeps it."""
        return previous if self.quat is None else self.quat


def parse_action(action: ArrayLike) -> ActionTarget:
    """Check an absolute EE-pose action and split it.

    Raises:
        InvalidPoseError: the action is not 8 finite numbers.
    """
    a = check_action(action)
    norm = np.linalg.norm(a[QUAT])
    quat = a[QUAT] / norm if norm > _ZERO_QUAT else None
    return ActionTarget(a[POS].copy(), quat, float(np.clip(a[GRIPPER], -1.0, 1.0)))
