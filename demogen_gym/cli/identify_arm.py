"""The ``identify_arm`` command (``scripts/identify_arm.py``): fit an arm model from a calibration run."""

from __future__ import annotations

import argparse
from pathlib import Path

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.cli.args import positive_arg, run_command, seed_arg
from demogen_gym.data.safe_io import refuse_self_overwrite
from demogen_gym.generation.arm_identification import DEFAULT_TAPS, save_arm_model
from demogen_gym.robots.arm_calibration import CALIBRATION_SEED, calibrate_arm


def main(argv: list[str] | None = None) -> int:
    """Command line: fit and write an arm model (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", required=True, type=Path, help="source dataset (.zarr)")
    p.add_argument("--out", required=True, type=Path, help="arm model to write (.json)")
    p.add_argument("--n", type=int, default=10, help="calibration executions")
    p.add_argument("--seed", type=int, default=CALIBRATION_SEED, help="seed of their configurations")
    p.add_argument("--taps", type=int, default=DEFAULT_TAPS, help="targets the model looks back over")
    p.add_argument(
        "--no-source-residual",
        action="store_true",
        help="leave the source's residual out of synthesis (reaches 0: the model alone)",
    )
    args = p.parse_args(argv)
    positive_arg(p, "--n", args.n)
    positive_arg(p, "--taps", args.taps)
    seed_arg(p, "--seed", args.seed)  # as every command's: an int64 the simulators take as 32 bits

    def run() -> int:
        refuse_self_overwrite(args.out, [args.source], "--out")
        model = calibrate_arm(args.source, args.n, args.seed, args.taps, not args.no_source_residual)
        save_arm_model(model, args.out)
        print(
            f"{args.out}: {model.frames} frames, fit residual {model.residual_mm:.1f} mm / "
            f"{model.residual_deg:.2f} deg, source-residual reach {model.reach_position:g} / "
            f"{model.reach_rotation:g} m "
            f"({model.env_id}, {model.source})"
        )
        return 0

    return run_command(run)
