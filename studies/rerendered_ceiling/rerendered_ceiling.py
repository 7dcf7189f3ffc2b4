"""The re-rendering ceiling of the synthesis: DemoGen's own demos with the simulator's observations.

DemoGen synthesises the observations of each generated demo from the source's (no robot, no
rendering). To tell how much of a DemoGen policy's miss is observation fidelity and how much
lies in the demos' actions (one source's trajectory, transformed), this replays the table's
DemoGen dataset of a task open-loop in the simulator, records what the env observes along
each demo (the rendered point cloud and the measured proprio, before each action: what a
MimicGen-style re-rendering would store), and trains and evaluates DP3 on that dataset exactly
as the table's DemoGen cell (same demos and actions, config, budget, seed and evaluation
episodes). The two cells differ only in where the observations come from:

* synthetic (the table's DemoGen cell) below rendered: the synthesis costs that much;
* the two equal: observation fidelity is not what limits the task; the demos' actions are.

``--observation cloud`` / ``proprio`` tell the two inputs apart: the rendered point clouds with
the synthetic proprio, or the measured proprio with the synthetic clouds (the same demos,
frame for frame), trained and evaluated the same way; ``position`` / ``orientation`` take only
the EE positions / quaternions of the measured proprio (everything else synthetic). The cost
split between what the policy sees of the scene and what it reads of its own EE says which
half of the synthesis a fidelity fix has to improve. ``robot`` / ``objects`` split the cloud
the same way (with the synthetic proprio): the rendered cloud with its object points / its
robot points replaced by the synthesis's (the simulator's labels say which rendered point is
which, the synthesis's own segmentation which synthetic point is: :func:`synthesis_labels`).
``robot_shape`` is ``robot`` with the rendered robot points moved rigidly by each frame's
synthetic EE pose times the inverse of the measured one: the rendered hand's shape (which of
it the camera sees, how it is sampled, the fingers) at the pose the synthesis gives it. Equal
to ``robot``: the synthetic robot points cost through their shape; equal to the synthetic
cell: through their pose. ``robot_pose`` is the converse and needs no rendered point: the
synthetic cloud with its robot points carried from the synthetic EE pose to the measured one,
what a synthesis that predicted the arm's pose exactly would give.

Usage:
    python studies/rerendered_ceiling/rerendered_ceiling.py --env PickCube [--seed 0] \\
        [--observation rendered|cloud|proprio|position|orientation|robot|objects|robot_shape|robot_pose]
    python studies/rerendered_ceiling/rerendered_ceiling.py --env PickCube --robot-gap
    python studies/rerendered_ceiling/rerendered_ceiling.py --report-only

Needs the table's data and DemoGen cell (``sim_table.py --quick --min-epochs 1``). Writes the
re-rendered dataset under ``data/rerendered/``, the cell file under
``studies/rerendered_ceiling/results/`` (a rerun skips a finished cell) and the section of this
study's README.md from those files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
if not __package__:  # run as a file (python studies/X/X.py): the root makes `benchmarks` importable
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))  # sim_table and its package, `simtable`
import sim_table  # noqa: E402
from simtable import core  # noqa: E402

from benchmarks._results import commit, write_section  # noqa: E402
from demogen_gym.data import keys  # noqa: E402
from demogen_gym.data.dataset import DemoWriter, Episode, load_dataset  # noqa: E402
from demogen_gym.data.layout import Layout  # noqa: E402
from demogen_gym.geometry.pointcloud import farthest_point_sample  # noqa: E402
from demogen_gym.geometry.pose import invert, pose_to_matrix  # noqa: E402

SECTION = "Re-rendering ceiling of the synthesis"
OUT = HERE / "results"
README = HERE / "README.md"
DATA = ROOT / "data" / "rerendered"
RUNS = ROOT / "runs" / "rerendered"
COMMAND = (
    "python studies/rerendered_ceiling/rerendered_ceiling.py --env TASK --seed K [--observation MODE]; "
    "python studies/rerendered_ceiling/rerendered_ceiling.py --env TASK --robot-gap; "
    "python studies/rerendered_ceiling/rerendered_ceiling.py --report-only"
)
OBSERVATIONS = (
    "rendered",
    "cloud",
    "proprio",
    "position",
    "orientation",
    "robot",
    "objects",
    "robot_shape",
    "robot_pose",
)
"""What the trained dataset takes from the re-rendering: everything, the clouds alone, the proprio alone, of
the proprio only the EE positions / only the EE orientations (quaternions), of the cloud only the robot's
points / only the objects' (:func:`part_cloud`), the rendered robot points carried rigidly from the measured
EE pose to the synthetic one (the rendered hand's shape at the synthesis's pose), or the synthetic cloud with
its robot points carried from the synthetic EE pose to the measured one (the synthesis's hand at the real
pose: what a synthesis that knew the arm's true pose would give)."""
PARTS = ("robot", "objects", "robot_shape", "robot_pose")


def table_plan(task: str, seed: int, setting: str = "demogen") -> core.Plan:
    """The 1-epoch table's plan of ``task``'s ``setting`` cells up to ``seed``."""
    args = ["--quick", "--min-epochs", "1", "--env", task, "--seeds", str(seed + 1), "--settings", setting]
    return sim_table.plan_from_args(sim_table.build_parser().parse_args(args))


def table_successes(task: str, seed: int, setting: str, budget: int) -> int | None:
    """The successes of the table's ``setting`` cell (``budget``: the floor table's resolved one), or None.

    Read from the cell files alone: the floor table's file, else, where the floor leaves the
    budget as it is, the flat table's (the same cell).
    """
    plan = table_plan(task, seed, setting)
    cell = next(c for c in plan.cells() if c.seed == seed)
    record = core.cached_cell(plan, core.RESULTS_DIR, cell)  # identities from the committed manifest
    return None if record is None else int(record["eval"]["successes"])


def rerender(generated: Path, out: Path) -> dict[str, Any]:
    """Replay every demo of ``generated`` and write it to ``out`` with the simulator's observations.

    Each demo resets to its target configuration (held to the generation range, as in
    validation) with its index as the reset seed; frame ``t`` stores the observation taken
    before action ``t``. Returns the counts and the replays' success.
    """
    import gymnasium as gym

    ds = load_dataset(generated)
    drop = ("terminate_on_success", "workspace", "point_labels")
    kwargs = {k: v for k, v in ds.info.env_kwargs.items() if k not in drop}
    # The simulator's per-point labels are kept too: the part mixes (`robot`, `objects`) take one part of
    # the cloud from the re-rendering by them. They do not change the cloud.
    env = gym.make(ds.info.env_id, workspace="generation", terminate_on_success=False, point_labels=True, **kwargs)
    writer = DemoWriter.create_like(out, ds)
    names, target_key = ds.info.object_names, keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]
    successes, t0 = 0, time.perf_counter()
    try:
        for i in range(ds.num_episodes):
            ep = ds.episode(i)
            poses = dict(zip(names, np.asarray(ep.extras[target_key]).tolist(), strict=True))
            obs, _ = env.reset(seed=i, options={keys.OPT_OBJECT_POSES: poses, keys.OPT_CHECK_RANGE: False})
            clouds, proprio, labels, success = [], [], [], False
            for action in ep.action:
                clouds.append(obs[keys.POINT_CLOUD])
                proprio.append(obs[keys.AGENT_POS])
                labels.append(obs[keys.POINT_LABELS])
                obs, _, _, _, info = env.step(action)
                success = success or bool(info[keys.IS_SUCCESS])
            successes += success
            writer.append(
                type(ep)(
                    point_cloud=np.asarray(clouds, np.float32),
                    agent_pos=np.asarray(proprio, np.float32),
                    action=ep.action,
                    point_labels=np.asarray(labels, np.int32),
                    initial_object_poses=ep.initial_object_poses,
                    first_frame_labels=ep.first_frame_labels,
                    seed=i,
                    extras=ep.extras,
                    step_extras=ep.step_extras,
                )
            )
    finally:
        writer.close()
        env.close()
    return {"episodes": ds.num_episodes, "replay_successes": successes, "seconds": time.perf_counter() - t0}


