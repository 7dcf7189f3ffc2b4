r"""``scripts/generate.py``: one source dataset in, a generated (resumable) dataset out.

Example:
    python scripts/generate.py --source data/source/pick_cube.zarr --n 100 --mode random \\
        --seed 0 --out data/generated/pick_cube.zarr
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from demogen_gym.cli.args import checked_input, positive_arg, run_command, seed_arg
from demogen_gym.data import keys
from demogen_gym.data.dataset import BufferedCommits, DemoDataset, DemoWriter, dataset_size, load_dataset
from demogen_gym.data.safe_io import refuse_self_overwrite
from demogen_gym.distributed import actor_pool, add_worker_args, start_ray, uses_ray
from demogen_gym.envs.registry import env_crop
from demogen_gym.exceptions import DatasetError
from demogen_gym.generation.adr import adr_config_from_table
from demogen_gym.generation.arm_identification import load_arm_model
from demogen_gym.generation.config_schema import MAX_SETTLE_STEPS, validate_config
from demogen_gym.generation.dataset_io import (
    episode_from_generated,
    generated_attrs,
    generated_info,
    sources_from_dataset,
    workspace_from_dataset,
)
from demogen_gym.generation.motion_planning import Obstacles
from demogen_gym.generation.obstacles import clear_targets, load_obstacles, shapes_from_table
from demogen_gym.generation.pipeline import (
    BATCH_TARGETS,
    DemoGenerator,
    GenerationConfig,
    ParsedSource,
    SingleArmGenerator,
    generate_batch,
    parse_source,
)
from demogen_gym.generation.source import GeneratedDemo, GenerationError, SourceDemo
from demogen_gym.generation.target_configurations import (
    grid_targets,
    perturb_targets,
    random_targets,
    validate_targets,
    widen_yaw,
)
from demogen_gym.generation.visibility import VISIBILITY_MODES
from demogen_gym.geometry.workspace import Workspace

__all__ = [
    "ATTR_INPUT_DIGESTS",
    "GenerateArgs",
    "GenerationSetup",
    "input_digests",
    "setup_generation",
    "run_generation",
    "main",
]

ATTR_INPUT_DIGESTS = "generation_inputs"
"""Root attribute of a generated dataset: sha256 of the content of each input the run read by
path (the source dataset, the config's obstacles file), set with the run's identity. A resumed
run must find the same, or the output would mix two sources' demos. Datasets written before
it existed resume unchecked (with a note)."""

_CONFIG_KEYS = {
    "parse_threshold",
    "parse_metric",
    "manual_segments",
    "motion_length",
    "obstacles",
    "perturb_offset",
    "tracking_lag",
    "visibility",
    "ee_orientation",
    "arm_model",
    "arm_simulation",
    "settle_steps",
    "skill_lead",
    "object_yaw",
    "adr",
}


@dataclass(frozen=True)
class GenerateArgs:
    """Everything a generation run depends on (stored in the output to resume safely)."""

    source: str
    n: int
    mode: str = "random"
    perturb: bool = False
    seed: int = 0
    config: dict[str, Any] | None = None

    def identity(self) -> dict[str, Any]:
        """The fields that must match for a run to resume another's output."""
        identity = {
            "source": str(Path(self.source).resolve()),
            "n": self.n,
            "mode": self.mode,
            "perturb": self.perturb,
            "seed": self.seed,
            "config": self.config or {},
        }
        arm_model = (self.config or {}).get("arm_model")
        if arm_model is not None:  # named by path: its content must match too
            identity["arm_model_sha256"] = _file_digest(arm_model)
        return identity


def _file_digest(path: str | None) -> str | None:
    """sha256 of a file named in the config (None when none is named or it is unreadable)."""
    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None  # reported, naming the file, where the config is built


def _dataset_digest(ds: DemoDataset) -> str:
    """sha256 of a dataset's content: every array (key, dtype, shape, bytes), the episode ends, the attributes."""
    h = hashlib.sha256()
    for group, arrays in (("data", ds.data), ("meta", ds.meta)):
        for key in sorted(arrays):
            arr = np.ascontiguousarray(arrays[key])
            h.update(f"{group}/{key}:{arr.dtype.str}:{arr.shape}".encode())
            h.update(memoryview(arr).cast("B"))
    for matrix in (ds.info.camera_intrinsics, ds.info.camera_extrinsics):
        h.update(np.ascontiguousarray(matrix, dtype=np.float64).tobytes())
    h.update(np.asarray(ds.episode_ends, dtype=np.int64).tobytes())
    h.update(json.dumps(dict(ds.attrs), sort_keys=True, default=str).encode())
    return h.hexdigest()


def input_digests(args: GenerateArgs, source: DemoDataset) -> dict[str, str | None]:
    """What :data:`ATTR_INPUT_DIGESTS` holds for a run of ``args`` on its loaded ``source``."""
    digests: dict[str, str | None] = {"source": _dataset_digest(source)}
    obstacles = (args.config or {}).get("obstacles")
    if isinstance(obstacles, dict) and isinstance(obstacles.get("file"), str):
        digests["obstacles_file"] = _file_digest(obstacles["file"])
    return digests


def _named_files(config: dict[str, Any]) -> list[str]:
    """The files a generation config names by path (its obstacles file, its arm model)."""
    obstacles = config.get("obstacles")
    named = [obstacles.get("file") if isinstance(obstacles, dict) else None, config.get("arm_model")]
    return [p for p in named if isinstance(p, str)]


def _check_inputs_unchanged(out: Path, args: GenerateArgs, stored: Any, now: dict[str, str | None]) -> None:
    """Refuse to resume ``out`` when an input's content differs from what its run began with."""
    if stored is None:
        print(f"note: {out} was written before input digests were kept: its source's content is not checked")
        return
    named = {"source": args.source, "obstacles_file": ((args.config or {}).get("obstacles") or {}).get("file")}
    for key in sorted(set(stored) | set(now)):
        if stored.get(key) != now.get(key):
            old, new = (str(v)[:12] if v else "none" for v in (stored.get(key), now.get(key)))
            raise DatasetError(
                f"{out}: its {key.replace('_', ' ')} {named.get(key)} has changed since the run began "
                f"(content sha256 {old}... then, {new}... now); use --overwrite or another --out"
            )


def load_config(path: str | Path) -> dict[str, Any]:
    """Read a TOML or JSON generation config.

    Raises:
        GenerationError: for an unreadable file or unknown keys.
    """
    path = Path(path)
    try:
        text = path.read_text()
        cfg = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, ValueError) as err:
        raise GenerationError(f"{path}: cannot read the generation config ({err})") from None
    if not isinstance(cfg, dict):
        raise GenerationError(f"{path}: the generation config must be a table of keys, got {type(cfg).__name__}")
    unknown = set(cfg) - _CONFIG_KEYS
    if unknown:
        raise GenerationError(f"{path}: unknown config keys {sorted(unknown)}; allowed: {sorted(_CONFIG_KEYS)}")
    return cfg


