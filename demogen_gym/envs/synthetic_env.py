"""Replay of recorded or generated demonstrations as a Gymnasium env.

:class:`SyntheticDemoEnv` plays back the episodes of a demo dataset (collected source
demos or DemoGen's generated ones) through the standard Gym loop, so that any imitation
algorithm written against Gymnasium can consume DemoGen data: each observation is the
recorded one, ``info["expert_action"]`` is the action the demonstrator took there, and
the reward says how far the policy's action is from it.

The spaces are those of the task the data came from: the task env is built once from the
dataset's ``env_id`` / ``env_kwargs`` to read them (and cached per id and kwargs). Where the
task cannot be built — its backend (MetaWorld, MuJoCo) is not installed — they are derived
from the data instead (see :class:`SyntheticDemoEnv`).

Example:
    >>> import gymnasium as gym
    >>> from demogen_gym.experts.collect import collect
    >>> from demogen_gym.envs.synthetic_env import register_synthetic_env
    >>> _ = collect("DemoGen/PickCube-v0", episodes=1, seed=0, out="/tmp/src.zarr", progress=False)  # doctest: +SKIP
    >>> register_synthetic_env()
    >>> env = gym.make("DemoGen/Synthetic-v0", dataset="/tmp/src.zarr")  # doctest: +SKIP
    >>> obs, info = env.reset(seed=0, options={"episode": 0})  # doctest: +SKIP
    >>> done = False  # doctest: +SKIP
    >>> while not done:  # doctest: +SKIP
    ...     obs, reward, done, _, info = env.step(info["expert_action"])  # the expert: reward 0
    >>> info["is_success"]  # doctest: +SKIP
    True

"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoDataset, load_dataset
from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.envs.registry import backend_missing, register_envs
from demogen_gym.exceptions import DatasetError, MalformedDatasetError, MissingKeyError
from demogen_gym.geometry.pose import check_action

__all__ = [
    "SyntheticDemoEnv",
    "register_synthetic_env",
    "SYNTHETIC_ENV_ID",
    "OPT_EPISODE",
    "INFO_EPISODE",
    "INFO_EXPERT_ACTION",
    "INFO_STEP_EXPERT_ACTION",
]

SYNTHETIC_ENV_ID = keys.SYNTHETIC_ENV_ID

# Option and info keys of this env (defined with all other keys in demogen_gym.data.keys).
OPT_EPISODE = keys.OPT_EPISODE
INFO_EPISODE = keys.INFO_EPISODE
INFO_EXPERT_ACTION = keys.INFO_EXPERT_ACTION
INFO_STEP_EXPERT_ACTION = keys.INFO_STEP_EXPERT_ACTION

# Fallback spaces are the data's range widened by this much (metres for positions, also
# used for the other columns), so that observations and actions of the same task recorded
# elsewhere — e.g. a policy's own actions — still fit rather than sit on the boundary.
_FALLBACK_MARGIN = 0.05
_RENDER_SIZE = 240
# The task envs' step rate (MetaWorld: 5 frames of 2.5 ms); one frame per recorded step.
_RENDER_FPS = 80
_TASK_ONLY_KWARGS = ("terminate_on_success", "render_mode")

_SPACES_CACHE: dict[tuple[str, str], tuple[spaces.Dict, spaces.Space]] = {}


def register_synthetic_env() -> None:
    """Register ``DemoGen/Synthetic-v0`` with Gymnasium (a no-op if it already is).

    Episodes end by termination when their recorded steps run out, so the id carries no
    step limit.
    """
    register_envs((SYNTHETIC_ENV_ID,))


def _task_spaces(ds: DemoDataset) -> tuple[spaces.Dict, spaces.Space] | None:
    """Read the spaces of the dataset's task env by building it once; None if it cannot be built here.

    Raises:
        DatasetError: the task is available but its stored ``env_kwargs`` do not build it.

    """
    info = ds.info
    kwargs = {k: v for k, v in info.env_kwargs.items() if k not in _TASK_ONLY_KWARGS}
    cache_key = (info.env_id, json.dumps(kwargs, sort_keys=True))
    if cache_key not in _SPACES_CACHE:
        if info.env_id not in gym.registry or backend_missing(info.env_id) is not None:  # cannot be built here
            return None
        if info.env_id == keys.REAL_ROBOT_ENV_ID:  # building it would connect to the robot
            return None
        try:
            # disable_env_checker: the env is only inspected, its checks belong to its own tests.
            env = gym.make(info.env_id, disable_env_checker=True, **kwargs)
        except ImportError:  # registered, but the simulator itself cannot be imported
            return None
        except Exception as err:
            raise DatasetError(
                f"{ds.path}: cannot build {info.env_id!r} with root attribute {keys.ATTR_ENV_KWARGS!r} = {kwargs} "
                f"({type(err).__name__}: {err})"
            ) from err
        try:
            _SPACES_CACHE[cache_key] = (copy.deepcopy(env.observation_space), copy.deepcopy(env.action_space))
        finally:
            env.close()
    obs_space, action_space = _SPACES_CACHE[cache_key]
    if not isinstance(obs_space, spaces.Dict):
        raise DatasetError(f"{ds.path}: {info.env_id!r} has a {type(obs_space).__name__} observation, expected a Dict")
    # Copies: a Space carries its own RNG, which each env seeds independently.
    return copy.deepcopy(obs_space), copy.deepcopy(action_space)


def _widened_box(
    data: NDArray[Any], cover_low: NDArray[Any] | None = None, cover_high: NDArray[Any] | None = None
) -> spaces.Box:
    """Bound ``data``'s rows by the range of its last axis plus the margin, covering ``[cover_low, cover_high]``."""
    flat = data.reshape(-1, data.shape[-1])
    low = flat.min(axis=0).astype(np.float64) - _FALLBACK_MARGIN
    high = flat.max(axis=0).astype(np.float64) + _FALLBACK_MARGIN
    if cover_low is not None:
        low, high = np.minimum(low, cover_low), np.maximum(high, cover_high)
    shape = data.shape[1:]
    return spaces.Box(
        np.broadcast_to(low, shape).astype(np.float32),
        np.broadcast_to(high, shape).astype(np.float32),
        dtype=np.float32,
    )


