"""Training DP3 on demonstration datasets, and its checkpoints.

The training data are windows of ``H`` consecutive steps cut from every episode, padded
at the episode edges as diffusion_policy's ``SequenceSampler`` does: a window may start
up to ``To - 1`` steps before the first step and end up to ``Ta - 1`` steps after the last,
and the missing rows repeat the first (or last) step. Each window is one *obs-action
pair*: the first ``To`` observations and the ``H`` actions. The training budget counts
these pairs (steps = pairs / batch size), so runs on datasets of different sizes see the
same amount of data, the way DemoGen compares policies.

A run saves ``ckpt.pt`` every tenth of its steps (``checkpoint_every_pairs``) with the
training state (raw weights, optimiser, EMA, LR scheduler, step, every RNG, the window
order), so a run started again with the same arguments on the same folder resumes from
its last checkpoint and ends with the weights an uninterrupted run ends with. With
``val_fraction`` whole episodes are held out (chosen by the seed) and their loss is logged.
Checkpoint IO itself is the policy's: :mod:`demogen_gym.policies.dp3.checkpoint`.

Example:
    >>> from demogen_gym.learning.training import train
    >>> result = train(["data/generated/pick_cube.zarr"], "runs/pick_cube", "cpu", 200_000)  # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import json
import math
import random
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from tqdm import tqdm

from demogen_gym.data import keys
from demogen_gym.data.dataset import DemoDataset, load_dataset
from demogen_gym.data.safe_io import OutputLock, refuse_self_overwrite, write_text_atomic
from demogen_gym.exceptions import CheckpointError, DatasetError
from demogen_gym.policies.dp3 import ACTION, DP3Config, DP3Policy, EMAModel, get_config

# Checkpoint IO lives with the policy; these names stay importable from here (benchmarks/obs_gap.py, tests).
from demogen_gym.policies.dp3.checkpoint import (
    CHECKPOINT_FORMAT,
    LoadedCheckpoint,
    load_checkpoint,
    load_training_state,
    resolve_device,
    save_checkpoint,
)

TRAINING_VERSION = 1
"""The version of what a training run does (windows, normalisation, schedule, loss, EMA, the policy).