HAND_MARGIN = 0.04
"""How far (m) beyond an object's footprint the open fingers reach around it: targets keep
this plus the clearance from every obstacle (:func:`~.obstacles.clear_targets`)."""


def config_shapes(table: dict[str, Any]) -> tuple[Any, ...]:
    """The shapes of the config's ``[obstacles]`` table: its boxes, cylinders, cones and ``file``."""
    return shapes_from_table(table) + load_obstacles(table.get("file"))


def _settle_steps(cfg: dict[str, Any]) -> int:
    """The config's ``settle_steps``: a non-negative integer (the default when absent)."""
    value = cfg.get("settle_steps", GenerationConfig.settle_steps)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise GenerationError(f"settle_steps must be a non-negative integer, got {value!r}")
    return value


def _skill_lead(cfg: dict[str, Any]) -> int | None:
    """The config's ``skill_lead``: ``"lag"`` (the source's tracking lag) or an integer in ``[0, MAX_SETTLE_STEPS]``."""
    value = cfg.get("skill_lead", "lag" if GenerationConfig.skill_lead is None else GenerationConfig.skill_lead)
    if value == "lag":
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SETTLE_STEPS:
        raise GenerationError(f"skill_lead must be 'lag' or an integer in [0, {MAX_SETTLE_STEPS}], got {value!r}")
    return value


