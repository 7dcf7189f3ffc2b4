"""3D Diffusion Policy (Ze et al., 2024): point encoder, FiLM-conditioned temporal U-Net, policy.

Shapes: ``B`` batch, ``To`` observation horizon, ``H`` prediction horizon, ``Ta``
executed actions, ``N`` points, ``Da`` action size. The policy reads a dict of
``point_cloud`` ``(B, To, N, 3|6)`` and ``agent_pos`` ``(B, To, 8)`` in world units,
normalises it with the :class:`Normalizer` stored among its weights, encodes each frame
into a feature (cloud feature + proprio feature), flattens the ``To`` features into the
U-Net's global condition, and denoises an ``(B, H, Da)`` action sequence with DDIM.

The modules follow DP3's code (itself built on diffusion_policy's ``ConditionalUnet1D``)
so that the ``paper`` config is the published architecture.

Example:
    >>> from demogen_gym.policies.dp3 import DP3Policy, get_config
    >>> policy = DP3Policy(get_config("cpu"))
    >>> _ = policy.normalizer.fit({"action": torch.rand(10, 8), "agent_pos": torch.rand(10, 8),
    ...                            "point_cloud": torch.rand(10, 64, 3)})
    >>> out = policy.predict_action({"point_cloud": torch.rand(1, 2, 64, 3), "agent_pos": torch.rand(1, 2, 8)})
    >>> tuple(out["action"].shape), tuple(out["action_pred"].shape)
    ((1, 3, 8), (1, 4, 8))
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn

from demogen_gym.data import keys
from demogen_gym.policies.dp3.configuration_dp3 import DP3Config

__all__ = [
    "PointNetEncoderXYZ",
    "DP3Encoder",
    "SinusoidalPosEmb",
    "ConditionalResidualBlock1D",
    "ConditionalUnet1D",
    "Normalizer",
    "EMAModel",
    "DP3Policy",
    "ACTION",
]

ACTION = "action"
"""Key of the action sequence in batches and in the normaliser."""


# --- observation encoder ---------------------------------------------------------------
class PointNetEncoderXYZ(nn.Module):
    """DP3's point encoder: a per-point MLP, max-pool over points, a projection.

    ``(B, N, C) -> (B, out_channels)``. Each hidden layer is Linear -> LayerNorm -> ReLU;
    the projection is Linear -> LayerNorm.

    Args:
        in_channels: point channels (3 xyz or 6 xyz + rgb).
        out_channels: feature size.
        channels: hidden widths of the per-point MLP.
        use_layernorm: LayerNorm after each hidden layer.
    """

    def __init__(
        self,
        in_channels: int = 3,
        out_channels: int = 64,
        channels: Sequence[int] = (64, 128, 256),
        use_layernorm: bool = True,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_channels
        for c in channels:
            layers += [nn.Linear(width, c), nn.LayerNorm(c) if use_layernorm else nn.Identity(), nn.ReLU()]
            width = c
        self.mlp = nn.Sequential(*layers)
        self.final_projection = nn.Sequential(nn.Linear(width, out_channels), nn.LayerNorm(out_channels))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.final_projection(self.mlp(points).max(dim=1).values)


class DP3Encoder(nn.Module):
    """Per-frame observation feature: point encoder output concatenated with a proprio MLP's.

    ``point_cloud (B, N, C), agent_pos (B, Dp) -> (B, config.obs_feature_dim)``.
    """

    def __init__(self, config: DP3Config) -> None:
        super().__init__()
        self.in_channels = config.encoder_in_channels
        self.point_net = PointNetEncoderXYZ(
            self.in_channels, config.encoder_output_dim, config.encoder_channels, config.encoder_use_layernorm
        )
        layers: list[nn.Module] = []
        width = config.agent_pos_dim
        for i, c in enumerate(config.state_mlp_dims):
            layers.append(nn.Linear(width, c))
            if i < len(config.state_mlp_dims) - 1:
                layers.append(nn.ReLU())
            width = c
        self.state_mlp = nn.Sequential(*layers)
        self.output_dim = config.obs_feature_dim

    def forward(self, point_cloud: torch.Tensor, agent_pos: torch.Tensor) -> torch.Tensor:
        cloud = self.point_net(point_cloud[..., : self.in_channels])
        return torch.cat([cloud, self.state_mlp(agent_pos)], dim=-1)


# --- temporal U-Net ------------------------------------------------------------------
class SinusoidalPosEmb(nn.Module):
    """Transformer-style sinusoidal embedding of the diffusion timestep: ``(B,) -> (B, dim)``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=t.device) * -(math.log(10000) / (half - 1)))
        angles = t.float()[:, None] * freqs[None]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish over ``(B, C, T)``."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int = 8) -> None:
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM between them: ``x * scale(cond) + bias(cond)``, plus a residual.

    ``x (B, in, T), cond (B, cond_dim) -> (B, out, T)``.
    """

    def __init__(
        self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int = 5, n_groups: int = 8
    ) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [
                Conv1dBlock(in_channels, out_channels, kernel_size, n_groups),
                Conv1dBlock(out_channels, out_channels, kernel_size, n_groups),
            ]
        )
        self.out_channels = out_channels
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual_conv = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        scale, bias = self.cond_encoder(cond).unsqueeze(-1).chunk(2, dim=1)
        out = self.blocks[1](scale * out + bias)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """diffusion_policy's 1-D temporal U-Net, every residual block FiLM-conditioned.

    ``sample (B, H, Da), timestep (B,) or scalar, global_cond (B, G) -> (B, H, Da)``. The
    condition of each block is the timestep embedding concatenated with ``global_cond``.
    Each level but the last halves ``H``; ``H`` must be divisible by ``2 ** (levels - 1)``.

    Args:
        input_dim: ``Da``.
        global_cond_dim: ``G`` (``To`` times the per-frame feature size).
        diffusion_step_embed_dim: timestep embedding size.
        down_dims: widths of the levels.
        kernel_size: temporal kernel.
        n_groups: GroupNorm groups.
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        diffusion_step_embed_dim: int = 128,
        down_dims: Sequence[int] = (512, 1024, 2048),
        kernel_size: int = 5,
        n_groups: int = 8,
    ) -> None:
        super().__init__()
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed)
        )
        cond_dim = dsed + global_cond_dim
        dims = [input_dim, *down_dims]
        in_out = list(zip(dims[:-1], dims[1:], strict=True))
        block = lambda i, o: ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)

        self.down_modules = nn.ModuleList()
        for level, (dim_in, dim_out) in enumerate(in_out):
            last = level == len(in_out) - 1
            down = nn.Conv1d(dim_out, dim_out, 3, 2, 1) if not last else nn.Identity()
            self.down_modules.append(nn.ModuleList([block(dim_in, dim_out), block(dim_out, dim_out), down]))
        mid = down_dims[-1]
        self.mid_modules = nn.ModuleList([block(mid, mid), block(mid, mid)])
        self.up_modules = nn.ModuleList()
        # As in diffusion_policy, every up level upsamples and reads the skips of the lower
        # levels; the finest level's skip is not used (its resolution returns via the last upsample).
        for dim_in, dim_out in reversed(in_out[1:]):
            up = nn.ConvTranspose1d(dim_in, dim_in, 4, 2, 1)
            self.up_modules.append(nn.ModuleList([block(2 * dim_out, dim_in), block(dim_in, dim_in), up]))
        start = down_dims[0]
        self.final_conv = nn.Sequential(
            Conv1dBlock(start, start, kernel_size, n_groups), nn.Conv1d(start, input_dim, 1)
        )

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor) -> torch.Tensor:
        x = sample.transpose(1, 2)  # (B, Da, H): convolve over time
        t = torch.as_tensor(timestep, device=sample.device)
        t = t.expand(sample.shape[0]) if t.ndim == 0 else t
        cond = torch.cat([self.diffusion_step_encoder(t), global_cond], dim=-1)
        skips = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for res in self.mid_modules:
            x = res(x, cond)
        for res1, res2, up in self.up_modules:
            x = res2(res1(torch.cat([x, skips.pop()], dim=1), cond), cond)
            x = up(x)
        return self.final_conv(x).transpose(1, 2)


