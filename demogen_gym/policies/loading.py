"""Policy adapters and loaders: any ``--policy`` string turned into an ``obs -> action`` callable and its env.

What a learned policy needs beyond the bare Gym loop is expressed in Gymnasium terms: its
observation history is gymnasium's :class:`~gymnasium.wrappers.FrameStackObservation`
around the env, and its action chunking is :class:`ActionChunking`, an adapter that turns a
chunk predictor into an ``obs -> action`` callable (DP3 predicts 4 actions and executes 3).

``--policy`` forms (:func:`load_policy`):

* ``path/to/ckpt.pt`` — a DP3 checkpoint (:mod:`demogen_gym.policies.dp3.checkpoint`);
* ``module:factory`` — ``factory(env)`` returns an ``obs -> action`` callable;
* ``sb3:ALGO:path.zip`` — a stable-baselines3 model (``ALGO.load``, ``predict``, deterministic);
* ``expert`` — the task's scripted expert; ``random`` — uniform random actions.

A stochastic policy has ``reseed(seed)``; the evaluation loop calls it at every episode
start with the episode's reset seed, so an episode's actions do not depend on the episodes
run before it (nor on how episodes were split among workers).

Example:
    >>> import gymnasium as gym
    >>> env = gym.make("DemoGen/PickCube-v0")  # doctest: +SKIP
    >>> loaded = load_policy("expert", env)  # doctest: +SKIP
    >>> action = loaded.policy(loaded.env.reset(seed=0)[0])  # doctest: +SKIP
"""

from __future__ import annotations

import importlib
import inspect
import json
import warnings
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FlattenObservation, FrameStackObservation
from numpy.typing import NDArray

from demogen_gym.data import keys
from demogen_gym.exceptions import PolicySpecError
from demogen_gym.experts import make_expert

__all__ = [
    "Policy",
    "POLICY_FORMS",
    "ActionChunking",
    "DP3ChunkPredictor",
    "RandomPolicy",
    "random_policy",
    "LoadedPolicy",
    "load_policy",
]

Policy = Callable[[Any], Any]
"""``obs -> action``, optionally with a ``reset()`` called at each episode start."""

POLICY_FORMS = (
    "a DP3 checkpoint path ending in '.pt', 'module:factory' (factory(env) -> obs->action callable), "
    "'sb3:ALGO:path.zip' (a stable-baselines3 model), 'expert' or 'random'"
)
# gym.make keywords that change what a policy observes: a checkpoint trained with other
# values sees other observations.
_OBS_KWARGS = ("num_points", "rgb", "dbscan", "crop", "camera")


# --- adapters -------------------------------------------------------------------------
class ActionChunking:
    """Turns a chunk predictor into an ``obs -> action`` callable (receding-horizon execution).

    When its queue is empty it calls ``predict(obs)`` for a chunk of ``H`` actions and
    queues ``chunk[start : start + n_action_steps]``; each call returns the next queued
    action, so the predictor runs once per ``n_action_steps`` env steps. For DP3
    (``H = 4``, ``To = 2``) ``start = To - 1 = 1`` drops the action aligned with the
    previous frame and executes the 3 after it.

    Args:
        predict: ``obs -> (H, Da)`` array; may have a ``reset()``.
        n_action_steps: actions executed per chunk.
        start: index of the first executed action in a chunk.
    """

    def __init__(self, predict: Callable[[Any], Any], n_action_steps: int, start: int = 0) -> None:
        if n_action_steps <= 0 or start < 0:
            raise ValueError(f"need n_action_steps > 0 and start >= 0, got {n_action_steps}, {start}")
        self.predict = predict
        self.n_action_steps = n_action_steps
        self.start = start
        self._queue: deque[NDArray[np.float32]] = deque()

    def reset(self) -> None:
        """Drop queued actions (and reset the predictor)."""
        self._queue.clear()
        if hasattr(self.predict, "reset"):
            self.predict.reset()

    def reseed(self, seed: int) -> None:
        """Reseed the predictor, if it is stochastic (called at every episode start)."""
        if hasattr(self.predict, "reseed"):
            self.predict.reseed(seed)

    def __call__(self, obs: Any) -> NDArray[np.float32]:
        if not self._queue:
            chunk = np.asarray(self.predict(obs), dtype=np.float32)
            executed = chunk[self.start : self.start + self.n_action_steps]
            if chunk.ndim != 2 or len(executed) != self.n_action_steps:
                raise ValueError(
                    f"predictor returned a chunk of shape {chunk.shape}; need (H, Da) with "
                    f"H >= start + n_action_steps = {self.start + self.n_action_steps}"
                )
            self._queue.extend(executed)
        return self._queue.popleft()