def mix(synthetic: Path, rendered: Path, out: Path, rendered_part: str) -> int:
    """Write ``out``: the demos of ``synthetic`` with ``rendered``'s clouds, proprio, EE positions or EE quaternions.

    ``rendered_part`` is one of :data:`OBSERVATIONS` but ``"rendered"``; the EE pose parts are
    located by the proprio layout (every arm's, for a bimanual one); the cloud's parts by the
    rendered labels and :func:`synthesis_labels` (:func:`part_cloud`).

    Returns:
        For a part mix, the number of frames where the synthesis had no point of a replaced part.

    Raises:
        ValueError: the two datasets are not the same demos (episode count, actions), or a part mix
            of a rendered dataset without labels.
    """
    syn, ren = load_dataset(synthetic), load_dataset(rendered)
    if syn.num_episodes != ren.num_episodes:
        raise ValueError(f"{rendered}: {ren.num_episodes} episodes, {synthetic} has {syn.num_episodes}")
    # A part mix reads each synthetic demo once, with its labels (the regeneration loads it anyway).
    episodes = (
        synthesis_labels(synthetic)
        if rendered_part in PARTS
        else ((syn.episode(i), None) for i in range(syn.num_episodes))
    )
    layout, missing = syn.info.agent_pos_layout, 0
    writer = DemoWriter.create_like(out, syn)
    try:
        for i, (a, syn_labels) in enumerate(episodes):
            b = ren.episode(i)
            if not np.array_equal(a.action, b.action):
                raise ValueError(f"{rendered}: episode {i}'s actions are not those of {synthetic}")
            if rendered_part == "robot_pose":  # the synthetic cloud alone, its hand at the measured pose
                moved = carried_robot(a.point_cloud, syn_labels, a.agent_pos, b.agent_pos, layout)
                writer.append(dataclasses.replace(a, point_cloud=moved))
            elif syn_labels is not None:
                if b.point_labels is None:
                    raise ValueError(f"{rendered}: no per-point labels (re-render it: this script records them)")
                clouds, moved = [], b.point_cloud
                if rendered_part == "robot_shape":
                    moved = carried_robot(b.point_cloud, b.point_labels, b.agent_pos, a.agent_pos, layout)
                keep = "objects" if rendered_part == "objects" else "robot"
                for t in range(a.length):
                    frame, gone = part_cloud(moved[t], b.point_labels[t], a.point_cloud[t], syn_labels[t], keep)
                    clouds.append(frame)
                    missing += gone > 0
                writer.append(dataclasses.replace(a, point_cloud=np.asarray(clouds, np.float32)))
            elif rendered_part == "cloud":
                writer.append(dataclasses.replace(a, point_cloud=b.point_cloud))
            elif rendered_part == "proprio":
                writer.append(dataclasses.replace(a, agent_pos=b.agent_pos))
            else:
                agent = np.array(a.agent_pos)
                for part in layout.pose_parts:
                    cols = part.position if rendered_part == "position" else part.quaternion
                    agent[:, cols] = b.agent_pos[:, cols]
                writer.append(dataclasses.replace(a, agent_pos=agent))
    finally:
        writer.close()
    return missing