# --- normaliser --------------------------------------------------------------------
class Normalizer(nn.Module):
    """Per-channel affine map of each key's data range to ``[-1, 1]`` (diffusion_policy's ``limits`` mode).

    The statistics live in buffers, so they are saved and loaded with the policy's
    weights. A channel whose range is below ``range_eps`` (e.g. a constant quaternion
    entry) maps to 0 and back to its constant value.

    Channels listed in ``unit_channels`` are left as they are (scale 1, centre 0): values
    that already lie in ``[-1, 1]`` by construction, such as a unit quaternion, whose data
    range can be tiny. Stretching a few degrees of orientation jitter to the whole of
    ``[-1, 1]`` makes a policy read the jitter as its largest input signal.

    Args:
        dims: channels (last axis) of each key, e.g. ``{"action": 8, "agent_pos": 8, "point_cloud": 3}``.
        range_eps: smallest range treated as non-constant.
        unit_channels: per key, channel indices not to rescale.

    Raises:
        ValueError: for a ``unit_channels`` key or index the normaliser does not have.
    """

    def __init__(
        self, dims: Mapping[str, int], range_eps: float = 1e-4, unit_channels: Mapping[str, Sequence[int]] | None = None
    ) -> None:
        super().__init__()
        self.keys = tuple(dims)
        self.range_eps = range_eps
        self.unit_channels = {k: tuple(int(i) for i in v) for k, v in (unit_channels or {}).items()}
        for key, channels in self.unit_channels.items():
            if key not in dims or any(not 0 <= i < dims[key] for i in channels):
                raise ValueError(
                    f"Normalizer: unit_channels {key!r}: {list(channels)} must index the channels of a key "
                    f"in {dict(dims)}"
                )
        for key, dim in dims.items():
            self.register_buffer(f"{key}_scale", torch.ones(dim))
            self.register_buffer(f"{key}_center", torch.zeros(dim))
            self.register_buffer(f"{key}_min", torch.zeros(dim))
            self.register_buffer(f"{key}_max", torch.zeros(dim))
        self.register_buffer("fitted", torch.tensor(False))

    def fit(self, data: Mapping[str, torch.Tensor | NDArray[np.floating]]) -> Normalizer:
        """Set each key's statistics from its data (any leading shape, channels last).

        Raises:
            KeyError: if a key of the normaliser is missing from ``data``.
            ValueError: if a key's channel count differs from the normaliser's.
        """
        for key in self.keys:
            if key not in data:
                raise KeyError(f"Normalizer.fit: no data for key {key!r} (needs {list(self.keys)})")
            x = torch.as_tensor(np.asarray(data[key]) if not torch.is_tensor(data[key]) else data[key])
            dim = getattr(self, f"{key}_scale").shape[0]
            if x.shape[-1] != dim:
                raise ValueError(f"Normalizer.fit: key {key!r} has {x.shape[-1]} channels, expected {dim}")
            x = x.reshape(-1, dim)
            lo, hi = x.min(0).values.double(), x.max(0).values.double()
            span = hi - lo
            constant = span < self.range_eps
            scale = torch.where(constant, torch.ones_like(span), 2.0 / span.clamp_min(self.range_eps))
            center = torch.where(constant, lo, (lo + hi) / 2)
            unit = list(self.unit_channels.get(key, ()))
            scale[unit], center[unit] = 1.0, 0.0
            for name, value in (("scale", scale), ("center", center), ("min", lo), ("max", hi)):
                getattr(self, f"{key}_{name}").copy_(value.float())
        self.fitted.fill_(True)
        return self

    def _check(self, key: str) -> None:
        if not bool(self.fitted):
            raise RuntimeError("Normalizer is not fitted: call fit() on the training data (or load a checkpoint)")
        if key not in self.keys:
            raise KeyError(f"Normalizer has no key {key!r}; keys: {list(self.keys)}")

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        """Map ``x`` (channels last) of ``key`` to the normalised range."""
        self._check(key)
        # Centre first, then scale: exact to float32 rounding even for a narrow range far from 0.
        return (x - getattr(self, f"{key}_center")) * getattr(self, f"{key}_scale")

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize`."""
        self._check(key)
        return x / getattr(self, f"{key}_scale") + getattr(self, f"{key}_center")


# --- EMA -----------------------------------------------------------------------------
class EMAModel:
    """Exponential moving average of a model's weights, with diffusion_policy's warm-up.

    ``decay = clamp(1 - (1 + step / inv_gamma) ** -power, min_decay, max_decay)``, 0 for the
    first ``update_after_step`` steps; buffers (the normaliser's statistics) are copied.

    Not diffusers' ``EMAModel``: DP3 uses diffusion_policy's own, which this is, and diffusers'
    is one step ahead on the same formula (it counts the step before computing the decay)
    and averages parameters only, not the normaliser's buffers.

    Args:
        model: the model being trained; the average starts as a copy of it.
        power: warm-up power (0.75 as DP3: reaches 0.999 after ~10k steps).
        inv_gamma: warm-up scale.
        min_decay: lower clamp.
        max_decay: upper clamp.
        update_after_step: steps at decay 0 (plain copying).
    """

    def __init__(
        self,
        model: nn.Module,
        power: float = 0.75,
        inv_gamma: float = 1.0,
        min_decay: float = 0.0,
        max_decay: float = 0.9999,
        update_after_step: int = 0,
    ) -> None:
        self.averaged_model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.inv_gamma = power, inv_gamma
        self.min_decay, self.max_decay = min_decay, max_decay
        self.update_after_step = update_after_step
        self.optimization_step = 0

    def decay(self, step: int) -> float:
        """Decay used at optimisation step ``step``."""
        step = max(0, step - self.update_after_step - 1)
        if step <= 0:
            return 0.0
        value = 1 - (1 + step / self.inv_gamma) ** -self.power
        return float(min(max(value, self.min_decay), self.max_decay))

    @torch.no_grad()
    def step(self, model: nn.Module) -> None:
        """Fold the current weights of ``model`` into the average."""
        d = self.decay(self.optimization_step)
        for avg, new in zip(self.averaged_model.parameters(), model.parameters(), strict=True):
            avg.mul_(d).add_(new.detach(), alpha=1 - d)
        for avg, new in zip(self.averaged_model.buffers(), model.buffers(), strict=True):
            avg.copy_(new)
        self.optimization_step += 1


# --- policy --------------------------------------------------------------------------
def _randn(shape: Sequence[int], device: torch.device, generator: torch.Generator | None) -> torch.Tensor:
    """Gaussian noise drawn on the generator's device, then moved (a CPU generator drives a GPU model)."""
    where = generator.device if generator is not None else device
    return torch.randn(tuple(shape), device=where, generator=generator).to(device)


class DP3Policy(nn.Module):
    """DP3: encoder + U-Net + normaliser + DDIM scheduler (``diffusers.DDIMScheduler``).

    Args:
        config: all hyperparameters.
    """

    def __init__(self, config: DP3Config) -> None:
        super().__init__()
        self.config = config
        self.encoder = DP3Encoder(config)
        self.unet = ConditionalUnet1D(
            input_dim=config.action_dim,
            global_cond_dim=config.obs_feature_dim * config.n_obs_steps,
            diffusion_step_embed_dim=config.diffusion_step_embed_dim,
            down_dims=config.down_dims,
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
        )
        self.normalizer = Normalizer(
            {ACTION: config.action_dim, keys.AGENT_POS: config.agent_pos_dim, keys.POINT_CLOUD: config.point_dim},
            config.normalizer_range_eps,
            {ACTION: config.unit_channels(ACTION), keys.AGENT_POS: config.unit_channels(keys.AGENT_POS)},
        )
        # diffusers' DDIM, as DP3 uses it; imported here because the import costs ~2 s and
        # only building a policy needs it.
        from diffusers.schedulers.scheduling_ddim import DDIMScheduler

        self.noise_scheduler = DDIMScheduler(
            num_train_timesteps=config.num_train_timesteps,
            beta_schedule=config.beta_schedule,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            prediction_type=config.prediction_type,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
            set_alpha_to_one=config.set_alpha_to_one,
            steps_offset=0,
            timestep_spacing="leading",
        )

    @property
    def device(self) -> torch.device:
        """Where the weights are."""
        return next(self.parameters()).device

    def _check_obs(self, obs: Mapping[str, torch.Tensor]) -> None:
        c = self.config
        for key in (keys.POINT_CLOUD, keys.AGENT_POS):
            if key not in obs:
                raise KeyError(f"DP3Policy: observation needs key {key!r}, got {sorted(obs)}")
        pc, ap = obs[keys.POINT_CLOUD], obs[keys.AGENT_POS]
        if pc.ndim != 4 or pc.shape[1] < c.n_obs_steps or pc.shape[-1] != c.point_dim:
            raise ValueError(
                f"DP3Policy: point_cloud must be (B, To>={c.n_obs_steps}, N, {c.point_dim}), got {tuple(pc.shape)}"
            )
        if ap.ndim != 3 or ap.shape[:2] != pc.shape[:2] or ap.shape[-1] != c.agent_pos_dim:
            raise ValueError(
                f"DP3Policy: agent_pos must be (B, To, {c.agent_pos_dim}) with point_cloud's B and To, "
                f"got {tuple(ap.shape)}"
            )

    def global_condition(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Normalise and encode the first ``To`` frames: ``(B, To, ...) -> (B, To * feature)``."""
        self._check_obs(obs)
        to = self.config.n_obs_steps
        pc = self.normalizer.normalize(keys.POINT_CLOUD, obs[keys.POINT_CLOUD][:, :to])
        ap = self.normalizer.normalize(keys.AGENT_POS, obs[keys.AGENT_POS][:, :to])
        b = pc.shape[0]
        feats = self.encoder(pc.flatten(0, 1), ap.flatten(0, 1))
        return feats.reshape(b, -1)

    def compute_loss(self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """Denoising loss of one batch.

        Args:
            batch: ``point_cloud`` ``(B, To, N, C)``, ``agent_pos`` ``(B, To, 8)``,
                ``action`` ``(B, H, Da)``, all unnormalised.
            generator: source of the noise and timesteps (for reproducible training).

        Returns:
            Scalar MSE between the U-Net output and its target (clean actions for
            ``sample`` prediction, the noise for ``epsilon``).
        """
        c = self.config
        action = batch[ACTION]
        if action.ndim != 3 or action.shape[1:] != (c.horizon, c.action_dim):
            raise ValueError(
                f"DP3Policy: action must be (B, H={c.horizon}, Da={c.action_dim}), got {tuple(action.shape)}"
            )
        cond = self.global_condition(batch)
        trajectory = self.normalizer.normalize(ACTION, action)
        noise = _randn(trajectory.shape, trajectory.device, generator)
        where = generator.device if generator is not None else trajectory.device
        t = torch.randint(0, c.num_train_timesteps, (trajectory.shape[0],), device=where, generator=generator)
        t = t.to(trajectory.device)
        noisy = self.noise_scheduler.add_noise(trajectory, noise, t)
        pred = self.unet(noisy, t, cond)
        target = trajectory if c.prediction_type == "sample" else noise
        return F.mse_loss(pred, target)

    @torch.no_grad()
    def predict_action(
        self, obs_dict: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Sample an action sequence for a batch of observation histories.

        Args:
            obs_dict: ``point_cloud`` ``(B, To, N, C)`` and ``agent_pos`` ``(B, To, 8)``,
                unnormalised world-frame values, oldest frame first (only the first ``To``
                frames are read).
            generator: source of the initial noise; the same generator state gives the same
                actions.

        Returns:
            ``action``: ``(B, Ta, Da)`` the actions to execute now (predicted steps
            ``To - 1 .. To - 2 + Ta``, aligned with the latest frame onwards);
            ``action_pred``: ``(B, H, Da)`` the whole predicted sequence.
        """
        c = self.config
        obs = {k: torch.as_tensor(v, device=self.device, dtype=torch.float32) for k, v in obs_dict.items()}
        cond = self.global_condition(obs)
        b = cond.shape[0]
        x = _randn((b, c.horizon, c.action_dim), self.device, generator)
        scheduler = self.noise_scheduler
        scheduler.set_timesteps(c.num_inference_steps)
        for t in scheduler.timesteps:
            x = scheduler.step(self.unet(x, t, cond), t, x).prev_sample
        action_pred = self.normalizer.unnormalize(ACTION, x)
        start = c.n_obs_steps - 1
        return {"action": action_pred[:, start : start + c.n_action_steps], "action_pred": action_pred}
