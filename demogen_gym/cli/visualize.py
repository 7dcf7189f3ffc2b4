"""The ``visualize`` command (``scripts/visualize.py``): pictures of datasets and reports."""

from __future__ import annotations

import argparse
from pathlib import Path

from demogen_gym.cli.args import non_negative_arg, picture_suffix_error, positive_arg, run_command
from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.data.safe_io import refuse_self_overwrite
from demogen_gym.exceptions import DemoGenError
from demogen_gym.learning.visualize import plot_episode, plot_generation


def _report(path: str) -> dict:
    """A validation report (``validate.py --report``): its per-episode successes and counts, checked."""
    import json

    try:
        report = json.loads(Path(path).read_text())
    except (ValueError, RecursionError) as err:
        raise DemoGenError(f"--report {path}: not a validation report (not JSON: {str(err)[:100]})") from None
    ok = (
        isinstance(report, dict)
        and isinstance(report.get("per_episode"), list)
        and all(isinstance(e, dict) and {"episode", "success"} <= set(e) for e in report["per_episode"])
        and {"successes", "episodes"} <= set(report)
    )
    if not ok:
        raise DemoGenError(
            f"--report {path}: not a validation report (expected a JSON object with 'per_episode' "
            "[{episode, success}, ...], 'successes' and 'episodes', as validate.py --report writes)"
        )
    return report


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
    if args.report and not args.generated:
        parser.error("--report colours a generated dataset's targets: give --generated with it")

    def body() -> int:
        refuse_self_overwrite(args.out, [args.dataset, args.generated, args.report], "--out")
        if error := picture_suffix_error("--out", args.out):  # after the overwrite check: that error first
            raise DemoGenError(error)
        try:
            if args.generated:
                report = _report(args.report) if args.report else None
                if keys.META_TARGET_OBJECT_POSES not in load_dataset(args.generated).meta:
                    raise DemoGenError(
                        f"--generated {args.generated}: not a generated dataset (no {keys.META_TARGET_OBJECT_POSES!r}; "
                        "a source? give it as --dataset)"
                    )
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
