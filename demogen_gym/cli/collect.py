"""The ``collect`` command (``scripts/collect.py``): record successful scripted-expert demos to a dataset."""

from __future__ import annotations

import argparse

import demogen_gym  # noqa: F401  (registers the ids)
from demogen_gym.cli.args import (
    env_kwargs_arg,
    env_kwargs_for,
    picture_suffix_error,
    positive_arg,
    registered_env_arg,
    run_command,
    seed_arg,
)
from demogen_gym.data.safe_io import check_writable, refuse_self_overwrite
from demogen_gym.experts.collect import collect


def main(argv: list[str] | None = None) -> int:
    """Command line: ``scripts/collect.py --env ID --episodes N --seed S --out PATH``."""
    parser = argparse.ArgumentParser(description="Record successful scripted-expert demos to a zarr dataset.")
    parser.add_argument("--env", required=True, help="env id, e.g. DemoGen/PickCube-v0")
    parser.add_argument("--episodes", type=int, default=1, help="successful episodes to keep")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode (then +1 per try)")
    parser.add_argument("--out", required=True, help="output .zarr path")
    parser.add_argument("--max-tries", type=int, default=None, help="give up after this many episodes (3x --episodes)")
    parser.add_argument("--env-kwargs", default="{}", help='JSON dict for gym.make, e.g. \'{"ranges": "generation"}\'')
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    parser.add_argument("--png", default=None, help="also save a picture of the first episode here")
    args = parser.parse_args(argv)
    env_kwargs = env_kwargs_arg(parser, args.env_kwargs)
    registered_env_arg(parser, args.env)
    positive_arg(parser, "--episodes", args.episodes)
    positive_arg(parser, "--max-tries", args.max_tries)
    seed_arg(parser, "--seed", args.seed)
    if args.png is not None and (error := picture_suffix_error("--png", args.png)):
        parser.error(error)
    env_kwargs_for(parser, args.env, env_kwargs)

    def body() -> int:
        if args.png:
            refuse_self_overwrite(args.png, [args.out], "--png")
            check_writable(args.png)  # now, not after the episodes: a picture with nowhere to go loses the run
        stats = collect(args.env, args.episodes, args.seed, args.out, env_kwargs, args.max_tries, args.overwrite)
        print(
            f"{args.env}: kept {stats.kept} of {stats.tried} episodes tried (lengths {list(stats.lengths)}) "
            f"-> {args.out}"
        )
        if args.png:
            from demogen_gym.learning.visualize import plot_episode

            plot_episode(args.out, 0, args.png)
            print(f"picture -> {args.png}")
        return 0

    return run_command(body)