def _visibility(cfg: dict[str, Any]) -> str:
    """The config's ``visibility``: one of :data:`~.visibility.VISIBILITY_MODES`."""
    value = cfg.get("visibility", GenerationConfig.visibility)
    if value not in VISIBILITY_MODES:
        raise GenerationError(f"visibility must be one of {list(VISIBILITY_MODES)}, got {value!r}")
    return value


def _generation_config(
    cfg: dict[str, Any], default_threshold: float, seed: int, default_metric: str = "centre"
) -> GenerationConfig:
    validate_config(cfg)  # the one place every key is checked (see config_schema)
    obstacles = None
    if cfg.get("obstacles"):
        o = cfg["obstacles"]
        obstacles = Obstacles(
            points=np.asarray(o["points"], float) if o.get("points") else None,
            boxes=config_shapes(o),
            clearance=float(o.get("clearance", 0.03)),
            insert_points=bool(o.get("insert_points", False)),
        )
    threshold = cfg.get("parse_threshold", default_threshold)
    manual = cfg.get("manual_segments")
    return GenerationConfig(
        parse_threshold=tuple(threshold) if isinstance(threshold, list) else float(threshold),
        manual_segments=tuple(tuple(r) for r in manual) if manual else None,
        motion_length=cfg.get("motion_length", "source"),
        parse_metric=cfg.get("parse_metric", default_metric),
        obstacles=obstacles,
        seed=seed,
        tracking_lag=None if cfg.get("tracking_lag") is None else int(cfg["tracking_lag"]),
        visibility=_visibility(cfg),
        settle_steps=_settle_steps(cfg),
        skill_lead=_skill_lead(cfg),
        ee_orientation=cfg.get("ee_orientation", GenerationConfig.ee_orientation),
        arm=load_arm_model(cfg["arm_model"]) if cfg.get("arm_model") is not None else None,
    )


def make_targets(args: GenerateArgs, workspace: Any) -> np.ndarray:
    """The run's target configurations (deterministic in the arguments)."""
    base = math.ceil(args.n / 9) if args.perturb else args.n
    if args.mode == "grid":
        targets = grid_targets(workspace, base)
    elif args.mode == "random":
        targets = random_targets(workspace, base, args.seed)
    else:
        raise GenerationError(f"mode must be 'grid' or 'random', got {args.mode!r}")
    if args.perturb:
        targets = perturb_targets(targets, workspace, float((args.config or {}).get("perturb_offset", 0.015)))
    targets = validate_targets(targets[: args.n], workspace)
    obstacles = (args.config or {}).get("obstacles")
    if obstacles and config_shapes(obstacles):
        # Objects on or beside an obstacle cannot be grasped clear of it: draw those again.
        margin = float(obstacles.get("clearance", 0.03)) + HAND_MARGIN
        targets = clear_targets(targets, workspace, config_shapes(obstacles), margin, args.seed)
    return targets


class _GenerationWorker:
    """A Ray actor of a generation run: the parsed sources, targets and config, kept for every task."""

    def __init__(self, parsed: list[ParsedSource], targets: np.ndarray, config: GenerationConfig) -> None:
        self.parsed, self.targets, self.config = parsed, targets, config

    def run(self, lo: int, hi: int) -> list[GeneratedDemo]:
        """The demos of targets ``lo .. hi - 1`` (the same as in a one-process run)."""
        return list(generate_batch(self.parsed, self.targets[:hi], self.config, start=lo))


@dataclass(frozen=True)
class GenerationSetup:
    """What a generation run reads before it generates anything (:func:`setup_generation`).

    Attributes:
        dataset: the source dataset.
        sources: its episodes as sources.
        workspace: the generation range the targets are drawn from (widened by ``object_yaw``).
        config: the generation config the run's arguments make.
        parsed: each source parsed and analysed (empty for a bimanual source).
        generator: the layout's generator (the single-arm core, or the two-arm one that runs each
            arm through it): what the run draws its demos from.
    """

    dataset: DemoDataset
    sources: list[SourceDemo]
    workspace: Workspace
    config: GenerationConfig
    parsed: list[ParsedSource]
    generator: DemoGenerator


