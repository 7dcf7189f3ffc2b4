"""demogen-gym: DemoGen as Gymnasium environment wrappers plus a data-generation layer.

Importing the package registers the ``DemoGen/*`` environment ids with Gymnasium.
"""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when first imported; headless EGL (software llvmpipe on a
# CPU machine) is the one that works everywhere here. A user's own choice wins.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

from demogen_gym.envs.registration import register_envs  # noqa: E402

register_envs()
