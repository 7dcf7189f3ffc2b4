"""The ``train`` command (``scripts/train.py``): train DP3 on datasets, resumably."""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from demogen_gym.cli.args import positive_arg, run_command, seed_arg
from demogen_gym.learning.training import device_arg, train
from demogen_gym.policies.dp3 import CONFIGS, get_config


def _parse_override(text: str) -> tuple[str, Any]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise ValueError(f"--set expects NAME=VALUE, got {text!r}")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value  # a bare string, e.g. --set lr_scheduler=constant
    except RecursionError:  # nested past json's depth limit: no DP3Config field is that deep
        raise ValueError(f"--set {name}=...: the value is nested too deeply to be a DP3Config field") from None


def main(argv: list[str] | None = None) -> int:
    """Command line: ``train.py --dataset PATH [--dataset P2] --config cpu --obs-action-pairs N --seed S --out DIR``."""
    parser = argparse.ArgumentParser(description="Train 3D Diffusion Policy (DP3) on demonstration datasets.")
    parser.add_argument("--dataset", action="append", required=True, help="a .zarr dataset (repeat to concatenate)")
    parser.add_argument("--config", default="cpu", choices=sorted(CONFIGS), help="hyperparameter preset")
    parser.add_argument("--obs-action-pairs", type=int, default=200_000, help="training budget in obs-action pairs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="run folder (gets ckpt.pt and train_log.json)")
    parser.add_argument("--device", default=None, help="torch device (CUDA when available)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a DP3Config field")
    parser.add_argument(
        "--checkpoint-every", type=int, default=None, help="save a resumable checkpoint every this many pairs"
    )
    parser.add_argument(
        "--val-fraction", type=float, default=0.0, help="share of whole episodes held out for a validation loss"
    )
    parser.add_argument("--no-resume", action="store_true", help="start afresh even if --out holds a partial run")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    positive_arg(parser, "--obs-action-pairs", args.obs_action_pairs)
    positive_arg(parser, "--checkpoint-every", args.checkpoint_every)
    seed_arg(parser, "--seed", args.seed)
    if not (math.isfinite(args.val_fraction) and 0.0 <= args.val_fraction < 1.0):
        parser.error(f"--val-fraction must be in [0, 1): a share of the episodes to hold out, got {args.val_fraction}")
    if args.device is not None:
        device_arg(parser, args.device)
    try:
        cfg = get_config(args.config, **dict(_parse_override(s) for s in args.set))
    except (ValueError, TypeError) as err:
        parser.error(str(err))

    def body() -> int:
        result = train(
            args.dataset,
            args.out,
            cfg,
            args.obs_action_pairs,
            args.seed,
            args.device,
            not args.no_progress,
            args.checkpoint_every,
            val_fraction=args.val_fraction,
            resume=not args.no_resume,
        )
        tail = np.mean(result.losses[-50:])
        print(
            f"trained {result.steps} steps ({result.obs_action_pairs} obs-action pairs) in {result.seconds:.0f} s, "
            f"final loss {tail:.4f} -> {result.checkpoint}"
        )
        return 0

    return run_command(body)
