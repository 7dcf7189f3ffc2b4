"""Layer 3, learned policies: DP3 and the ``--policy`` loaders.

DP3 (:mod:`.dp3`) and the loaders that turn any ``--policy`` string (a checkpoint, a
``module:factory``, a stable-baselines3 model, ``expert``, ``random``) into an ``obs -> action``
callable (:mod:`.loading`).

The scripted experts moved to :mod:`demogen_gym.experts`; their names are still found here
(``from demogen_gym.policies import make_expert``) with a one-time :class:`DeprecationWarning`.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any

_MOVED_TO_EXPERTS = ("EXPERTS", "make_expert", "ScriptedExpert")


def __getattr__(name: str) -> Any:
    if name in _MOVED_TO_EXPERTS:
        warnings.warn(
            f"demogen_gym.policies.{name} moved to demogen_gym.experts.{name}", DeprecationWarning, stacklevel=2
        )
        value = getattr(importlib.import_module("demogen_gym.experts"), name)
        globals()[name] = value  # warn once
        return value
    raise AttributeError(f"module 'demogen_gym.policies' has no attribute {name!r}")
