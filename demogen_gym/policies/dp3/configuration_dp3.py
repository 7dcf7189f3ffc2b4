"""Every hyperparameter of 3D Diffusion Policy (DP3) in one frozen dataclass, and named presets.

The ``paper`` preset is DP3's simulation setting as DemoGen (Xue et al., 2025) uses it:
observation horizon 2, prediction horizon 4, 3 executed actions; a FiLM-conditioned 1-D
temporal U-Net of widths 512/1024/2048; DDIM with 100 training and 10 inference steps,
``sample`` prediction and the ``squaredcos_cap_v2`` schedule; the DP3 point encoder
(3 -> 64 -> 128 -> 256 with LayerNorm + ReLU, max-pool, projection to 64); AdamW at
1e-4 with 500 warm-up steps and cosine decay; EMA weights for evaluation. The values
follow DP3's ``dp3.yaml``. The ``cpu`` preset narrows the U-Net, the point MLP and the
batch so that it trains on two CPU cores in minutes.

The action and proprio layouts (:mod:`demogen_gym.data.layout`, set by training from the
dataset) say which channels are quaternions. Normalisation is per part: positions,
grippers and joints map their data range to [-1, 1]; the *proprio* quaternions are left as
they are (``agent_pos_quat_norm="unit"``: an input whose range is a few degrees of wobble
must not become the policy's strongest signal), while the *action* quaternions keep the
range map (``action_quat_norm="range"``): the loss weighs every normalised channel alike,
so a unit-scaled orientation that varies by a few hundredths would be nearly free to get
wrong, and a policy must output the orientation its data commands. Without a layout the
channels are those of ``SINGLE_ARM`` (quaternion at 3:7).

Example:
    >>> cfg = get_config("cpu", batch_size=16)
    >>> cfg.down_dims, cfg.batch_size, cfg.n_action_steps
    ((64, 128, 256), 16, 3)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from demogen_gym.data.layout import SINGLE_ARM, Layout
from demogen_gym.exceptions import LayoutError
from demogen_gym.geometry.pose import ACTION_DIM, AGENT_POS_DIM, QUAT

__all__ = ["DP3Config", "CONFIGS", "get_config"]

_PREDICTION_TYPES = ("sample", "epsilon")
_BETA_SCHEDULES = ("squaredcos_cap_v2", "linear")
_LR_SCHEDULES = ("cosine", "constant")
_QUAT_NORMS = ("unit", "range")
_LATER_FIELDS = ("action_quat_norm", "action_layout", "agent_pos_layout")


_MAX_SIZE = 2**16
"""The largest width, length, count or batch a DP3Config takes: a network or a batch of clouds past it does
not fit in memory (a batch of 2**16 clouds of 1,024 points is 0.8 GB), so a larger value is a typo."""
_MAX_STEP_COUNT = 2**31 - 1
"""The largest step count (warm-up, EMA start): counted in optimiser steps, bounded as a command's integers."""
_STEP_COUNTS = ("lr_warmup_steps", "ema_update_after_step")
_POSITIVE = (
    "lr",
    "adam_eps",
    "beta_start",
    "beta_end",
    "clip_sample_range",
    "ema_inv_gamma",
    "normalizer_range_eps",
    "point_dim",
    "encoder_output_dim",
    "kernel_size",
    "n_groups",
    "diffusion_step_embed_dim",
    "num_train_timesteps",
    "num_inference_steps",
)
"""DP3Config fields that must be > 0."""
_NON_NEGATIVE = ("weight_decay", "lr_warmup_steps", "ema_power", "ema_update_after_step")
"""DP3Config fields that must be >= 0."""


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class DP3Config:
    """DP3's architecture, diffusion and optimisation settings.

    Attributes:
        n_obs_steps: observation horizon ``To`` (frames the policy conditions on).
        horizon: prediction horizon ``H`` (actions the U-Net denoises per sample).
        n_action_steps: execution horizon ``Ta`` (actions run before re-planning); the
            executed actions are ``H[To - 1 : To - 1 + Ta]``, those aligned with the
            current and future frames.
        action_dim: ``Da``.
        agent_pos_dim: proprio size.
        point_dim: channels per point stored in the data (3 xyz, 6 xyz + rgb).
        use_pc_color: feed rgb to the encoder too (DP3 default: xyz only).
        encoder_channels: widths of the per-point MLP.
        encoder_use_layernorm: LayerNorm after each per-point layer.
        encoder_output_dim: size of the projected cloud feature.
        state_mlp_dims: hidden and output widths of the proprio MLP.
        down_dims: U-Net level widths.
        kernel_size: temporal convolution kernel.
        n_groups: GroupNorm groups.
        diffusion_step_embed_dim: size of the diffusion-timestep embedding.
        num_train_timesteps: diffusion steps in training.
        num_inference_steps: DDIM steps at inference.
        beta_schedule: ``squaredcos_cap_v2`` or ``linear``.
        beta_start: first beta of the ``linear`` schedule.
        beta_end: last beta of the ``linear`` schedule.
        prediction_type: what the U-Net outputs: ``sample`` (clean actions) or ``epsilon``.
        clip_sample: clamp the predicted clean sample to ``[-clip_sample_range, clip_sample_range]``.
        clip_sample_range: the clamp bound (normalised actions lie in [-1, 1]).
        set_alpha_to_one: use alpha_bar = 1 past the last DDIM step (a noise-free output).
        batch_size: training batch.
        lr: AdamW learning rate.
        betas: AdamW betas.
        adam_eps: AdamW epsilon.
        weight_decay: AdamW weight decay.
        lr_scheduler: ``cosine`` (linear warm-up, then half-cosine to 0) or ``constant``.
        lr_warmup_steps: warm-up length in optimiser steps.
        grad_clip_norm: clip gradients to this norm; ``None`` does not (as DP3).
        use_ema: keep EMA weights (used for evaluation and saved).
        ema_power: EMA warm-up power: decay = 1 - (1 + step / inv_gamma) ** -power.
        ema_inv_gamma: EMA warm-up scale.
        ema_min_decay: lower clamp of the decay.
        ema_max_decay: upper clamp of the decay.
        ema_update_after_step: steps before the EMA starts averaging.
        normalizer_range_eps: a data range below this counts as constant (maps to 0).
        agent_pos_quat_norm: how the proprio quaternion is normalised: ``unit`` leaves it as
            it is (a unit quaternion already lies in [-1, 1]), ``range`` maps each channel's
            data range to [-1, 1] like every other channel (diffusion_policy's ``limits``).
            With a near-constant commanded orientation the range is a few degrees of the arm's
            wobble, which ``range`` stretches into the policy's strongest input; the wobble of
            a generated demo is the source's, not the arm's, so a policy trained on it is
            thrown off by the real one (``benchmarks/RESULTS.md``, StackCube).
        action_quat_norm: the same choice for the action quaternions; ``range`` (the
            default, see the module docstring) or ``unit``.
        action_layout: the parts of ``action_dim`` (None: ``SINGLE_ARM``'s channels).
        agent_pos_layout: the parts of ``agent_pos_dim`` (None: ``SINGLE_ARM``'s channels).
    """

    # --- horizons -----------------------------------------------------------------
    n_obs_steps: int = 2
    horizon: int = 4
    n_action_steps: int = 3
    # --- data shapes --------------------------------------------------------------
    action_dim: int = ACTION_DIM
    agent_pos_dim: int = AGENT_POS_DIM
    point_dim: int = 3
    use_pc_color: bool = False
    # --- observation encoder ------------------------------------------------------
    encoder_channels: tuple[int, ...] = (64, 128, 256)
    encoder_use_layernorm: bool = True
    encoder_output_dim: int = 64
    state_mlp_dims: tuple[int, ...] = (64, 64)
    # --- U-Net --------------------------------------------------------------------
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    # --- diffusion ----------------------------------------------------------------
    num_train_timesteps: int = 100
    num_inference_steps: int = 10
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 1e-4
    beta_end: float = 0.02
    prediction_type: str = "sample"
    clip_sample: bool = True
    clip_sample_range: float = 1.0
    set_alpha_to_one: bool = True
    # --- optimisation -------------------------------------------------------------
    batch_size: int = 128
    lr: float = 1e-4
    betas: tuple[float, float] = (0.95, 0.999)
    adam_eps: float = 1e-8
    weight_decay: float = 1e-6
    lr_scheduler: str = "cosine"
    lr_warmup_steps: int = 500
    grad_clip_norm: float | None = None
    # --- EMA ----------------------------------------------------------------------
    use_ema: bool = True
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_min_decay: float = 0.0
    ema_max_decay: float = 0.9999
    ema_update_after_step: int = 0
    # --- normaliser ---------------------------------------------------------------
    normalizer_range_eps: float = 1e-4
    agent_pos_quat_norm: str = "unit"
    action_quat_norm: str = "range"
    # --- layouts ------------------------------------------------------------------
    action_layout: Layout | None = None
    agent_pos_layout: Layout | None = None

    def __post_init__(self) -> None:
        self._check_values()
        for name, dim_name in (("action_layout", "action_dim"), ("agent_pos_layout", "agent_pos_dim")):
            layout = getattr(self, name)
            if isinstance(layout, Mapping):  # from a JSON config
                try:
                    object.__setattr__(self, name, layout := Layout.from_dict(layout))
                except LayoutError as err:
                    raise ValueError(f"DP3Config.{name}: {err}") from None
            if layout is not None and not isinstance(layout, Layout):
                raise ValueError(f"DP3Config.{name} must be a Layout, its dict or None, got {layout!r}")
            if layout is not None and layout.dim != getattr(self, dim_name):
                raise ValueError(
                    f"DP3Config.{name} {layout.name!r} has {layout.dim} entries, "
                    f"but {dim_name}={getattr(self, dim_name)}"
                )
        for name in ("n_obs_steps", "horizon", "n_action_steps", "action_dim", "agent_pos_dim", "batch_size"):
            if getattr(self, name) <= 0:
                raise ValueError(f"DP3Config.{name} must be positive, got {getattr(self, name)}")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError(
                f"DP3Config: the executed actions [n_obs_steps - 1, n_obs_steps - 1 + n_action_steps) = "
                f"[{self.n_obs_steps - 1}, {self.n_obs_steps - 1 + self.n_action_steps}) "
                f"must fit in horizon={self.horizon}"
            )
        # Each U-Net level but the last halves the temporal length.
        factor = 2 ** (len(self.down_dims) - 1)
        if not self.down_dims or self.horizon % factor:
            raise ValueError(
                f"DP3Config: horizon={self.horizon} must be divisible by 2 ** (len(down_dims) - 1) = {factor} "
                f"(down_dims={self.down_dims})"
            )
        bad = [d for d in (*self.down_dims, self.kernel_size) if d <= 0]
        if bad or any(d % self.n_groups for d in self.down_dims):
            raise ValueError(
                f"DP3Config: every down_dims entry must be a positive multiple of n_groups={self.n_groups}, "
                f"got {self.down_dims}"
            )
        if self.point_dim not in (3, 6):
            raise ValueError(f"DP3Config.point_dim must be 3 (xyz) or 6 (xyz + rgb), got {self.point_dim}")
        if self.use_pc_color and self.point_dim != 6:
            raise ValueError("DP3Config.use_pc_color needs point_dim=6 (xyz + rgb clouds)")
        if not self.encoder_channels or not self.state_mlp_dims:
            raise ValueError("DP3Config: encoder_channels and state_mlp_dims need at least one width each")
        if self.prediction_type not in _PREDICTION_TYPES:
            raise ValueError(
                f"DP3Config.prediction_type must be one of {_PREDICTION_TYPES}, got {self.prediction_type!r}"
            )
        if self.beta_schedule not in _BETA_SCHEDULES:
            raise ValueError(f"DP3Config.beta_schedule must be one of {_BETA_SCHEDULES}, got {self.beta_schedule!r}")
        if self.lr_scheduler not in _LR_SCHEDULES:
            raise ValueError(f"DP3Config.lr_scheduler must be one of {_LR_SCHEDULES}, got {self.lr_scheduler!r}")
        for name in ("agent_pos_quat_norm", "action_quat_norm"):
            if getattr(self, name) not in _QUAT_NORMS:
                raise ValueError(f"DP3Config.{name} must be one of {_QUAT_NORMS}, got {getattr(self, name)!r}")
        if self.agent_pos_quat_norm == "unit" and self.agent_pos_layout is None and self.agent_pos_dim < 7:
            raise ValueError(
                f"DP3Config: agent_pos_quat_norm='unit' keeps proprio channels 3:7 (the EE quaternion) unscaled, "
                f"but agent_pos_dim={self.agent_pos_dim} has none; use agent_pos_quat_norm='range'"
            )
        if not 0 < self.num_inference_steps <= self.num_train_timesteps:
            raise ValueError(
                f"DP3Config: num_inference_steps={self.num_inference_steps} must be in "
                f"[1, num_train_timesteps={self.num_train_timesteps}]"
            )

    def unit_channels(self, which: str) -> tuple[int, ...]:
        """Channels of ``"action"`` or ``"agent_pos"`` left unscaled by the normaliser (its unit quaternions)."""
        norm = self.action_quat_norm if which == "action" else self.agent_pos_quat_norm
        if norm != "unit":
            return ()
        layout = self.action_layout if which == "action" else self.agent_pos_layout
        if layout is None:
            return tuple(range(QUAT.start, QUAT.stop))
        return tuple(int(i) for i in layout.quaternion_columns)

    @property
    def layouts(self) -> tuple[Layout, Layout]:
        """The action and proprio layouts, ``SINGLE_ARM`` where none is set."""
        return self.action_layout or SINGLE_ARM, self.agent_pos_layout or SINGLE_ARM

    @property
    def encoder_in_channels(self) -> int:
        """Point channels the encoder reads."""
        return 6 if self.use_pc_color else 3

    @property
    def obs_feature_dim(self) -> int:
        """Per-frame observation feature: cloud feature + proprio feature."""
        return self.encoder_output_dim + self.state_mlp_dims[-1]

    def _check_values(self) -> None:
        """Each field of the type its default has, finite, and in its range: one line naming the field.

        A value from ``--set`` or a config file that is not one (``lr=abc``, ``lr=-1``, ``lr=nan``)
        must stop here, before a run folder or an optimiser is made.
        """
        for f in dataclasses.fields(self):
            value, default = getattr(self, f.name), f.default
            if default is None or f.name in _LATER_FIELDS:  # optional fields, layouts: checked where used
                if f.name == "grad_clip_norm" and value is not None and not (_is_real(value) and value > 0):
                    raise ValueError(f"DP3Config.grad_clip_norm must be a positive number or None, got {value!r}")
                continue
            if isinstance(default, bool):
                ok = isinstance(value, bool)
                kind = "true or false"
            elif isinstance(default, int):
                ok = isinstance(value, int) and not isinstance(value, bool)
                kind = "an integer"
            elif isinstance(default, float):
                ok = _is_real(value)
                kind = "a finite number"
            elif isinstance(default, str):
                ok = isinstance(value, str)
                kind = "a string"
            elif isinstance(default, tuple):
                ok = isinstance(value, (tuple, list)) and all(_is_real(v) for v in value)
                kind = "a list of numbers"
                if ok and isinstance(default[0], int):
                    ok = all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value) and len(value)
                    kind = "a non-empty list of positive integers"
            else:  # pragma: no cover - every field's default is one of the above
                continue
            if not ok:
                raise ValueError(f"DP3Config.{f.name} must be {kind}, got {value!r}")
            limit = _MAX_STEP_COUNT if f.name in _STEP_COUNTS else _MAX_SIZE
            if isinstance(default, int) and not isinstance(default, bool) and value > limit:
                raise ValueError(f"DP3Config.{f.name} must be at most {limit}, got {value!r}")
            if isinstance(default, tuple) and isinstance(default[0], int) and max(value) > _MAX_SIZE:
                raise ValueError(f"DP3Config.{f.name} entries must be at most {_MAX_SIZE}, got {list(value)!r}")
        for name in _POSITIVE:
            if not getattr(self, name) > 0:
                raise ValueError(f"DP3Config.{name} must be positive, got {getattr(self, name)!r}")
        for name in _NON_NEGATIVE:
            if not getattr(self, name) >= 0:
                raise ValueError(f"DP3Config.{name} must be non-negative, got {getattr(self, name)!r}")
        for name in ("ema_min_decay", "ema_max_decay"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"DP3Config.{name} must lie in [0, 1], got {getattr(self, name)!r}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"DP3Config.betas must be two numbers in [0, 1), got {self.betas!r}")

    def replace(self, **overrides: Any) -> DP3Config:
        """A copy with some fields changed (validated again).

        Raises:
            ValueError: for a name that is not a field.
        """
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(
                f"unknown DP3Config fields {unknown}; fields: {[f.name for f in dataclasses.fields(self)]}"
            )
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (tuples become lists, layouts their dicts).

        The fields added with layouts are left out while they hold their defaults, so that the
        dict of a config that does not use them (a resumed run's key, a checkpoint) is the
        same as before they existed.
        """
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in _LATER_FIELDS and v == f.default:
                continue
            out[f.name] = v.to_dict() if isinstance(v, Layout) else list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> DP3Config:
        """Inverse of :meth:`to_dict` (lists become tuples); unknown keys are an error."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - fields)
        if unknown:
            raise ValueError(f"unknown DP3Config fields {unknown}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


CONFIGS: dict[str, DP3Config] = {
    "paper": DP3Config(),
    # A narrow U-Net (5 M instead of 255 M weights), a narrower point MLP and a smaller batch:
    # the point MLP over B x To x 512 points dominates a CPU step, so it is halved too.
    "cpu": DP3Config(
        down_dims=(64, 128, 256), diffusion_step_embed_dim=64, encoder_channels=(32, 64, 128), batch_size=32
    ),
}
"""Named presets: ``paper`` (DP3's simulation setting) and ``cpu`` (small, for two cores)."""


def get_config(name: str, **overrides: Any) -> DP3Config:
    """The preset ``name`` with ``overrides`` applied.

    Raises:
        ValueError: for an unknown preset or field.
    """
    if name not in CONFIGS:
        raise ValueError(f"unknown DP3 config {name!r}; presets: {sorted(CONFIGS)}")
    return CONFIGS[name].replace(**overrides) if overrides else CONFIGS[name]