def _agent_pos_space(layout: Layout) -> spaces.Box:
    """The ``agent_pos`` Box of the dataset's proprio layout (for ``SINGLE_ARM``: every backend's fixed bounds)."""
    low, high = layout.bounds()
    return spaces.Box(low, high, dtype=np.float32)


def _data_spaces(ds: DemoDataset) -> tuple[spaces.Dict, spaces.Box]:
    """Derive the spaces from the data, for when the task env cannot be built.

    ``point_cloud``: xyz over the recorded range widened by the margin, rgb in [0, 1];
    ``agent_pos``: the bounds of its layout (the task envs' fixed bounds); ``point_labels``
    (when the kwargs asked for labels): 0..K; the action: the recorded range widened by the
    margin and covering [-1, 1] in the quaternion and gripper entries of its layout, where
    the task envs' bounds lie.
    """
    cloud = ds.data[keys.DATA_POINT_CLOUD]
    n, cols = cloud.shape[1:]
    xyz = _widened_box(cloud[..., :3])
    low, high = xyz.low, xyz.high
    if cols == 6:
        low = np.concatenate([low, np.zeros((n, 3), np.float32)], axis=1)
        high = np.concatenate([high, np.ones((n, 3), np.float32)], axis=1)
    obs: dict[str, spaces.Space] = {
        keys.POINT_CLOUD: spaces.Box(low, high, dtype=np.float32),
        keys.AGENT_POS: _agent_pos_space(ds.info.agent_pos_layout),
    }
    if ds.info.env_kwargs.get(keys.POINT_LABELS):
        obs[keys.POINT_LABELS] = spaces.Box(0, len(ds.info.object_names), (n,), np.int32)
    # The quaternion and gripper entries of the task envs' action Box are [-1, 1].
    layout = ds.info.action_layout
    cover_low, cover_high = np.full(layout.dim, np.inf), np.full(layout.dim, -np.inf)
    for part in (layout.quaternion_columns, layout.columns(("gripper",))):
        cover_low[part], cover_high[part] = -1.0, 1.0
    action = _widened_box(ds.data[keys.DATA_ACTION], cover_low, cover_high)
    return spaces.Dict(obs), action


