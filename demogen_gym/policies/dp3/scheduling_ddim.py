"""DDIM noise scheduler (Song et al., 2021), deterministic (eta = 0), as DP3 uses it.

A small stand-in for ``diffusers.DDIMScheduler`` with the same interface and numbers for
the options DP3 uses (``leading`` timestep spacing, ``steps_offset=0``, no thresholding):
``add_noise`` for training, ``set_timesteps`` + ``step(...).prev_sample`` for sampling.
It exists because diffusers brings ten more packages (the Hugging Face Hub client with
its HTTP stack and the hf-xet binary) and a multi-second import for these ~100 lines.

Example:
    >>> s = DDIMScheduler(num_train_timesteps=100)
    >>> s.set_timesteps(10)
    >>> s.timesteps.tolist()
    [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["DDIMScheduler", "DDIMStepOutput", "betas_for_alpha_bar"]


def betas_for_alpha_bar(num_timesteps: int, max_beta: float = 0.999) -> torch.Tensor:
    """The cosine schedule of Nichol & Dhariwal (2021) (``squaredcos_cap_v2``), betas capped at ``max_beta``."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [
        min(1 - alpha_bar((i + 1) / num_timesteps) / alpha_bar(i / num_timesteps), max_beta)
        for i in range(num_timesteps)
    ]
    return torch.tensor(betas, dtype=torch.float32)


@dataclass(frozen=True)
class DDIMStepOutput:
    """Result of :meth:`DDIMScheduler.step`.

    Attributes:
        prev_sample: the sample at the previous (less noisy) timestep.
        pred_original_sample: the predicted clean sample (after clipping).
    """

    prev_sample: torch.Tensor
    pred_original_sample: torch.Tensor


class DDIMScheduler:
    """Forward noising and deterministic DDIM sampling over ``num_train_timesteps`` steps.

    Args:
        num_train_timesteps: diffusion steps the model is trained on.
        beta_schedule: ``squaredcos_cap_v2`` or ``linear``.
        beta_start: first beta (``linear``).
        beta_end: last beta (``linear``).
        prediction_type: ``sample`` (model outputs x0) or ``epsilon`` (model outputs the noise).
        clip_sample: clamp predicted x0 to ``[-clip_sample_range, clip_sample_range]``.
        clip_sample_range: the clamp bound.
        set_alpha_to_one: alpha_bar past the last step is 1 (else alpha_bar[0]).
    """

    def __init__(
        self,
        num_train_timesteps: int = 100,
        beta_schedule: str = "squaredcos_cap_v2",
        beta_start: float = 1e-4,
        beta_end: float = 0.02,
        prediction_type: str = "sample",
        clip_sample: bool = True,
        clip_sample_range: float = 1.0,
        set_alpha_to_one: bool = True,
    ) -> None:
        if beta_schedule == "squaredcos_cap_v2":
            self.betas = betas_for_alpha_bar(num_train_timesteps)
        elif beta_schedule == "linear":
            self.betas = torch.linspace(beta_start, beta_end, num_train_timesteps, dtype=torch.float32)
        else:
            raise ValueError(f"beta_schedule must be 'squaredcos_cap_v2' or 'linear', got {beta_schedule!r}")
        if prediction_type not in ("sample", "epsilon"):
            raise ValueError(f"prediction_type must be 'sample' or 'epsilon', got {prediction_type!r}")
        self.num_train_timesteps = num_train_timesteps
        self.prediction_type = prediction_type
        self.clip_sample = clip_sample
        self.clip_sample_range = clip_sample_range
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        self.final_alpha_cumprod = torch.tensor(1.0) if set_alpha_to_one else self.alphas_cumprod[0]
        self.num_inference_steps: int | None = None
        self.timesteps = torch.arange(num_train_timesteps - 1, -1, -1, dtype=torch.int64)

    def set_timesteps(self, num_inference_steps: int, device: torch.device | str | None = None) -> None:
        """Choose the sampling timesteps: ``leading`` spacing, ``k * (T // n)`` for k = n-1 .. 0."""
        if not 0 < num_inference_steps <= self.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps must be in [1, {self.num_train_timesteps}], got {num_inference_steps}"
            )
        self.num_inference_steps = num_inference_steps
        ratio = self.num_train_timesteps // num_inference_steps
        self.timesteps = (torch.arange(num_inference_steps - 1, -1, -1, dtype=torch.int64) * ratio).to(device)

    def add_noise(self, original: torch.Tensor, noise: torch.Tensor, timesteps: torch.Tensor) -> torch.Tensor:
        """``sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) noise``, per batch element's ``t``."""
        ac = self.alphas_cumprod.to(device=original.device, dtype=original.dtype)[timesteps.to(original.device)]
        shape = (-1,) + (1,) * (original.ndim - 1)
        return ac.sqrt().reshape(shape) * original + (1 - ac).sqrt().reshape(shape) * noise

    def step(self, model_output: torch.Tensor, timestep: int | torch.Tensor, sample: torch.Tensor) -> DDIMStepOutput:
        """One deterministic DDIM update from ``timestep`` to the previous sampling timestep.

        Raises:
            RuntimeError: if :meth:`set_timesteps` was not called.
        """
        if self.num_inference_steps is None:
            raise RuntimeError("call set_timesteps() before step()")
        t = int(timestep)
        prev_t = t - self.num_train_timesteps // self.num_inference_steps
        alpha_t = self.alphas_cumprod[t]
        alpha_prev = self.alphas_cumprod[prev_t] if prev_t >= 0 else self.final_alpha_cumprod
        beta_t = 1 - alpha_t
        if self.prediction_type == "epsilon":
            x0 = (sample - beta_t.sqrt() * model_output) / alpha_t.sqrt()
            eps = model_output
        else:
            x0 = model_output
            eps = (sample - alpha_t.sqrt() * x0) / beta_t.sqrt()
        # As diffusers: the noise direction comes from the unclipped prediction.
        if self.clip_sample:
            x0 = x0.clamp(-self.clip_sample_range, self.clip_sample_range)
        prev = alpha_prev.sqrt() * x0 + (1 - alpha_prev).sqrt() * eps
        return DDIMStepOutput(prev_sample=prev, pred_original_sample=x0)