def synthesis_labels(
    generated: Path, episodes: Iterable[int] | None = None
) -> Iterator[tuple[Episode, NDArray[np.int32]]]:
    """Per demo of ``generated`` (or of its ``episodes``), the demo and the ``(T, N)`` part of every point.

    The part is 0 for the robot, ``k`` for object ``k``.

    The synthesis moves each point of a source frame with its segment (:mod:`~demogen_gym.generation.
    observation_synthesis`), but a dataset stores neither the segments nor the source frame of each
    output frame. So each demo is generated again from the run its dataset names (its ``generation``
    attribute: the same source, config and target) and its labels are the source analysis's segment
    of each point at that frame's source frame. Only the demos asked for are generated again.

    Raises:
        ValueError: a regenerated demo is not the stored one (another source, config or code).
    """
    from demogen_gym.cli.generate import GenerateArgs, setup_generation
    from demogen_gym.generation.pipeline import SingleArmGenerator, generate_one, target_seed

    ds = load_dataset(generated)
    run_args = ds.attrs.get(keys.ATTR_GENERATION)
    if not run_args:
        raise ValueError(f"{generated}: no {keys.ATTR_GENERATION!r} attribute: not a generated dataset")
    # The identity may hold more than the arguments (an arm model's file digest): take the arguments.
    fields = {f.name for f in dataclasses.fields(GenerateArgs)}
    setup = setup_generation(GenerateArgs(**{k: v for k, v in run_args.items() if k in fields}))
    if not isinstance(setup.generator, SingleArmGenerator) or setup.config.visibility != "none":
        raise ValueError(f"{generated}: part labels need the plain one-arm synthesis (every point kept)")
    parsed = {p.source.index: p for p in setup.parsed}
    target_key = keys.META_TARGET_OBJECT_POSES.split("/", 1)[1]
    source_key = keys.META_SOURCE_INDEX.split("/", 1)[1]
    for i in range(ds.num_episodes) if episodes is None else episodes:
        ep = ds.episode(i)
        # The planner seed of the demo's own target (its episode seed is its index in the generation run).
        one = dataclasses.replace(setup.config, seed=target_seed(setup.config.seed, ep.seed), adr=None)
        p = parsed[int(ep.extras[source_key])]
        demo = generate_one(p, np.asarray(ep.extras[target_key], float), one)
        same = demo.actions.shape == ep.action.shape and np.allclose(demo.actions, ep.action, atol=1e-5)
        if not same or not np.allclose(demo.point_clouds, ep.point_cloud, atol=1e-4):
            raise ValueError(f"{generated}: episode {i} generated again is not the stored demo")
        yield ep, p.analysis.group[demo.source_frame].astype(np.int32)