class DP3ChunkPredictor:
    """``stacked obs -> (H, Da)`` with a DP3 policy: batches the ``(To, ...)`` history to ``B = 1``.

    Args:
        policy: a :class:`~demogen_gym.policies.dp3.DP3Policy` in eval mode.
        seed: seeds the diffusion noise (one generator for the whole evaluation, so a
            rerun with the same seed takes the same actions).
    """

    def __init__(self, policy: Any, seed: int = 0) -> None:
        import torch

        self.policy = policy
        self._torch = torch
        self.generator = torch.Generator(device="cpu").manual_seed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the diffusion noise from ``seed``: an episode's actions do not depend on the episodes before it."""
        self.generator.manual_seed(seed)

    def __call__(self, obs: Mapping[str, NDArray[Any]]) -> NDArray[np.float32]:
        torch = self._torch
        batch = {k: torch.from_numpy(np.asarray(obs[k], np.float32))[None] for k in (keys.POINT_CLOUD, keys.AGENT_POS)}
        out = self.policy.predict_action(batch, generator=self.generator)
        return out["action_pred"][0].cpu().numpy()


class RandomPolicy:
    """Uniform random actions from the env's action space (a lower-bound baseline).

    Args:
        action_space: the env's action space.
        seed: seeds the space's sampler.
    """

    def __init__(self, action_space: gym.Space, seed: int | None = None) -> None:
        self.action_space = action_space
        self.action_space.seed(seed)

    def reseed(self, seed: int) -> None:
        """Reseed the sampler (called at every episode start)."""
        self.action_space.seed(seed)

    def __call__(self, obs: Any) -> Any:
        return self.action_space.sample()


def random_policy(env: gym.Env, seed: int | None = 0) -> RandomPolicy:
    """``module:factory`` form of the random baseline (``demogen_gym.policies.loading:random_policy``)."""
    return RandomPolicy(env.action_space, seed)


# --- policy loading ----------------------------------------------------------------
@dataclass
class LoadedPolicy:
    """A policy and the env it acts in (the evaluation env, wrapped as the policy needs).

    Attributes:
        env: the env to run the loop on.
        policy: ``obs -> action`` callable.
        kind: ``dp3``, ``factory``, ``sb3``, ``expert`` or ``random``.
        spec: the ``--policy`` string.
    """

    env: gym.Env
    policy: Policy
    kind: str
    spec: str


def _env_id(env: gym.Env) -> str | None:
    return env.spec.id if env.spec is not None else None