def setup_generation(args: GenerateArgs, dataset: DemoDataset | None = None) -> GenerationSetup:
    """The source, config and parses that :func:`run_generation` generates ``args`` from.

    Public so that a tool can regenerate a stored demo exactly: the generated dataset's
    ``generation`` attribute is ``args.identity()``, and ``generate_one`` of the same parse,
    target and config gives its demo back (with what a dataset does not store, e.g. each
    frame's source frame).

    Args:
        args: the run.
        dataset: ``args.source`` already loaded (None: loaded here).

    Raises:
        DemoGenError: for bad input (unreadable source, bad config, a parse without skills).
    """
    ds = load_dataset(args.source) if dataset is None else dataset
    if ds.num_episodes == 0:
        raise DatasetError(f"{ds.path}: the source dataset has no episodes")
    sources = sources_from_dataset(ds)
    workspace = workspace_from_dataset(ds, "generation")
    config = dict(args.config or {})
    validate_config(config)
    if "object_yaw" in config:  # the orientation extension: targets turn the objects too
        workspace = widen_yaw(workspace, config["object_yaw"], str(ds.path))
    if "manual_segments" not in config and ds.attrs.get(keys.ATTR_MANUAL_SEGMENTS):
        # A dataset that carries its parse by hand (an imported DemoGen release: its parsing
        # frames) is parsed by it, unless the config says otherwise.
        config["manual_segments"] = ds.attrs[keys.ATTR_MANUAL_SEGMENTS]
    cfg = _generation_config(
        config,
        float(ds.attrs.get(keys.ATTR_PARSE_DISTANCE, 0.05)),
        args.seed,
        str(ds.attrs.get(keys.ATTR_PARSE_METRIC, "centre")),
    )
    if cfg.arm is not None and cfg.arm.env_id and cfg.arm.env_id != ds.info.env_id:
        raise GenerationError(
            f"arm_model {config['arm_model']}: identified in {cfg.arm.env_id}, but the source {ds.path} is of "
            f"{ds.info.env_id} (identify the arm in the source's env)"
        )
    if config.get("arm_simulation") not in (
        None,
        False,
    ):  # the robot's own arm, executed without the scene (demogen_gym.robots.arm_simulation)
        cfg = replace(cfg, arm=_simulated_arm(config["arm_simulation"], ds, sources[0]))
    if "adr" in config:  # disturbed demos; displaced objects stay in the generation range
        cfg = replace(cfg, adr=adr_config_from_table(config["adr"], workspace))
    if cfg.obstacles is not None:  # fused obstacle points are cropped as the env crops its clouds
        cfg = replace(cfg, obstacles=replace(cfg.obstacles, crop=env_crop(ds.info.env_id, ds.info.env_kwargs)))
    if len(ds.info.action_layout.arms) > 1:  # two arms: each arm through the core (generation.bimanual)
        from demogen_gym.generation.bimanual import BimanualGenerator

        return GenerationSetup(ds, sources, workspace, cfg, [], BimanualGenerator.from_dataset(ds, args.config))
    parsed = [parse_source(s, cfg) for s in sources]
    return GenerationSetup(ds, sources, workspace, cfg, parsed, SingleArmGenerator(tuple(parsed), cfg))


def _simulated_arm(setting: Any, ds: DemoDataset, source: SourceDemo) -> Any:
    """The config's ``arm_simulation`` (true or a table: env, fit, scales; or robot) as a checked arm twin.

    A table with ``robot`` is a robot model's twin (:mod:`demogen_gym.robots.robot_model_arm`), started
    at the source's first EE pose; its mean EE residual on the source (after the fit, with
    ``fit = true``) above ``max_residual`` (default
    :data:`~demogen_gym.robots.robot_model_arm.DEFAULT_MAX_RESIDUAL`, 5 mm) refuses generation, as does an
    env twin's fitted residual when its table sets ``max_residual``.
    """
    from demogen_gym.robots.arm_simulation import SimulatedArm, fit_twin

    table = setting if isinstance(setting, dict) else {}
    if "robot" in table:
        from demogen_gym.robots.robot_model_arm import twin_from_table

        return twin_from_table(table, source, f"source {ds.path}")
    env_id = table.get("env") or ds.info.env_id
    kwargs = dict(ds.info.env_kwargs) if env_id == ds.info.env_id else {}
    arm = SimulatedArm(env_id, kwargs, scales=tuple(table.get("scales", {}).items()), latency=table.get("latency", 0))
    if table.get("fit"):
        # fit_latency = K: the control latency is fitted too, 0 to K periods (a real controller's is unknown).
        latencies = range(table["fit_latency"] + 1) if "fit_latency" in table else None
        arm, error = fit_twin(arm, source, latencies=latencies)
        fitted = ", ".join(f"{name} x{factor:.3g}" for name, factor in arm.scales) + (
            f", latency {arm.latency}" if latencies is not None or arm.latency else ""
        )
        print(f"arm_simulation: twin fitted to source episode {source.index}: {fitted} ({error * 1e3:.2f} mm mean)")
        if "max_residual" in table and error > table["max_residual"]:
            raise GenerationError(
                f"arm_simulation: the fitted twin of {env_id} misses source {ds.path} by {error * 1e3:.2f} mm "
                f"(mean) > max_residual {table['max_residual'] * 1e3:.2f} mm: refusing to generate with it"
            )
    arm.check_source(source.agent_pos[0], f"source {ds.path}")  # a twin set wrong may rest elsewhere: after the fit
    return arm