Raise it with any change that can change a trained policy: a benchmark cell stores it and is
stale under another. ``tests/test_code_versions.py`` fails when the behaviour changes under the
same version.
"""

__all__ = [
    "TRAINING_VERSION",
    "CHECKPOINT_FORMAT",
    "CheckpointError",
    "SequenceDataset",
    "TrainResult",
    "LoadedCheckpoint",
    "resolve_device",
    "lr_schedule",
    "split_episodes",
    "train",
    "validation_loss",
    "save_checkpoint",
    "load_checkpoint",
]


class SequenceDataset(torch.utils.data.Dataset):
    """Padded ``H``-step windows over the episodes of one or more datasets of the same task.

    Item ``i`` is a dict of ``point_cloud`` ``(To, N, C)``, ``agent_pos`` ``(To, 8)`` and
    ``action`` ``(H, 8)`` float32 arrays; :meth:`batch` gathers many at once.

    Args:
        datasets: loaded datasets; all must share the env id and cloud shape.
        horizon: ``H``.
        n_obs_steps: ``To`` (padding before an episode: ``To - 1``).
        n_action_steps: ``Ta`` (padding after an episode: ``Ta - 1``).
        episodes: if given, only these episodes (numbered across the datasets in order)
            give windows and normaliser statistics; the others (a validation split) are
            never drawn.

    Raises:
        DatasetError: if the datasets are of different tasks or cloud shapes, or hold no window.
    """

    def __init__(
        self,
        datasets: Sequence[DemoDataset],
        horizon: int,
        n_obs_steps: int,
        n_action_steps: int,
        episodes: Sequence[int] | None = None,
    ) -> None:
        if not datasets:
            raise DatasetError("SequenceDataset needs at least one dataset")
        first = datasets[0]
        for ds in datasets[1:]:
            if ds.info.env_id != first.info.env_id:
                raise DatasetError(
                    f"datasets of different tasks: {first.path} is {first.info.env_id!r}, "
                    f"{ds.path} is {ds.info.env_id!r}"
                )
            for name in ("action_layout", "agent_pos_layout"):
                if getattr(ds.info, name) != getattr(first.info, name):
                    raise DatasetError(
                        f"datasets of different {name}s: {first.path} has {getattr(first.info, name).name!r}, "
                        f"{ds.path} has {getattr(ds.info, name).name!r}"
                    )
            a, b = first.data[keys.DATA_POINT_CLOUD].shape[1:], ds.data[keys.DATA_POINT_CLOUD].shape[1:]
            if a != b:
                raise DatasetError(f"point clouds of different shapes: {first.path} has {a}, {ds.path} has {b}")
        self.env_id = first.info.env_id
        self.env_kwargs = dict(first.info.env_kwargs)
        self.paths = tuple(str(ds.path) for ds in datasets)
        self.horizon, self.n_obs_steps = horizon, n_obs_steps
        self.point_cloud = np.concatenate([ds.data[keys.DATA_POINT_CLOUD] for ds in datasets]).astype(np.float32)
        self.agent_pos = np.concatenate([ds.data[keys.DATA_AGENT_POS] for ds in datasets]).astype(np.float32)
        self.action = np.concatenate([ds.data[keys.DATA_ACTION] for ds in datasets]).astype(np.float32)
        self.num_episodes = sum(ds.num_episodes for ds in datasets)
        pad_before, pad_after = n_obs_steps - 1, n_action_steps - 1
        wanted = None if episodes is None else {int(e) for e in episodes}
        self.episodes = tuple(range(self.num_episodes)) if wanted is None else tuple(sorted(wanted))
        starts, first_rows, last_rows, used_rows = [], [], [], []
        offset, number = 0, -1
        for ds in datasets:
            for e in range(ds.num_episodes):
                number += 1
                if wanted is not None and number not in wanted:
                    continue
                s = ds.episode_slice(e)
                used_rows.append(np.arange(offset + s.start, offset + s.stop))
                length = s.stop - s.start
                # The window starts of diffusion_policy's create_indices for this episode.
                idx = np.arange(-pad_before, length - horizon + pad_after + 1)
                starts.append(idx + offset + s.start)
                first_rows.append(np.full(len(idx), offset + s.start))
                last_rows.append(np.full(len(idx), offset + s.stop - 1))
            offset += ds.num_steps
        self._start = np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, np.int64)
        self._first = np.concatenate(first_rows).astype(np.int64) if first_rows else np.zeros(0, np.int64)
        self._last = np.concatenate(last_rows).astype(np.int64) if last_rows else np.zeros(0, np.int64)
        # None: every row (no copy of the buffers when nothing is held out).
        self._used = None if wanted is None else np.concatenate(used_rows).astype(np.int64)
        if len(self._start) == 0:
            raise DatasetError(f"{list(self.paths)}: no episode is long enough for a {horizon}-step window")

    def __len__(self) -> int:
        return len(self._start)

    def rows(self, indices: NDArray[np.integer], length: int) -> NDArray[np.int64]:
        """Buffer rows ``(B, length)`` of windows ``indices``, clamped to each episode (the edge padding)."""
        i = np.asarray(indices, dtype=np.int64)
        r = self._start[i, None] + np.arange(length)[None]
        return np.clip(r, self._first[i, None], self._last[i, None])

    def batch(self, indices: NDArray[np.integer]) -> dict[str, NDArray[np.float32]]:
        """Windows stacked: ``point_cloud (B, To, N, C)``, ``agent_pos (B, To, 8)``, ``action (B, H, 8)``."""
        obs_rows = self.rows(indices, self.n_obs_steps)
        return {
            keys.POINT_CLOUD: self.point_cloud[obs_rows],
            keys.AGENT_POS: self.agent_pos[obs_rows],
            ACTION: self.action[self.rows(indices, self.horizon)],
        }

    def __getitem__(self, index: int) -> dict[str, NDArray[np.float32]]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"window {index} out of range ({len(self)} windows)")
        return {k: v[0] for k, v in self.batch(np.array([index % len(self)])).items()}

    def normalizer_data(self) -> dict[str, NDArray[np.float32]]:
        """Every stored step of the chosen episodes, by normaliser key (the statistics DP3 fits on)."""
        if self._used is None:
            return {ACTION: self.action, keys.AGENT_POS: self.agent_pos, keys.POINT_CLOUD: self.point_cloud}
        u = self._used
        return {ACTION: self.action[u], keys.AGENT_POS: self.agent_pos[u], keys.POINT_CLOUD: self.point_cloud[u]}


def lr_schedule(
    optimizer: torch.optim.Optimizer, warmup_steps: int, total_steps: int, schedule: str = "cosine"
) -> torch.optim.lr_scheduler.LambdaLR:
    """The learning-rate schedule: linear warm-up, then a half cosine to 0 (or constant).

    diffusers' ``get_scheduler`` (``cosine`` / ``constant_with_warmup``), the function DP3's
    ``lr_scheduler`` wraps.
    """
    from diffusers.optimization import get_scheduler

    name = {"cosine": "cosine", "constant": "constant_with_warmup"}.get(schedule)
    if name is None:
        raise ValueError(f"lr schedule must be 'cosine' or 'constant', got {schedule!r}")
    return get_scheduler(name, optimizer, num_warmup_steps=warmup_steps, num_training_steps=total_steps)


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced.

    Attributes:
        checkpoint: path of the final checkpoint.
        steps: optimiser steps taken.
        obs_action_pairs: training windows seen (steps x batch size).
        losses: loss of every step.
        seconds: wall-clock time of the loop.
    """

    checkpoint: Path
    steps: int
    obs_action_pairs: int
    losses: tuple[float, ...] = field(repr=False)
    seconds: float


