"""DP3 checkpoint IO, owned by the policy: what training writes and evaluation reads.

A checkpoint is one ``torch.save`` file holding the config, the weights (the normaliser's
statistics are among them), the task and free-form metadata. A checkpoint written during
training also holds a ``training_state`` entry (raw weights, optimiser, EMA, LR scheduler,
step, RNG states), from which :mod:`demogen_gym.learning.training` resumes; readers that only
evaluate ignore it, and checkpoints without it (older ones, final ones) load as before.

Example:
    >>> from demogen_gym.policies.dp3.checkpoint import load_checkpoint
    >>> ckpt = load_checkpoint("runs/pick_cube/ckpt.pt", device="cpu")  # doctest: +SKIP
    >>> ckpt.policy.predict_action(obs)  # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from demogen_gym import __version__
from demogen_gym.exceptions import CheckpointError
from demogen_gym.policies.dp3.configuration_dp3 import DP3Config
from demogen_gym.policies.dp3.modeling_dp3 import DP3Policy, EMAModel

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "CheckpointError",
    "LoadedCheckpoint",
    "load_checkpoint",
    "load_training_state",
    "resolve_device",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "demogen_gym.dp3"
"""Value of a checkpoint's ``format`` entry."""
# Still 1: ``training_state`` is an optional addition that version-1 readers ignore, so
# bumping the version would only make older code refuse checkpoints it can evaluate.
CHECKPOINT_VERSION = 1
_CHECKPOINT_KEYS = ("format", "format_version", "config", "state_dict", "env_id")


def resolve_device(device: str | torch.device | None = None) -> torch.device:
    """``device`` if given, else CUDA when available, else CPU."""
    if device is not None:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A checkpoint read back.

    Attributes:
        policy: the DP3 policy (EMA weights when saved and asked for), in eval mode.
        config: its configuration.
        env_id: the task of the training data.
        env_kwargs: ``gym.make`` keyword arguments of the training data.
        meta: everything else stored (datasets, steps, pairs, seed, versions).
    """

    policy: DP3Policy
    config: DP3Config
    env_id: str
    env_kwargs: Mapping[str, Any]
    meta: Mapping[str, Any]


def _cpu(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def save_checkpoint(
    path: str | Path,
    policy: DP3Policy,
    env_id: str,
    env_kwargs: Mapping[str, Any] | None = None,
    ema: EMAModel | None = None,
    include_raw: bool = False,
    training_state: Mapping[str, Any] | None = None,
    **meta: Any,
) -> Path:
    """Write a checkpoint: config, weights (the normaliser is among them), the task.

    With ``ema`` the stored weights are the EMA ones (what DP3 evaluates); the raw weights
    are added only with ``include_raw``, since they double the file (2 GB for ``paper``).
    The file is written next to ``path`` and renamed over it, so a crash never leaves a
    half-written checkpoint. ``meta`` values must be plain (str, numbers, lists, dicts).

    Args:
        path: the ``.pt`` file to write.
        policy: the policy being saved (its raw weights).
        env_id: the task of the training data.
        env_kwargs: ``gym.make`` keyword arguments of the training data.
        ema: the EMA of the weights, stored as the weights when given.
        include_raw: also store the raw weights when ``ema`` is given.
        training_state: what resuming needs (see :mod:`demogen_gym.learning.training`); tensors,
            plain values and containers of them only (the file is read with
            ``weights_only=True``).
        **meta: plain metadata.

    Returns:
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "config": policy.config.to_dict(),
        "state_dict": _cpu(policy if ema is None else ema.averaged_model),
        "weights": "raw" if ema is None else "ema",
        "raw_state_dict": _cpu(policy) if ema is not None and include_raw else None,
        "env_id": env_id,
        "env_kwargs": dict(env_kwargs or {}),
        "meta": {"demogen_gym_version": __version__, "torch_version": str(torch.__version__), **meta},
    }
    if training_state is not None:
        payload["training_state"] = dict(training_state)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def _read(path: Path) -> Mapping[str, Any]:
    """The checkpoint's payload, format and version checked."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(f"{path}: not a readable torch checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(payload, Mapping) or payload.get("format") != CHECKPOINT_FORMAT:
        found = sorted(payload) if isinstance(payload, Mapping) else type(payload).__name__
        raise CheckpointError(
            f"{path}: not a demogen-gym DP3 checkpoint: expected a dict with format={CHECKPOINT_FORMAT!r} "
            f"and keys {list(_CHECKPOINT_KEYS)}, found {found}"
        )
    missing = [k for k in _CHECKPOINT_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks keys {missing}")
    if payload["format_version"] > CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {payload['format_version']} is newer than "
            f"this code's {CHECKPOINT_VERSION}"
        )
    return payload


def load_checkpoint(
    path: str | Path, device: str | torch.device | None = None, use_ema: bool = True, env_id: str | None = None
) -> LoadedCheckpoint:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Args:
        path: the ``.pt`` file.
        device: where to put the policy (CUDA when available by default).
        use_ema: load the EMA weights when the checkpoint has them; False asks for the raw
            weights (stored only with ``include_raw``).
        env_id: if given, the task the checkpoint must have been trained on.

    Raises:
        CheckpointError: the file is missing or unreadable, is not a DP3 checkpoint of
            this package, or was trained on another task than ``env_id``.
    """
    path = Path(path)
    payload = _read(path)
    if env_id is not None and payload["env_id"] != env_id:
        raise CheckpointError(f"{path}: checkpoint was trained on {payload['env_id']!r}, but the task is {env_id!r}")
    try:
        # Checkpoints from before the field existed min-max-normalised the proprio quaternion.
        config = DP3Config.from_dict({"agent_pos_quat_norm": "range", **payload["config"]})
        policy = DP3Policy(config)
        weights = payload["state_dict"]
        if not use_ema and payload.get("weights") == "ema":
            weights = payload.get("raw_state_dict")
            if weights is None:
                raise CheckpointError(f"{path}: checkpoint holds only EMA weights (save with include_raw=True)")
        policy.load_state_dict(weights)
    except (TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{path}: weights do not match the stored config ({err})") from None
    if not bool(policy.normalizer.fitted):
        raise CheckpointError(f"{path}: checkpoint has no fitted normaliser")
    policy.to(resolve_device(device)).eval()
    return LoadedCheckpoint(
        policy, config, str(payload["env_id"]), dict(payload["env_kwargs"]), dict(payload.get("meta", {}))
    )


def load_training_state(path: str | Path) -> dict[str, Any] | None:
    """The ``training_state`` entry of a checkpoint, or None when it has none (a final or old checkpoint).

    Raises:
        CheckpointError: the file is missing, unreadable or not a DP3 checkpoint.
    """
    state = _read(Path(path)).get("training_state")
    return None if state is None else dict(state)
