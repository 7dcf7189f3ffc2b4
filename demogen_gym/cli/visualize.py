"""The ``visualize`` command (``scripts/visualize.py``): pictures of datasets and reports."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from demogen_gym.cli.args import non_negative_arg, positive_arg, run_command  # noqa: E402
from demogen_gym.data.safe_io import refuse_self_overwrite  # noqa: E402
from demogen_gym.exceptions import DemoGenError  # noqa: E402

if TYPE_CHECKING:
    pass
from demogen_gym.learning.visualize import plot_episode, plot_generation


def main(argv: list[str] | None = None) -> int:
    """Command line: ``scripts/visualize.py --dataset PATH [--episode I] --out PNG``."""
    parser = argparse.ArgumentParser(description="Save a PNG of a demo's point clouds at key frames.")
    parser.add_argument("--dataset", required=True, help="a source dataset (or, with --generated, its source)")
    parser.add_argument("--episode", type=int, default=0)
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--generated", default=None, help="a generated dataset: draw source vs generated instead")
    parser.add_argument("--report", default=None, help="validation report JSON to colour the targets by success")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    non_negative_arg(parser, "--episode", args.episode)
    positive_arg(parser, "--frames", args.frames)

    def body() -> int:
        refuse_self_overwrite(args.out, [args.dataset, args.generated, args.report], "--out")
        try:
            if args.generated:
                import json

                report = json.loads(Path(args.report).read_text()) if args.report else None
                path = plot_generation(args.dataset, args.generated, args.out, report=report)
            else:
                path = plot_episode(args.dataset, args.episode, args.out, args.frames)
        except IndexError as err:  # an episode past the end
            raise DemoGenError(str(err)) from None
        except ValueError as err:  # a report that is not JSON
            raise DemoGenError(f"{args.report}: not a validation report ({err})") from None
        print(f"picture -> {path}")
        return 0

    return run_command(body)