def _locate(ds: DemoDataset, row: int) -> tuple[int, int]:
    """Return (episode, step) of a global row index."""
    episode = int(np.searchsorted(ds.episode_ends, row, side="right"))
    return episode, row - (int(ds.episode_ends[episode - 1]) if episode else 0)


def _check_data_fits(ds: DemoDataset, obs_space: spaces.Dict, env_id: str) -> None:
    """Check that every recorded observation lies in the observation space (so that a replay is a valid env).

    Raises:
        MissingKeyError: an observation key has no ``data/`` array.
        MalformedDatasetError: shape, dtype kind or a value does not fit the space.

    """
    for name, space in obs_space.spaces.items():
        key = f"{keys.DATA_GROUP}/{name}"
        if key not in ds.data:
            raise MissingKeyError(f"{ds.path}: missing key {key!r} ({env_id} observes {name!r})")
        arr = ds.data[key]
        if arr.shape[1:] != space.shape:
            raise MalformedDatasetError(
                f"{ds.path}: key {key!r} has rows of shape {arr.shape[1:]} but {env_id} observes {space.shape}"
            )
        if space.dtype is not None and not np.can_cast(arr.dtype, space.dtype, casting="same_kind"):
            raise MalformedDatasetError(f"{ds.path}: key {key!r} is {arr.dtype} but {env_id} observes {space.dtype}")
        if isinstance(space, spaces.Box):
            axes = tuple(range(1, arr.ndim))
            inside = np.all((arr >= space.low) & (arr <= space.high), axis=axes)
        else:
            inside = np.array([space.contains(np.asarray(row, space.dtype)) for row in arr], dtype=bool)
        if not inside.all():
            row = int(np.flatnonzero(~inside)[0])
            episode, step = _locate(ds, row)
            raise MalformedDatasetError(
                f"{ds.path}: key {key!r} leaves the observation space of {env_id} "
                f"(first at episode {episode}, step {step}; space {space})"
            )