def part_cloud(
    rendered: NDArray[np.float32],
    rendered_labels: NDArray[np.int32],
    synthetic: NDArray[np.float32],
    synthetic_labels: NDArray[np.int32],
    keep: str,
) -> tuple[NDArray[np.float32], int]:
    """One frame's rendered cloud with the part other than ``keep`` taken from the synthetic cloud.

    The rendered cloud's layout stays: each of its object-``k`` slots (``keep="robot"``) or robot
    slots (``keep="objects"``) gets a point of the synthetic cloud's same part, farthest-point
    sampled to the slot count (repeated where the synthesis has fewer). So both mixes have the
    rendered part counts, and only where the replaced part's points lie comes from the synthesis.

    Returns:
        The mixed ``(N, D)`` cloud, and the number of parts the synthesis had no point of (their
        slots keep the rendered points).
    """
    out = np.array(rendered, copy=True)
    parts = [0] if keep == "objects" else [int(k) for k in np.unique(rendered_labels) if k > 0]
    missing = 0
    for k in parts:
        slots = np.flatnonzero(rendered_labels == k)
        mine = synthetic[synthetic_labels == k]
        if len(mine) == 0:
            missing += 1
            continue
        out[slots] = mine[farthest_point_sample(mine, len(slots))]
    return out, missing


def carried_robot(
    cloud: NDArray[np.float32],
    labels: NDArray[np.int32],
    at: NDArray[np.float32],
    to: NDArray[np.float32],
    layout: Layout,
) -> NDArray[np.float32]:
    """``(T, N, D)`` ``cloud`` with its robot points (label 0) moved rigidly from one EE pose to another.

    Each frame's robot points take ``B_t · A_t^-1``, ``A_t`` / ``B_t`` the EE poses of the proprio
    ``at`` (where the hand is in ``cloud``) / ``to`` (the first arm's, by the proprio ``layout``).
    """
    pose = layout.pose_parts[0].slice  # position then quaternion, as pose_to_matrix reads them
    change = pose_to_matrix(np.asarray(to, float)[:, pose]) @ invert(pose_to_matrix(np.asarray(at, float)[:, pose]))
    out = np.array(cloud, copy=True)
    xyz = np.einsum("tij,tnj->tni", change[:, :3, :3], out[..., :3].astype(float)) + change[:, None, :3, 3]
    robot = labels == 0
    out[..., :3][robot] = xyz[robot]
    return out


