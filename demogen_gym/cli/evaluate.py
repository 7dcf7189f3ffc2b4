"""The ``evaluate`` command (``scripts/evaluate.py``): a policy in the Gym loop on held-out configurations."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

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
from demogen_gym.data.held_out import (
    EVALUATION_SEED,
    SOURCE_RADIUS,
)
from demogen_gym.data.safe_io import check_writable, refuse_self_overwrite
from demogen_gym.distributed import add_worker_args
from demogen_gym.exceptions import ProtocolError
from demogen_gym.learning.evaluation import dataset_hold_out, evaluate
from demogen_gym.learning.evaluation_protocols import (
    Disturbances,
    EpisodeProtocol,
    ObjectStages,
    ObstacleCourse,
    YawOffsets,
)
from demogen_gym.policies.loading import (
    POLICY_FORMS,
)


def main(argv: list[str] | None = None) -> int:
    """Command line: ``evaluate.py --env ID --policy SPEC [--episodes N | --grid K] --report R.json --heatmap P``."""
    parser = argparse.ArgumentParser(
        description="Evaluate a policy in the Gym loop on fixed evaluation configurations."
    )
    parser.add_argument("--env", required=True, help="env id, e.g. DemoGen/PickCube-v0")
    parser.add_argument("--policy", required=True, help=f"one of: {POLICY_FORMS}")
    parser.add_argument("--episodes", type=int, default=None, help="random configurations (50 by default)")
    parser.add_argument(
        "--grid", type=int, default=None, help="evaluate on a uniform K x K grid per object (K*K episodes) instead"
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=EVALUATION_SEED,
        help=f"seed of the configurations, the same for every policy ({EVALUATION_SEED}: clear of collection seeds)",
    )
    parser.add_argument(
        "--hold-out",
        nargs="+",
        default=[],
        metavar="DATASET",
        help="training datasets: no evaluation configuration within --hold-out-radius of one of their episodes'",
    )
    parser.add_argument(
        "--hold-out-radius",
        type=float,
        default=SOURCE_RADIUS,
        metavar="M",
        help=f"x-y distance (m, every object) the hold-out keeps ({SOURCE_RADIUS})",
    )
    parser.add_argument("--report", default=None, help="JSON report path")
    parser.add_argument("--heatmap", default=None, help="PNG of success per object position")
    parser.add_argument("--env-kwargs", default="{}", help="JSON dict of extra gym.make arguments")
    parser.add_argument("--max-episode-steps", type=int, default=None, help="episode limit (the task's by default)")
    parser.add_argument("--device", default=None, help="torch device for DP3 (CUDA when available)")
    parser.add_argument(
        "--yaw-offsets",
        type=float,
        nargs="+",
        default=None,
        metavar="DEG",
        help="run every configuration once per yaw offset (degrees) of all objects (out of the yaw range)",
    )
    parser.add_argument(
        "--disturb", type=int, default=None, metavar="K", help="move the first object K times per episode (ADR)"
    )
    parser.add_argument(
        "--disturb-radius", type=float, default=None, metavar="M", help="distance of each disturbance (m, 0.05)"
    )
    parser.add_argument("--obstacles", default=None, metavar="FILE", help="add these obstacles to the simulation")
    parser.add_argument(
        "--stages",
        action="store_true",
        help="record how far each episode got with each object (closest approach, moved, lifted)",
    )
    add_worker_args(parser)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    env_kwargs = env_kwargs_arg(parser, args.env_kwargs)
    registered_env_arg(parser, args.env)
    env_kwargs_for(parser, args.env, env_kwargs)
    if args.device is not None:
        from demogen_gym.learning.training import device_arg  # torch: only when a device is named

        device_arg(parser, args.device)
    positive_arg(parser, "--episodes", args.episodes)
    positive_arg(parser, "--grid", args.grid)
    if args.grid is not None and args.episodes is not None:
        parser.error(f"--grid {args.grid} runs {args.grid**2} episodes; drop --episodes")
    seed_arg(parser, "--seed", args.seed)
    positive_arg(parser, "--max-episode-steps", args.max_episode_steps)
    positive_arg(parser, "--workers", args.workers)
    if not (np.isfinite(args.hold_out_radius) and args.hold_out_radius >= 0):
        parser.error(f"--hold-out-radius must be a non-negative number of metres, got {args.hold_out_radius}")
    if args.disturb_radius is not None and args.disturb is None:
        parser.error("--disturb-radius needs --disturb K")
    protocols: list[EpisodeProtocol] = []
    try:  # the protocols check their arguments: a bad value is a one-line usage error
        if args.yaw_offsets is not None:
            protocols.append(YawOffsets(args.yaw_offsets))
        if args.disturb is not None:
            radius = {} if args.disturb_radius is None else {"radius": args.disturb_radius}
            protocols.append(Disturbances(args.disturb, **radius))
        if args.obstacles is not None:
            protocols.append(ObstacleCourse(args.obstacles))
        if args.stages:
            protocols.append(ObjectStages())
    except ProtocolError as err:
        parser.error(str(err))
    if args.heatmap is not None and (error := picture_suffix_error("--heatmap", args.heatmap)):
        parser.error(error)

    def body() -> int:
        # Checked before the run: a report that cannot be written would lose the whole run.
        for name, out in (("--report", args.report), ("--heatmap", args.heatmap)):
            if out:
                refuse_self_overwrite(out, [args.policy.partition(":")[2] or None, *args.hold_out], name)
                check_writable(out)
        rep = evaluate(
            args.env,
            args.policy,
            args.episodes,
            args.seed,
            env_kwargs,
            args.max_episode_steps,
            args.device,
            args.report,
            args.heatmap,
            not args.no_progress,
            args.grid,
            protocols,
            args.workers,
            args.ray_address,
            [dataset_hold_out(path, args.hold_out_radius) for path in args.hold_out],
        )
        print(
            f"{rep.env_id} {rep.policy}: success {rep.success_rate:.1%} of {rep.episodes} episodes "
            f"({rep.seconds:.0f} s)"
        )
        for tag, rates in rep.success_by_tag.items():
            print(f"  by {tag}: " + ", ".join(f"{v} {r:.1%}" for v, r in rates.items()))
        for name, summary in rep.protocols.items():
            print(f"  {name}: {json.dumps(summary)}")
        return 0

    try:
        return run_command(body, error_status=2)
    except ValueError as err:  # a policy spec or env argument evaluate() rejects
        print(f"error: {err}", file=sys.stderr)
        return 2
