"""demogen-gym: DemoGen as Gymnasium environment wrappers plus a data-generation layer.

Importing the package registers the ``DemoGen/*`` environment ids with Gymnasium.
"""

from __future__ import annotations

__version__ = "0.1.0"

from demogen_gym.envs.registration import register_envs

register_envs()
