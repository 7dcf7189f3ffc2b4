"""3D Diffusion Policy (DP3, Ze et al., 2024) in torch: config, model, DDIM scheduler.

Training is :mod:`demogen_gym.training`, evaluation in the Gym loop :mod:`demogen_gym.evaluation`.
"""

from __future__ import annotations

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
from demogen_gym.policies.dp3.scheduling_ddim import DDIMScheduler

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
