"""3D Diffusion Policy (DP3, Ze et al., 2024) in torch: config, model; DDIM from diffusers, as DP3.

Training is :mod:`demogen_gym.learning.training`, evaluation in the Gym loop :mod:`demogen_gym.learning.evaluation`.
"""

from __future__ import annotations

from typing import Any

from demogen_gym.policies.dp3.configuration_dp3 import CONFIGS, DP3Config, get_config
from demogen_gym.policies.dp3.modeling_dp3 import (
    ACTION,
    ConditionalUnet1D,
    DP3Encoder,
    DP3Policy,
    EMAModel,
    Normalizer,
    PointNetEncoderXYZ,
)

__all__ = [
    "ACTION",
    "CONFIGS",
    "ConditionalUnet1D",
    "DDIMScheduler",
    "DP3Config",
    "DP3Encoder",
    "DP3Policy",
    "EMAModel",
    "Normalizer",
    "PointNetEncoderXYZ",
    "get_config",
]


def __getattr__(name: str) -> Any:
    """``DDIMScheduler`` is diffusers' (what the policy uses), imported on first use (~2 s)."""
    if name == "DDIMScheduler":
        from diffusers.schedulers.scheduling_ddim import DDIMScheduler

        return DDIMScheduler
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