def split_episodes(num_episodes: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Training and validation episodes: ``round(F * n)`` whole episodes held out (at least one when F > 0).

    The choice depends on the seed only through its own generator, so the training
    sampler's random stream is the same with and without a split.

    Raises:
        ValueError: ``val_fraction`` outside [0, 1), or a split that leaves no training episode.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if val_fraction == 0.0:
        return list(range(num_episodes)), []
    n_val = max(1, round(val_fraction * num_episodes))
    if n_val >= num_episodes:
        raise ValueError(
            f"val_fraction={val_fraction} holds out {n_val} of {num_episodes} episodes: none is left to train on"
        )
    # A stream of its own (seed, "val"), not the window sampler's.
    held = np.random.default_rng([seed, 0x7A1]).choice(num_episodes, n_val, replace=False)
    val = sorted(int(e) for e in held)
    return [e for e in range(num_episodes) if e not in set(val)], val


def train(
    datasets: Sequence[str | Path | DemoDataset],
    out: str | Path,
    config: DP3Config | str = "cpu",
    obs_action_pairs: int = 200_000,
    seed: int = 0,
    device: str | torch.device | None = None,
    progress: bool = True,
    checkpoint_every_pairs: int | None = None,
    keep_raw_weights: bool = False,
    val_fraction: float = 0.0,
    resume: bool = True,
) -> TrainResult:
    """Train DP3 on ``datasets`` for a budget of ``obs_action_pairs`` and save ``out/ckpt.pt``.

    Args:
        datasets: paths of (or loaded) datasets of one task; they are concatenated.
        out: run folder; gets ``ckpt.pt`` and ``train_log.json``.
        config: a :class:`DP3Config` or a preset name (``paper``, ``cpu``).
        obs_action_pairs: training windows to draw; steps = ceil(pairs / batch size).
        seed: seeds weights, window order, diffusion noise and the validation split.
        device: CUDA when available by default.
        progress: show a progress bar with the loss.
        checkpoint_every_pairs: save a resumable ``ckpt.pt`` every this many pairs
            (default: every tenth of the run).
        keep_raw_weights: store the raw weights next to the EMA ones in the final checkpoint.
        val_fraction: share of whole episodes held out for a validation loss (0: none).
        resume: continue from ``out/ckpt.pt`` when it is a partial checkpoint of a run with
            the same arguments (otherwise the run starts afresh, as it always does).

    Returns:
        The checkpoint path and the loss curve.

    Raises:
        DatasetError: the datasets are unusable or of different tasks.
        ValueError: a non-positive budget, an unknown preset or a bad ``val_fraction``.
    """
    cfg = get_config(config) if isinstance(config, str) else config
    if obs_action_pairs <= 0:
        raise ValueError(f"obs_action_pairs must be positive, got {obs_action_pairs}")
    refuse_self_overwrite(out, [d.path if isinstance(d, DemoDataset) else d for d in datasets], "run folder")
    loaded = [d if isinstance(d, DemoDataset) else load_dataset(d) for d in datasets]
    for d in loaded:
        if d.num_episodes == 0:
            raise DatasetError(f"{d.path}: the dataset has no episodes to train on")
    train_eps, val_eps = split_episodes(sum(d.num_episodes for d in loaded), val_fraction, seed)
    subset = train_eps if val_eps else None  # None: every episode, exactly as without a split
    data = SequenceDataset(loaded, cfg.horizon, cfg.n_obs_steps, cfg.n_action_steps, subset)
    val = SequenceDataset(loaded, cfg.horizon, cfg.n_obs_steps, cfg.n_action_steps, val_eps) if val_eps else None
    point_dim = data.point_cloud.shape[-1]
    if point_dim != cfg.point_dim:
        # The stored channels decide; use_pc_color decides what the encoder reads.
        cfg = cfg.replace(point_dim=point_dim)
    # The dataset's layouts decide the widths and which channels are quaternions (a
    # single-arm dataset leaves the config as it was: its defaults are SINGLE_ARM's).
    layouts = (loaded[0].info.action_layout, loaded[0].info.agent_pos_layout)
    if cfg.layouts != layouts:
        cfg = cfg.replace(
            action_layout=layouts[0],
            action_dim=layouts[0].dim,
            agent_pos_layout=layouts[1],
            agent_pos_dim=layouts[1].dim,
        )
    dev = resolve_device(device)
    out = Path(out)
    lock = OutputLock(out).acquire()  # one training per run folder (the same ckpt.pt)
    try:
        return _train(
            data, val, out, cfg, dev, obs_action_pairs, seed, progress, checkpoint_every_pairs, keep_raw_weights, resume
        )
    finally:
        lock.release()


def _rng_states(sampler: np.random.Generator, noise_gen: torch.Generator) -> dict[str, Any]:
    """Every random stream a step may touch, as plain values and tensors (``weights_only`` loads them)."""
    legacy = np.random.get_state(legacy=False)
    version, mt, gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {
            **legacy,
            "state": {
                "key": torch.from_numpy(legacy["state"]["key"].astype(np.int64)),
                "pos": int(legacy["state"]["pos"]),
            },
        },
        "python": [version, list(mt), gauss],
        "sampler": sampler.bit_generator.state,
        "noise": noise_gen.get_state(),
    }