def run_generation(
    args: GenerateArgs,
    out: str | Path,
    overwrite: bool = False,
    progress: bool = True,
    commit_every: int | None = None,
    commit_seconds: float = 1.0,
    workers: int = 1,
    ray_address: str | None = None,
    source: DemoDataset | None = None,
) -> int:
    """Generate ``args.n`` episodes into ``out``, resuming a partial ``out`` of the same run.

    The demos come from the library's :func:`~.pipeline.generate_batch` (batched where the
    config allows, the per-target seed rule of :func:`~.pipeline.target_seed`), so the
    output holds exactly ``generate(sources, targets, GenerationConfig(seed=args.seed))``.
    Episodes are committed by a writer thread (:class:`~demogen_gym.data.dataset.BufferedCommits`)
    every ``commit_seconds`` (the default), or ``commit_every`` at a time when given (1: a
    kill loses nothing but the episode being written); a kill loses at most the
    uncommitted episodes, which a rerun regenerates identically.

    With ``workers > 1`` (or a ``ray_address``) the targets are generated on Ray actors,
    :data:`~.pipeline.BATCH_TARGETS` per task, and written in index order: the output is
    the same for any number of workers. What is shipped: the parsed sources, the targets
    and the config once per worker, two integers per task; the demos come back through
    Ray's object store. ``source``: ``args.source`` already loaded (the command's input check
    loaded and checked it); None loads it.

    Returns:
        The number of episodes written by this call.

    Raises:
        DemoGenError: for bad input (unreadable source, missing labels, bad targets, a
            parse without skill segments, an ``out`` made by a different run).
    """
    refuse_self_overwrite(out, [args.source, *_named_files(args.config or {})], "--out")
    if commit_every is not None and commit_every <= 0:
        raise GenerationError(f"commit_every must be positive, got {commit_every}")
    if workers <= 0:
        raise GenerationError(f"workers must be positive, got {workers}")
    if uses_ray(workers, ray_address):
        start_ray(workers, ray_address)  # before any work: a missing extra is said at once
    setup = setup_generation(args, source)
    ds, sources, workspace = setup.dataset, setup.sources, setup.workspace
    cfg, generator = setup.config, setup.generator
    on_ray = uses_ray(workers, ray_address)
    if on_ray and not isinstance(generator, SingleArmGenerator):
        raise GenerationError("bimanual generation runs in one process: use --workers 1")
    try:
        print(generator.describe())
        targets = make_targets(args, workspace)

        out = Path(out)
        identity = args.identity()
        digests = input_digests(args, ds)
        if out.exists() and not overwrite:
            writer = DemoWriter.open(out)
            stored = load_dataset(out, repair=True).attrs
            previous = stored.get(keys.ATTR_GENERATION)
            try:
                if previous != identity:
                    raise DatasetError(
                        f"{out}: exists and was made by a different run ({previous}); use --overwrite or another --out"
                    )
                _check_inputs_unchanged(out, args, stored.get(ATTR_INPUT_DIGESTS), digests)
            except BaseException:
                writer.close()
                raise
        else:
            # Every attribute a rerun checks is set before the output appears (a kill at any
            # moment must leave an output that the same command resumes). The generation range is
            # the one the targets were drawn from (widened by object_yaw).
            boxes = cfg.obstacles.boxes if cfg.obstacles is not None and cfg.obstacles.boxes else ()
            attrs = generated_attrs(ds, workspace, boxes)
            attrs[ATTR_INPUT_DIGESTS] = digests
            writer = DemoWriter.create(
                out, generated_info(ds), overwrite=True, attrs={**attrs, keys.ATTR_GENERATION: identity}
            )
        with writer:
            done = writer.num_episodes
            labels = {s.index: s.first_frame_labels for s in sources}
            bar = tqdm(total=len(targets), initial=done, desc="generate", unit="demo", disable=not progress)
            with BufferedCommits(writer, every=commit_every, seconds=commit_seconds) as commits:
                if on_ray:  # the single-arm core's batches on Ray actors
                    chunks = [
                        (lo, min(lo + BATCH_TARGETS, len(targets))) for lo in range(done, len(targets), BATCH_TARGETS)
                    ]
                    init = (list(generator.parsed), targets, cfg)
                    with actor_pool(_GenerationWorker, workers, ray_address, init) as pool:
                        # ActorPool.map yields in submission order: episode i is written i-th.
                        results = pool.map(lambda actor, c: actor.run.remote(*c), chunks)
                        _write_demos((d for chunk in results for d in chunk), done, labels, commits, bar)
                else:
                    _write_demos(generator.demos(targets, start=done), done, labels, commits, bar)
            bar.close()
            written = writer.num_episodes - done
        return written
    finally:
        close_arm = getattr(cfg.arm, "close", None)  # a simulated arm holds an env
        if close_arm is not None:
            close_arm()