def robot_gap(generated: Path, rendered: Path, demo_every: int = 15, frame_every: int = 5) -> dict[str, Any]:
    """How far the synthetic robot points lie from the rendered ones, as rendered and carried to the synthetic pose.

    Over every ``demo_every``-th demo and its every ``frame_every``-th frame: the mean distance from
    each rendered robot point to the nearest synthetic robot point, once as rendered and once
    after :func:`carried_robot` (the rendered hand at the synthetic EE pose: what is left is the
    shape's share, the rest the pose's), and the EE position distance. Median and p90 in mm.
    """
    from scipy.spatial import cKDTree

    syn, ren = load_dataset(generated), load_dataset(rendered)
    layout, rows = syn.info.agent_pos_layout, []
    pos = layout.pose_parts[0].position
    sampled = range(0, syn.num_episodes, demo_every)
    for i, (a, labels) in zip(sampled, synthesis_labels(generated, sampled), strict=True):
        b = ren.episode(i)
        carried = carried_robot(b.point_cloud, b.point_labels, b.agent_pos, a.agent_pos, layout)
        for t in range(0, a.length, frame_every):
            tree, robot = cKDTree(a.point_cloud[t][labels[t] == 0, :3]), b.point_labels[t] == 0
            rows.append(
                (
                    tree.query(b.point_cloud[t][robot, :3])[0].mean(),
                    tree.query(carried[t][robot, :3])[0].mean(),
                    np.linalg.norm(a.agent_pos[t, pos] - b.agent_pos[t, pos]),
                )
            )
    mm = 1000 * np.asarray(rows)
    names = ("rendered_mm", "carried_mm", "ee_position_mm")
    return {
        "frames": len(rows),
        "demo_every": demo_every,
        "frame_every": frame_every,
        **{n: [float(np.median(mm[:, j])), float(np.percentile(mm[:, j], 90))] for j, n in enumerate(names)},
    }


def cell_name(seed: int, observation: str) -> str:
    """The cell file's stem: ``seed{K}`` for the rendered observations, ``seed{K}_{observation}`` for a mix."""
    return f"seed{seed}" if observation == "rendered" else f"seed{seed}_{observation}"


def rendered_path(task_name: str, generated: Path) -> Path:
    """Where the re-rendering of the generated dataset ``generated`` of task ``task_name`` is kept."""
    return DATA / task_name / f"{generated.stem}.rendered.zarr"


def gap_cell(task: str) -> dict[str, Any]:
    """:func:`robot_gap` of ``task``'s table DemoGen data and their re-rendering (computed or read)."""
    plan = table_plan(task, 0)
    name = core.short(plan.tasks[0])
    target = OUT / name / "robot_gap.json"
    if target.is_file():
        return json.loads(target.read_text())
    data = core.cached_data(plan, core.DATA_DIR, plan.tasks[0])
    generated = Path(data["generated_ok"]["path"]) if "generated_ok" in data else None
    rendered = None if generated is None else rendered_path(name, generated)
    if rendered is None or not rendered.with_suffix(".json").is_file():
        raise SystemExit(f"rerendered_ceiling.py: error: {name}'s DemoGen data are not re-rendered yet (run a cell)")
    record = {"task": plan.tasks[0], "commit": commit(), "generated": str(generated), **robot_gap(generated, rendered)}
    core.write_json(target, record)
    return record