def _set_rng_states(state: Mapping[str, Any], sampler: np.random.Generator, noise_gen: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    legacy = dict(state["numpy"])
    legacy["state"] = {
        "key": state["numpy"]["state"]["key"].numpy().astype(np.uint32),
        "pos": state["numpy"]["state"]["pos"],
    }
    np.random.set_state(legacy)
    version, mt, gauss = state["python"]
    random.setstate((version, tuple(mt), gauss))
    sampler.bit_generator.state = state["sampler"]
    noise_gen.set_state(state["noise"])


@torch.no_grad()
def validation_loss(policy: DP3Policy, val: SequenceDataset, batch_size: int, seed: int, max_windows: int) -> float:
    """Mean diffusion loss over up to ``max_windows`` evenly spaced validation windows.

    Its noise comes from a generator seeded afresh on every call, so the figure moves only
    with the weights and drawing it leaves the training streams untouched.
    """
    was_training = policy.training
    policy.eval()
    gen = torch.Generator(device="cpu").manual_seed(seed)
    idx = np.unique(np.linspace(0, len(val) - 1, min(len(val), max_windows)).round().astype(np.int64))
    total = 0.0
    for i in range(0, len(idx), batch_size):
        chunk = idx[i : i + batch_size]
        batch = {k: torch.from_numpy(v).to(policy.device) for k, v in val.batch(chunk).items()}
        total += float(policy.compute_loss(batch, generator=gen)) * len(chunk)
    policy.train(was_training)
    return total / len(idx)


def _train(
    data: SequenceDataset,
    val: SequenceDataset | None,
    out: Path,
    cfg: DP3Config,
    dev: torch.device,
    obs_action_pairs: int,
    seed: int,
    progress: bool,
    checkpoint_every_pairs: int | None,
    keep_raw_weights: bool,
    resume: bool,
) -> TrainResult:
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    policy = DP3Policy(cfg)
    policy.normalizer.fit(data.normalizer_data())
    policy.to(dev).train()
    ema = (
        EMAModel(
            policy, cfg.ema_power, cfg.ema_inv_gamma, cfg.ema_min_decay, cfg.ema_max_decay, cfg.ema_update_after_step
        )
        if cfg.use_ema
        else None
    )
    # Fused: one kernel over all parameters instead of ~10 small ops per tensor; on the CPU
    # the per-tensor loop was a fifth of a step of the small config.
    optimizer = torch.optim.AdamW(
        policy.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.adam_eps, weight_decay=cfg.weight_decay, fused=True
    )
    steps = math.ceil(obs_action_pairs / cfg.batch_size)
    if cfg.lr_warmup_steps >= steps:
        warnings.warn(
            f"the {steps}-step budget ends within the {cfg.lr_warmup_steps}-step warm-up: the learning rate never "
            f"reaches lr={cfg.lr} (lower lr_warmup_steps for short runs)",
            stacklevel=3,
        )
    scheduler = lr_schedule(optimizer, cfg.lr_warmup_steps, steps, cfg.lr_scheduler)
    rng = np.random.default_rng(seed)
    noise_gen = torch.Generator(device="cpu").manual_seed(seed)
    meta = {"datasets": list(data.paths), "num_episodes": data.num_episodes, "windows": len(data), "seed": seed}
    if val is not None:
        meta |= {"val_episodes": list(val.episodes), "val_windows": len(val)}
    # What must match for a partial checkpoint to be this run's (JSON-normalised: tuples read back as lists).
    run_key = json.loads(json.dumps({"config": cfg.to_dict(), "steps": steps, **meta}))
    every = (
        max(1, checkpoint_every_pairs // cfg.batch_size) if checkpoint_every_pairs else max(1, math.ceil(steps / 10))
    )
    val_seed = seed + 1  # any fixed value: the validation noise only has to be the same at every evaluation

    losses: list[float] = []
    val_losses: list[dict[str, float]] = []
    order = rng.permutation(len(data))
    cursor, start, seconds_before = 0, 0, 0.0
    state = load_training_state(out / "ckpt.pt") if resume and (out / "ckpt.pt").is_file() else None
    if state is not None and state.get("run") != run_key:
        warnings.warn(f"{out / 'ckpt.pt'}: a partial run with other arguments; starting afresh", stacklevel=3)
        state = None
    if state is not None:
        policy.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        if ema is not None:
            ema.averaged_model.load_state_dict(state["ema"]["state_dict"])
            ema.optimization_step = int(state["ema"]["optimization_step"])
        order, cursor, start = state["order"].numpy(), int(state["cursor"]), int(state["step"])
        losses, val_losses = list(state["losses"]), [dict(v) for v in state["val_losses"]]
        seconds_before = float(state["seconds"])
        _set_rng_states(state["rng"], rng, noise_gen)

    def log_val(step: int) -> None:
        if val is not None:
            model = policy if ema is None else ema.averaged_model
            loss = validation_loss(model, val, cfg.batch_size, val_seed, 4 * cfg.batch_size)
            val_losses.append({"step": step, "loss": loss})

    def save(step: int, seconds: float, final: bool) -> Path:
        training_state = None
        if not final:  # the final checkpoint stays as small as before: nothing is left to resume
            training_state = {
                "run": run_key,
                "step": step,
                "model": {k: v.detach().cpu() for k, v in policy.state_dict().items()},
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "ema": None
                if ema is None
                else {"state_dict": ema.averaged_model.state_dict(), "optimization_step": ema.optimization_step},
                "order": torch.from_numpy(order),
                "cursor": cursor,
                "losses": list(losses),
                "val_losses": list(val_losses),
                "seconds": seconds,
                "rng": _rng_states(rng, noise_gen),
            }
        return save_checkpoint(
            out / "ckpt.pt",
            policy,
            data.env_id,
            data.env_kwargs,
            ema,
            keep_raw_weights and final,
            training_state,
            steps=step,
            obs_action_pairs=step * cfg.batch_size,
            num_points=int(data.point_cloud.shape[1]),
            **meta,
        )

    bar = tqdm(range(start, steps), desc=f"train DP3 on {data.env_id}", disable=not progress, unit="step")
    t0 = time.perf_counter()
    for step in bar:
        # Epoch-wise shuffling: every window is drawn once before any is drawn again.
        while cursor + cfg.batch_size > len(order):  # (a loop: a batch may exceed a tiny dataset)
            order = np.concatenate([order[cursor:], rng.permutation(len(data))])
            cursor = 0
        idx = order[cursor : cursor + cfg.batch_size]
        cursor += cfg.batch_size
        batch = {k: torch.from_numpy(v).to(dev, non_blocking=True) for k, v in data.batch(idx).items()}
        loss = policy.compute_loss(batch, generator=noise_gen)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip_norm is not None:
            torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip_norm)
        optimizer.step()
        scheduler.step()
        if ema is not None:
            ema.step(policy)
        losses.append(float(loss.detach()))
        if step % 10 == 0 or step == steps - 1:
            bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}", lr=f"{scheduler.get_last_lr()[0]:.2e}")
        if (step + 1) % every == 0 and step + 1 < steps:
            log_val(step + 1)
            save(step + 1, seconds_before + time.perf_counter() - t0, final=False)
    bar.close()
    log_val(steps)
    seconds = seconds_before + time.perf_counter() - t0
    ckpt = save(steps, seconds, final=True)
    log = {
        "env_id": data.env_id,
        "config": cfg.to_dict(),
        "steps": steps,
        "obs_action_pairs": steps * cfg.batch_size,
        "seconds": seconds,
        "device": str(dev),
        "resumed_from_step": start,
        "losses": losses,
        **({"val_losses": val_losses} if val is not None else {}),
        **meta,
    }
    write_text_atomic(out / "train_log.json", json.dumps(log, indent=1))
    return TrainResult(ckpt, steps, steps * cfg.batch_size, tuple(losses), seconds)


def device_arg(parser: argparse.ArgumentParser, text: str) -> None:
    """A parser error unless ``text`` names a torch device this machine has."""
    try:
        device = torch.device(text)
    except (RuntimeError, ValueError) as err:
        parser.error(
            f"--device {text!r} is not a torch device ({' '.join(str(err).split())[:120]}); e.g. cpu, cuda, cuda:1"
        )
    if device.type not in ("cpu", "cuda", "mps"):
        parser.error(f"--device {text}: not a device DP3 runs on; use cpu, cuda or cuda:N (or mps)")
    if device.type == "cpu" and device.index not in (None, 0):
        parser.error(f"--device {text}: there is one CPU device; use --device cpu")
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0 or (device.index is not None and device.index >= count):
            parser.error(f"--device {text}: this machine has {count} CUDA device(s); use --device cpu")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        parser.error(f"--device {text}: MPS is not available here; use --device cpu")