def _write_demos(demos: Any, start: int, labels: dict[int, np.ndarray], commits: BufferedCommits, bar: tqdm) -> None:
    for i, demo in enumerate(demos, start=start):
        commits.add(episode_from_generated(demo, labels[demo.source_index], seed=i))
        bar.update(1)


def main(argv: list[str] | None = None) -> int:
    """Command line of ``scripts/generate.py``."""
    parser = argparse.ArgumentParser(description="DemoGen: generate spatially augmented demos from source demos.")
    parser.add_argument("--source", required=True, help="source dataset (.zarr from scripts/collect.py)")
    parser.add_argument("--n", type=int, default=100, help="number of generated demos")
    parser.add_argument("--mode", choices=("grid", "random"), default="random", help="target layout")
    parser.add_argument("--perturb", action="store_true", help="each target x a 3x3 grid of +-1.5 cm (paper)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--config",
        default=None,
        help="TOML/JSON with parse_threshold, manual_segments, motion_length, obstacles, perturb_offset, tracking_lag, "
        "visibility, ee_orientation, arm_model, arm_simulation, settle_steps, skill_lead, object_yaw, adr",
    )
    parser.add_argument("--out", required=True, help="output .zarr (resumed if it exists from the same run)")
    parser.add_argument("--overwrite", action="store_true", help="start over even if --out exists")
    parser.add_argument(
        "--commit-every",
        type=int,
        default=None,
        help="episodes per commit (1: a kill loses only the episode being written); default: by time",
    )
    parser.add_argument(
        "--commit-seconds",
        type=float,
        default=1.0,
        help="commit the finished episodes at least this often (s; a kill loses at most this much work)",
    )
    add_worker_args(parser)
    a = parser.parse_args(argv)
    positive_arg(parser, "--n", a.n)
    positive_arg(parser, "--workers", a.workers)
    seed_arg(parser, "--seed", a.seed)
    positive_arg(parser, "--commit-every", a.commit_every)
    if not a.commit_seconds > 0:
        parser.error(f"--commit-seconds must be positive, got {a.commit_seconds}")

    def body() -> int:
        config = load_config(a.config) if a.config else None
        args = GenerateArgs(a.source, a.n, a.mode, a.perturb, a.seed, config)
        written = run_generation(
            args,
            a.out,
            a.overwrite,
            commit_every=a.commit_every,
            commit_seconds=a.commit_seconds,
            workers=a.workers,
            ray_address=a.ray_address,
            source=checked_input(a, a.source),
        )
        episodes, steps = dataset_size(a.out)  # (not a whole read of what was just written and checked)
        print(f"{a.out}: {episodes} episodes ({written} written now), {steps} obs-action pairs")
        return 0

    return run_command(body)