def run(task: str, seed: int, observation: str = "rendered") -> dict[str, Any]:
    """The re-rendered cell of ``task``, ``seed`` and ``observation`` (computed, or read from its file)."""
    plan = table_plan(task, seed)
    name = core.short(plan.tasks[0])
    target = OUT / name / f"{cell_name(seed, observation)}.json"
    if target.is_file():
        return json.loads(target.read_text())
    cell = next(c for c in plan.cells() if c.seed == seed)
    data = core.cached_data(plan, core.DATA_DIR, cell.task)
    if not all(n in data for n in core.EPOCH_DATASETS):
        raise SystemExit(
            f"rerendered_ceiling.py: error: the table's data of {name} are not built (sim_table.py "
            "--quick --min-epochs 1 --prepare-only)"
        )
    # The table's current cell (the 1-epoch table's; a cell of the same identity is taken over as same_as).
    table_cell = core.cached_cell(plan, core.RESULTS_DIR, cell, data)
    if table_cell is None:
        raise SystemExit(f"rerendered_ceiling.py: error: the table's DemoGen cell of {name}, seed {seed}, is not done")
    generated = Path(data["generated_ok"]["path"])
    dataset = rendered_path(name, generated)
    stats_path = dataset.with_suffix(".json")
    if stats_path.is_file():
        stats = json.loads(stats_path.read_text())
    else:
        stats = rerender(generated, dataset)
        stats_path.write_text(json.dumps(stats) + "\n")  # after the dataset: its presence says the dataset is whole
    if observation != "rendered":
        rendered, dataset = dataset, DATA / name / f"{generated.stem}.rendered_{observation}.zarr"
        done = dataset.with_suffix(".done")
        if not done.is_file():
            missing = mix(generated, rendered, dataset, observation)
            done.write_text(json.dumps({"frames_missing_a_part": missing}) + "\n")  # after the dataset, as above
        if observation in PARTS:
            stats = {**stats, **json.loads(done.read_text())}
    budget = core.resolved_budget(plan, cell, data)
    folder = RUNS / name / cell_name(seed, observation)
    result = core.train([str(dataset)], folder, plan.config(), budget, seed, plan.device, progress=False)
    report = core.evaluate(
        cell.task,
        str(folder / "ckpt.pt"),
        plan.episodes,
        plan.eval_seed,
        max_episode_steps=plan.max_episode_steps,
        progress=False,
        hold_out=core.hold_outs(cell.task, plan.n_generated(cell.task)),  # the table's episodes
    )
    record = {
        "task": cell.task,
        "seed": seed,
        "observation": observation,
        "commit": commit(),
        "budget": budget,
        "dataset": {**stats, "generated": str(generated)},
        "train": {"steps": result.steps, "seconds": result.seconds, "final_loss": float(np.mean(result.losses[-50:]))},
        "eval": {
            "successes": int(sum(r.success for r in report.results)),
            "episodes": report.episodes,
            "per_episode": [int(r.success) for r in report.results],
        },
        "table_cell": {
            "file": f"{name}/{core.cell_stem(plan, cell)}.json",
            "successes": table_cell["eval"]["successes"],
            "final_loss": table_cell["train"]["final_loss"],
        },
    }
    core.write_json(target, record)
    return record


