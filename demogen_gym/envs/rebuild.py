"""Pickling and copying a simulated env as a fresh env made the same way.

A MuJoCo env cannot be pickled or deep-copied as it is: its model, data and GL context are
ctypes pointers, and each backend simulates with a class built at run time (MetaWorld's or
robosuite's env edited through MjSpec for the task, camera and obstacles), which pickle
cannot look up by name. :class:`RebuildOnPickle` records the constructor's arguments when the
env is created and pickles (and copies) the env as a call to its class with those arguments,
which is what spawn-based vector envs, Ray and Minari need to ship an env to another process.

The copy is a *fresh* env: the simulator state, the episode in progress and the random
generator are not carried; ``env.spec`` is. Reset it (``reset(seed=s)``) before stepping: it
then gives the same observations as the original reset with the same seed.

Example:
    >>> import copy, pickle
    >>> import gymnasium as gym, demogen_gym
    >>> env = gym.make("DemoGen/PickCube-v0")
    >>> clone = pickle.loads(pickle.dumps(env))  # or copy.deepcopy(env)
    >>> a, b = env.reset(seed=3)[0], clone.reset(seed=3)[0]
    >>> bool((a["point_cloud"] == b["point_cloud"]).all())
    True
"""

from __future__ import annotations

from typing import Any

__all__ = ["RebuildOnPickle"]


def _rebuild(cls: type, args: tuple[Any, ...], kwargs: dict[str, Any], spec: Any) -> Any:
    """Make ``cls(*args, **kwargs)`` and give it ``spec`` (what ``gym.make`` had set)."""
    env = cls(*args, **kwargs)
    env.spec = spec
    return env


class RebuildOnPickle:
    """Mixin of an env class: pickle, ``copy.copy`` and ``copy.deepcopy`` rebuild it from its arguments.

    ``__new__`` records the positional and keyword arguments of the construction (so every
    subclass is covered without repeating its signature) and ``__reduce__`` returns the call
    that makes a fresh env with them; the arguments themselves must pickle (a task record,
    a :class:`~demogen_gym.geometry.camera.CameraSpec`, a dataset path, plain values). The class
    must be importable by name, as every env class in this package is.
    """

    _constructor_args: tuple[tuple[Any, ...], dict[str, Any]] = ((), {})

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        env = super().__new__(cls)
        env._constructor_args = (args, dict(kwargs))
        return env

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        args, kwargs = self._constructor_args
        return _rebuild, (type(self), args, kwargs, getattr(self, "spec", None))