class SyntheticDemoEnv(gym.Env):
    """Replays the episodes of a demo dataset, scoring actions against the recorded ones.

    Observation and action spaces are the task's (``env_id`` / ``env_kwargs`` stored in
    the dataset; ``terminate_on_success`` does not affect them and is ignored):
    ``point_cloud``, ``agent_pos`` and ``point_labels`` — the last only when the task was
    asked for labels *and* the dataset records them per step (``data/point_labels``;
    generated datasets do not). When the task cannot be built (its backend is not
    installed), the spaces come from the data: ``agent_pos`` has the task envs' fixed
    bounds, ``point_cloud`` xyz and the action's position the recorded range widened by
    5 cm, rgb [0, 1], the action's quaternion and gripper at least [-1, 1];
    :attr:`spaces_source` says which was used. Every recorded observation is checked
    against the space at construction.

    Episodes: ``reset(options={"episode": i})`` replays episode ``i``; without the option
    an episode is drawn with ``self.np_random``. Each step returns the next recorded
    observation and reward ``-||action - expert_action||`` (Euclidean, all 8 entries).
    After the episode's last recorded action the episode terminates and the last
    observation is returned again (the data hold no observation after it). A replay never
    truncates. Stepping before reset or after termination raises
    :class:`gymnasium.error.ResetNeeded`.

    Info: ``episode`` (index), ``expert_action`` (the recorded action at the current step,
    what a policy should output next; at termination the last one again, i.e. hold),
    ``is_success`` (True only at termination: recorded demos are successful by
    construction — collection keeps successful episodes only, and DemoGen's generated
    episodes are adaptations of such demos); ``step`` adds ``step_expert_action``, the
    recorded action the reward was computed against.

    Observations are copies, cast to the space's dtype; float32 data (what
    :class:`~demogen_gym.data.dataset.DemoWriter` writes) are therefore returned bit for bit.

    Example:
        >>> env = SyntheticDemoEnv("data/generated/pick_cube.zarr")  # doctest: +SKIP
        >>> obs, info = env.reset(options={"episode": 3})  # doctest: +SKIP
        >>> obs, reward, terminated, truncated, info = env.step(info["expert_action"])  # doctest: +SKIP
        >>> reward  # doctest: +SKIP
        0.0

    Args:
        dataset: a ``.zarr`` path or a loaded :class:`~demogen_gym.data.dataset.DemoDataset`.
        render_mode: ``"rgb_array"`` renders a top-down image of the current point cloud.

    Raises:
        DatasetError: the dataset cannot be read (the dataset module's errors, naming the
            file and key), has no episodes, or does not fit its task's spaces.
        TypeError: ``dataset`` is neither a path nor a DemoDataset.
        ValueError: an unknown ``render_mode``.

    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": _RENDER_FPS}

    def __init__(self, dataset: str | Path | DemoDataset, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if isinstance(dataset, DemoDataset):
            ds = dataset
        elif isinstance(dataset, str | os.PathLike):
            ds = load_dataset(dataset)
        else:
            raise TypeError(f"dataset must be a path or a DemoDataset, got {type(dataset).__name__}")
        if ds.num_episodes == 0:
            raise DatasetError(f"{ds.path}: has no episodes to replay")
        self.render_mode = render_mode
        self._dataset = ds

        task = _task_spaces(ds)
        obs_space, action_space = task if task is not None else _data_spaces(ds)
        self.spaces_source = "task_env" if task is not None else "data"
        labelled = f"{keys.DATA_GROUP}/{keys.POINT_LABELS}" in ds.data
        if keys.POINT_LABELS in obs_space.spaces and not labelled:
            obs_space = spaces.Dict({k: v for k, v in obs_space.spaces.items() if k != keys.POINT_LABELS})
        _check_data_fits(ds, obs_space, ds.info.env_id)
        layout = ds.info.action_layout
        if action_space.shape != (layout.dim,):
            raise MalformedDatasetError(
                f"{ds.path}: root attribute {keys.ATTR_ACTION_LAYOUT!r} = {layout.name!r} has {layout.dim} entries, "
                f"but {ds.info.env_id} acts with {action_space.shape}"
            )
        self._layout = layout
        self.observation_space = obs_space
        self.action_space = action_space

        self._actions = ds.data[keys.DATA_ACTION]
        self._episode: int | None = None
        self._start = 0
        self._length = 0
        self._t = 0
        self._done = False
        self._render_frame: tuple[NDArray[np.float64], float] | None = None

    # --- public properties ---------------------------------------------------------
    @property
    def dataset(self) -> DemoDataset:
        """The dataset being replayed."""
        return self._dataset

    @property
    def info(self) -> DatasetInfo:
        """The dataset's metadata (task id, kwargs, objects, camera)."""
        return self._dataset.info

    @property
    def num_episodes(self) -> int:
        """Episodes available to replay."""
        return self._dataset.num_episodes

    @property
    def episode_index(self) -> int | None:
        """The episode being replayed (None before the first reset)."""
        return self._episode

    # --- gym API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        episode = options.pop(OPT_EPISODE, None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; supported: ['{OPT_EPISODE}']")
        if episode is None:
            episode = int(self.np_random.integers(self.num_episodes))
        elif isinstance(episode, bool | np.bool_) or not isinstance(episode, int | np.integer):
            raise ValueError(
                f"option {OPT_EPISODE!r} must be an int in [0, {self.num_episodes}), got {episode!r} "
                f"({type(episode).__name__}); the dataset has {self.num_episodes} episodes"
            )
        elif not 0 <= episode < self.num_episodes:
            raise ValueError(
                f"option {OPT_EPISODE!r} = {episode} is out of range: the dataset has {self.num_episodes} episodes"
            )
        rows = self._dataset.episode_slice(int(episode))
        self._episode = int(episode)
        self._start, self._length = rows.start, rows.stop - rows.start
        self._t = 0
        self._done = False
        return self._observation(), self._info()

    def step(self, action: Any) -> tuple[dict, float, bool, bool, dict]:
        if self._episode is None:
            raise ResetNeeded("Cannot call env.step() before calling env.reset()")
        if self._done:
            raise ResetNeeded(
                f"episode {self._episode} terminated after its {self._length} recorded steps; "
                "call env.reset() before env.step()"
            )
        if self._layout == SINGLE_ARM:
            a = check_action(action)  # the task envs' own check and message
        else:
            a = self._layout.check(np.asarray(action, dtype=np.float64).reshape(-1), "action")
        expert = self._actions[self._start + self._t]
        # 0.0 - d rather than -d: the expert's own action scores +0.0, not -0.0.
        reward = 0.0 - float(np.linalg.norm(a - expert.astype(np.float64)))
        if self._t + 1 < self._length:
            self._t += 1
        else:
            self._done = True
        info = self._info()
        info[INFO_STEP_EXPERT_ACTION] = np.array(expert, dtype=np.float32)
        return self._observation(), reward, self._done, False, info

    def render(self) -> NDArray[np.uint8] | None:
        """Draw the current cloud seen from above (x right, y up); None without a render mode.

        Points are coloured by their rgb if recorded, else by their label if recorded, else
        by height; higher points are drawn over lower ones. The view frames every recorded
        point of the dataset, so that frames of one replay line up.
        """
        if self.render_mode is None:
            return None
        image = np.zeros((_RENDER_SIZE, _RENDER_SIZE, 3), np.uint8)
        if self._episode is None:
            return image
        row = self._start + self._t
        cloud = self._dataset.data[keys.DATA_POINT_CLOUD][row].astype(np.float64)
        origin, scale = self._render_view()
        px = np.clip(((cloud[:, :2] - origin) * scale).astype(int), 0, _RENDER_SIZE - 2)
        order = np.argsort(cloud[:, 2])
        colours = self._render_colours(row, cloud)
        for du in (0, 1):  # 2x2 splats: a 512-point cloud is otherwise too sparse to read
            for dv in (0, 1):
                image[_RENDER_SIZE - 1 - px[order, 1] - dv, px[order, 0] + du] = colours[order]
        return image

    def close(self) -> None:
        """Nothing to release: the data live in memory and no simulator runs."""

    # --- helpers ------------------------------------------------------------------
    def _observation(self) -> dict[str, NDArray[Any]]:
        row = self._start + self._t
        # astype copies, so a caller editing an observation cannot corrupt the dataset.
        return {
            name: self._dataset.data[f"{keys.DATA_GROUP}/{name}"][row].astype(space.dtype)
            for name, space in self.observation_space.spaces.items()
        }

    def _info(self) -> dict[str, Any]:
        return {
            INFO_EPISODE: self._episode,
            INFO_EXPERT_ACTION: np.array(self._actions[self._start + self._t], dtype=np.float32),
            keys.IS_SUCCESS: self._done,
        }

    def _render_view(self) -> tuple[NDArray[np.float64], float]:
        """Return (lower-left corner, pixels per metre) of a square view around all recorded points."""
        if self._render_frame is None:
            xy = self._dataset.data[keys.DATA_POINT_CLOUD][..., :2].reshape(-1, 2)
            low, high = xy.min(axis=0).astype(np.float64), xy.max(axis=0).astype(np.float64)
            span = max(float(np.max(high - low)), 1e-6) * 1.1
            self._render_frame = ((low + high) / 2 - span / 2, _RENDER_SIZE / span)
        return self._render_frame

    def _render_colours(self, row: int, cloud: NDArray[np.float64]) -> NDArray[np.uint8]:
        labels = self._dataset.data.get(f"{keys.DATA_GROUP}/{keys.POINT_LABELS}")
        if cloud.shape[1] == 6:
            rgb = cloud[:, 3:]
        elif labels is not None:
            from demogen_gym.envs.rendering import label_colours

            rgb = label_colours(labels[row])
        else:
            z = cloud[:, 2]
            t = (z - z.min()) / max(float(np.ptp(z)), 1e-6)
            rgb = np.stack([t, 0.3 + 0.4 * t, 1.0 - t], axis=1)  # blue (low) to yellow (high)
        return (np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)