def section(records: list[dict[str, Any]], gaps: Sequence[dict[str, Any]] = ()) -> str:
    """The README section body from the cell files (one row per task and seed) and the robot-gap files."""
    lines = [
        "The table's DemoGen demos of a task (same actions), once with their synthetic observations (the table's "
        "1-epoch DemoGen cell) and once with the observations the simulator renders along them (every demo "
        "replayed open-loop; the rendered cloud and measured proprio before each action), DP3 trained and evaluated "
        "identically (config, budget, seed, the 20 evaluation episodes). The difference is what the synthesis "
        "costs; what both miss lies in the demos' actions. The two mixed columns take one input from the "
        "re-rendering and the other from the synthesis (`--observation cloud` / `proprio`): which half of the "
        "synthesis costs the successes; the next two take of the proprio only the EE positions / only the EE "
        "quaternions from the re-rendering (`--observation position` / `orientation`); the next two, with the "
        "synthetic proprio, take of the cloud only the robot's points / only the objects' from the re-rendering, "
        "the other part from the synthesis (`--observation robot` / `objects`: the rendered cloud's slots of the "
        "other part refilled with the synthesis's points of it, farthest-point sampled; which point is which, by "
        "the simulator's labels and the synthesis's own segmentation); the next, the rendered robot points moved "
        "rigidly from each frame's measured EE pose to its synthetic one (`--observation robot_shape`: the rendered "
        "hand's shape at the synthesis's pose); the last, the converse: the synthetic cloud with its robot points "
        "carried from the synthetic EE pose to the measured one (`--observation robot_pose`: the synthesis's hand "
        "at the real pose).",
        "",
        "| task | seed | budget (pairs) | synthetic observations | rendered observations | rendered cloud, "
        "synthetic proprio | synthetic cloud, rendered proprio | rendered EE position only | rendered EE "
        "orientation only | rendered robot points only | rendered object points only | rendered robot points "
        "at the synthetic EE pose | synthetic robot points at the measured EE pose | 25 sources (table) | "
        "replays that succeed | re-render (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows: dict[tuple[str, int], dict[str, dict[str, Any]]] = {}
    for r in records:
        rows.setdefault((r["task"], r["seed"]), {})[r.get("observation", "rendered")] = r

    def successes(cells: dict[str, dict[str, Any]], observation: str) -> str:
        r = cells.get(observation)
        return "…" if r is None else f"{r['eval']['successes']}/{r['eval']['episodes']}"

    for (task, seed), cells in sorted(rows.items(), key=lambda kv: (core.short(kv[0][0]), kv[0][1])):
        any_cell = next(iter(cells.values()))
        ev, tc, ds = any_cell["eval"], any_cell["table_cell"], any_cell["dataset"]
        real = table_successes(task, seed, "sources25", any_cell["budget"])
        real_text = "…" if real is None else f"{real}/{ev['episodes']}"
        lines.append(
            f"| {core.short(task)} | {seed} | {any_cell['budget']:,} | {tc['successes']}/{ev['episodes']} | "
            f"{successes(cells, 'rendered')} | {successes(cells, 'cloud')} | {successes(cells, 'proprio')} | "
            f"{successes(cells, 'position')} | {successes(cells, 'orientation')} | "
            f"{successes(cells, 'robot')} | {successes(cells, 'objects')} | {successes(cells, 'robot_shape')} | "
            f"{successes(cells, 'robot_pose')} | "
            f"{real_text} | {ds['replay_successes']}/{ds['episodes']} | {ds['seconds']:.0f} |"
        )
    if gaps:
        lines += [
            "",
            "The synthetic robot points against the rendered ones (`--robot-gap`: every 15th demo, every 5th frame; "
            "the mean distance from each rendered robot point to the nearest synthetic one, median / p90): as "
            "rendered, and with the rendered points carried to the synthetic EE pose first (what is left is the "
            "hand's shape, the difference its pose); and the EE position's distance.",
            "",
            "| task | frames | as rendered (mm) | carried to the synthetic EE pose (mm) | EE position (mm) |",
            "|---|---|---|---|---|",
        ]
        for g in sorted(gaps, key=lambda g: core.short(g["task"])):
            lines.append(
                f"| {core.short(g['task'])} | {g['frames']} | "
                + " | ".join(f"{g[k][0]:.1f} / {g[k][1]:.1f}" for k in ("rendered_mm", "carried_mm", "ee_position_mm"))
                + " |"
            )
    commits = sorted({r["commit"] for r in [*records, *gaps]})
    lines += [
        "",
        f"Commit(s): {', '.join(commits)}; table cells from `benchmarks/results/sim_table/quick/`.",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring); returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", nargs="*", default=[], help="tasks (short names or ids)")
    parser.add_argument("--seed", type=int, default=0, help="the training seed (the table cell's)")
    parser.add_argument(
        "--observation", choices=OBSERVATIONS, default="rendered", help="what comes from the re-rendering"
    )
    parser.add_argument("--report-only", action="store_true", help="write the section from the cell files")
    parser.add_argument(
        "--robot-gap", action="store_true", help="measure the synthetic robot points against the re-rendered ones"
    )
    args = parser.parse_args(argv)
    if not args.env and not args.report_only:
        parser.error("give --env TASK ... or --report-only")
    for task in args.env:
        try:
            core.resolve_task(task)
        except ValueError as err:
            parser.error(str(err))
    for task in args.env if args.robot_gap else ():
        g = gap_cell(task)
        print(
            f"{core.short(g['task'])}: robot points {g['rendered_mm'][0]:.1f} mm as rendered, "
            f"{g['carried_mm'][0]:.1f} mm carried to the synthetic pose ({g['frames']} frames)",
            flush=True,
        )
    for task in args.env if not args.robot_gap else ():
        r = run(task, args.seed, args.observation)
        print(
            f"{core.short(r['task'])} seed {r['seed']}: {args.observation} "
            f"{r['eval']['successes']}/{r['eval']['episodes']}, "
            f"synthetic {r['table_cell']['successes']}/{r['eval']['episodes']}",
            flush=True,
        )
    records = [json.loads(p.read_text()) for p in sorted(OUT.glob("*/seed*.json"))]
    gaps = [json.loads(p.read_text()) for p in sorted(OUT.glob("*/robot_gap.json"))]
    if records:
        write_section(SECTION, COMMAND, section(records, gaps), README)
    print(f"{len(records)} cell(s) -> section {SECTION!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