def _obs_settings(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The observation-defining ``gym.make`` arguments, defaults filled in (JSON-normalised, as stored in datasets)."""
    from demogen_gym.envs.factory import make_env

    defaults = inspect.signature(make_env).parameters
    return {k: json.loads(json.dumps(kwargs.get(k, defaults[k].default), default=str)) for k in _OBS_KWARGS}


def _load_dp3(path: str, env: gym.Env, seed: int, device: str | None) -> LoadedPolicy:
    from demogen_gym.policies.dp3.checkpoint import load_checkpoint

    ckpt = load_checkpoint(path, device=device, env_id=_env_id(env))
    cfg = ckpt.config
    space = env.observation_space
    if (
        not isinstance(space, gym.spaces.Dict)
        or keys.POINT_CLOUD not in space.spaces
        or keys.AGENT_POS not in space.spaces
    ):
        raise PolicySpecError(
            f"{path}: DP3 needs '{keys.POINT_CLOUD}' and '{keys.AGENT_POS}' observations, env has {space}"
        )
    pc_shape = space[keys.POINT_CLOUD].shape
    if pc_shape[-1] != cfg.point_dim or space[keys.AGENT_POS].shape != (cfg.agent_pos_dim,):
        raise PolicySpecError(
            f"{path}: checkpoint expects point_cloud (N, {cfg.point_dim}) and agent_pos ({cfg.agent_pos_dim},), "
            f"the env gives {pc_shape} and {space[keys.AGENT_POS].shape} (see the checkpoint's env_kwargs "
            f"{dict(ckpt.env_kwargs)})"
        )
    trained, evaluated = _obs_settings(ckpt.env_kwargs), _obs_settings(env.spec.kwargs if env.spec is not None else {})
    differ = {k: (trained[k], evaluated[k]) for k in _OBS_KWARGS if trained[k] != evaluated[k]}
    if differ:
        warnings.warn(f"{path}: trained with other observation settings (trained, evaluated): {differ}", stacklevel=3)
    stacked = FrameStackObservation(env, cfg.n_obs_steps, padding_type="reset")
    predictor = ActionChunking(DP3ChunkPredictor(ckpt.policy, seed), cfg.n_action_steps, start=cfg.n_obs_steps - 1)
    return LoadedPolicy(stacked, predictor, "dp3", path)


def _load_sb3(spec: str, env: gym.Env) -> LoadedPolicy:
    parts = spec.split(":", 2)
    if len(parts) != 3 or not parts[1] or not parts[2]:
        raise PolicySpecError(
            f"--policy {spec!r}: a stable-baselines3 model is 'sb3:ALGO:path.zip', e.g. 'sb3:PPO:runs/ppo.zip'"
        )
    _, algo, path = parts
    try:
        import stable_baselines3 as sb3
    except ModuleNotFoundError:
        raise PolicySpecError(
            f"--policy {spec!r}: stable-baselines3 is not installed (pip install demogen-gym[policy])"
        ) from None
    known = sorted(n for n in ("A2C", "DDPG", "DQN", "PPO", "SAC", "TD3") if hasattr(sb3, n))
    if algo not in known:
        raise PolicySpecError(
            f"--policy {spec!r}: unknown stable-baselines3 algorithm {algo!r}; expected one of {known}"
        )
    if not Path(path).is_file():
        raise PolicySpecError(f"--policy {spec!r}: no such model file {path!r}")
    try:
        model = getattr(sb3, algo).load(path, device="cpu")
    except Exception as err:
        raise PolicySpecError(f"--policy {spec!r}: {algo}.load failed ({type(err).__name__}: {err})") from None
    if model.observation_space != env.observation_space:
        flat = FlattenObservation(env)
        # A model trained on the flattened observation runs behind a flattening wrapper.
        if (
            isinstance(model.observation_space, gym.spaces.Box)
            and model.observation_space.shape == flat.observation_space.shape
        ):
            env = flat
        else:
            raise PolicySpecError(
                f"--policy {spec!r}: the model was trained on observations {model.observation_space}, "
                f"but {_env_id(env)!r} gives {env.observation_space} (a model of another task?)"
            )
    if model.action_space.shape != env.action_space.shape:
        raise PolicySpecError(
            f"--policy {spec!r}: the model's actions are {model.action_space}, "
            f"{_env_id(env)!r} expects {env.action_space}"
        )

    def act(obs: Any) -> Any:
        return model.predict(obs, deterministic=True)[0]

    return LoadedPolicy(env, act, "sb3", spec)


def _load_factory(spec: str, env: gym.Env) -> LoadedPolicy:
    module_name, _, name = spec.partition(":")
    if not module_name or not name:
        raise PolicySpecError(f"--policy {spec!r}: expected {POLICY_FORMS}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise PolicySpecError(f"--policy {spec!r}: cannot import module {module_name!r} ({err})") from None
    factory = getattr(module, name, None)
    if not callable(factory):
        raise PolicySpecError(
            f"--policy {spec!r}: module {module_name!r} has no callable {name!r} (factory(env) -> policy)"
        )
    try:
        policy = factory(env)
    except TypeError as err:  # not a factory(env): a function of other arguments (a bug inside it stays a traceback)
        raise PolicySpecError(
            f"--policy {spec!r}: {name}(env) is not a policy factory: {type(err).__name__}: {str(err)[:200]}"
        ) from None
    if not callable(policy):
        raise PolicySpecError(
            f"--policy {spec!r}: {name}(env) returned {type(policy).__name__}, not an obs->action callable"
        )
    return LoadedPolicy(env, policy, "factory", spec)


def load_policy(spec: str, env: gym.Env, seed: int = 0, device: str | None = None) -> LoadedPolicy:
    """Build the policy named by ``spec`` for ``env`` (see the module docstring for the forms).

    Args:
        spec: the ``--policy`` string.
        env: the evaluation env (unwrapped by the stack of ``gym.make`` only).
        seed: seeds stochastic policies (DP3's noise, the random baseline).
        device: torch device for a DP3 checkpoint.

    Raises:
        PolicySpecError: for a string of no known form, a missing file or module, or a
            model whose observations or actions do not fit the env.
        CheckpointError: for a checkpoint that is unreadable or of another task.
    """
    if spec == "expert":
        try:
            return LoadedPolicy(env, make_expert(env), "expert", spec)
        except ValueError as err:
            raise PolicySpecError(f"--policy 'expert': {err}") from None
    if spec == "random":
        return LoadedPolicy(env, random_policy(env, seed), "random", spec)
    if spec.startswith("sb3:"):
        return _load_sb3(spec, env)
    if spec.endswith(".pt"):
        return _load_dp3(spec, env, seed, device)
    if spec.endswith(".zip"):
        raise PolicySpecError(f"--policy {spec!r}: for a stable-baselines3 model write 'sb3:ALGO:{spec}'")
    if ":" in spec:
        return _load_factory(spec, env)
    raise PolicySpecError(f"--policy {spec!r}: expected {POLICY_FORMS}")
