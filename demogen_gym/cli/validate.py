"""The ``validate`` command (``scripts/validate.py``): replay generated demos in the simulator."""

from __future__ import annotations

import argparse
import json

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.cli.args import non_negative_arg, positive_arg, run_command
from demogen_gym.data.safe_io import refuse_self_overwrite, write_text_atomic
from demogen_gym.distributed import add_worker_args
from demogen_gym.learning.validation import summary, validate_dataset


def main(argv: list[str] | None = None) -> int:
    """Command line of ``scripts/validate.py``."""
    parser = argparse.ArgumentParser(description="Replay generated demos open-loop in simulation and measure them.")
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--report", default=None, help="write the JSON report here")
    parser.add_argument("--keep-successful", default=None, help="write the successful episodes to this .zarr")
    parser.add_argument("--chamfer-every", type=int, default=1, help="compare clouds every k frames (0: never)")
    parser.add_argument("--episodes", type=int, default=None, help="validate only the first N episodes")
    add_worker_args(parser)
    a = parser.parse_args(argv)
    positive_arg(parser, "--episodes", a.episodes)
    positive_arg(parser, "--workers", a.workers)
    non_negative_arg(parser, "--chamfer-every", a.chamfer_every)

    def body() -> int:
        if a.report:
            refuse_self_overwrite(a.report, [a.dataset], "--report")
        eps = list(range(a.episodes)) if a.episodes is not None else None
        report = validate_dataset(
            a.dataset, eps, a.chamfer_every, a.keep_successful, workers=a.workers, ray_address=a.ray_address
        )
        if a.report:
            write_text_atomic(a.report, json.dumps(report, indent=2))
        print(summary(report))
        return 0

    return run_command(body)
