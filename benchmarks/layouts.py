"""Generation through a non-8-D layout: a 31-D hand dataset against the 8-D source it was made from.

The 31-D dataset is a real collected PickCube episode whose gripper entry is replaced by 24
finger joints that flex with the gripper (each at its own scale, plus a small per-joint
wobble, so that a copy is told apart from a recomputation), stored with the
``DEXTEROUS_HAND(24)`` layouts. Both are generated for the same random targets with the
default config; the script measures how far the 31-D demos' hand pose, proprio pose and
clouds are from the 8-D demos' (0 expected: the layout only says where the pose is), where
the fingers come from, and the generation time of each.

Run: ``.venv/bin/python -m benchmarks.layouts --n 100 --workdir /tmp/layouts``; writes
``benchmarks/results/layouts/layouts.json`` and the "Layouts" section of ``benchmarks/results/layouts.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from benchmarks._results import RESULTS, write_section
from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, Episode, load_dataset
from demogen_gym.data.layout import DEXTEROUS_HAND
from demogen_gym.experts.collect import collect
from demogen_gym.generation import GenerationConfig, generate
from demogen_gym.generation.dataset_io import sources_from_dataset, workspace_from_dataset
from demogen_gym.generation.target_configurations import random_targets

FINGERS = 24
HAND = DEXTEROUS_HAND(FINGERS)
SCALES = np.linspace(0.2, 1.5, FINGERS)
DEX_ENV_ID = "DemoGen/FakeDexterousPickCube-v0"
"""Not registered: SyntheticDemoEnv takes such a dataset's spaces from its data."""
OUT = Path(__file__).with_name("results") / "layouts" / "layouts.json"


def fingers(flex: NDArray[np.floating], phase: float) -> NDArray[np.float64]:
    """``(T, 24)`` finger joints flexing with ``flex`` in [0, 1], plus a per-joint wobble."""
    t = len(flex)
    wobble = 0.01 * np.sin(0.37 * np.arange(t)[:, None] + np.arange(FINGERS)[None] + phase)
    return np.outer(flex, SCALES) + wobble


def to_dexterous(ep: Episode) -> Episode:
    """A single-arm episode as a 31-D hand episode (fingers from the gripper command / opening)."""
    action = np.concatenate([ep.action[:, :7], fingers((ep.action[:, 7] + 1) / 2, 0.0)], 1)
    agent = np.concatenate([ep.agent_pos[:, :7], fingers(1 - ep.agent_pos[:, 7], 1.0)], 1)
    return Episode(
        ep.point_cloud,
        agent.astype(np.float32),
        action.astype(np.float32),
        ep.initial_object_poses,
        ep.first_frame_labels,
        ep.seed,
        ep.point_labels,
    )


def write_dexterous(source: Path, out: Path) -> Path:
    """The 31-D hand dataset of every episode of ``source`` (its workspaces kept)."""
    ds = load_dataset(source)
    info = DatasetInfo(**{**ds.info.__dict__, "env_id": DEX_ENV_ID, "action_layout": HAND, "agent_pos_layout": HAND})
    with DemoWriter.create(
        out, info, overwrite=True, attrs={keys.ATTR_WORKSPACES: ds.attrs[keys.ATTR_WORKSPACES]}
    ) as w:
        w.append_many([to_dexterous(ds.episode(i)) for i in range(ds.num_episodes)])
    return out


def measure(n: int, workdir: Path, seed: int = 0) -> dict:
    """Generate ``n`` demos from the 8-D source and from its 31-D copy; compare them."""
    workdir.mkdir(parents=True, exist_ok=True)
    arm_path = workdir / "pick_cube.zarr"
    if not arm_path.exists():
        collect("DemoGen/PickCube-v0", episodes=1, seed=seed, out=arm_path, progress=False)
    dex_path = write_dexterous(arm_path, workdir / "pick_cube_hand31.zarr")
    arm_ds, dex_ds = load_dataset(arm_path), load_dataset(dex_path)
    targets = random_targets(workspace_from_dataset(arm_ds), n, seed=seed)
    config = GenerationConfig(seed=seed)
    timing: dict[str, float] = {}
    demos = {}
    # Best of three, the layouts alternating (the machine is shared and loaded).
    for _ in range(3):
        for name, ds in (("single_arm_8d", arm_ds), ("dexterous_hand_31d", dex_ds)):
            sources = sources_from_dataset(ds)
            start = time.perf_counter()
            demos[name] = generate(sources, targets, config)
            timing[name] = min(timing.get(name, np.inf), time.perf_counter() - start)
    dex_src = sources_from_dataset(dex_ds)[0]
    pose_diff = cloud_diff = proprio_diff = 0.0
    frames = copied_same = copied_before = 0
    for arm, dex in zip(demos["single_arm_8d"], demos["dexterous_hand_31d"], strict=True):
        pose_diff = max(pose_diff, float(np.abs(dex.actions[:, :7] - arm.actions[:, :7]).max()))
        proprio_diff = max(proprio_diff, float(np.abs(dex.agent_pos[:, :7] - arm.agent_pos[:, :7]).max()))
        cloud_diff = max(cloud_diff, float(np.abs(dex.point_clouds - arm.point_clouds).max()))
        src = dex_src.actions[:, 7:].astype(np.float32)
        s = dex.source_frame
        same = np.all(dex.actions[:, 7:] == src[s], axis=1)
        before = ~same & np.all(dex.actions[:, 7:] == src[np.maximum(s - 1, 0)], axis=1)
        frames += len(s)
        copied_same += int(same.sum())
        copied_before += int(before.sum())
    return {
        "n_demos": n,
        "frames": frames,
        "seconds": {k: round(v, 2) for k, v in timing.items()},
        "ms_per_demo": {k: round(1000 * v / n, 1) for k, v in timing.items()},
        "max_abs_diff_hand_pose_vs_ee_pose": pose_diff,
        "max_abs_diff_proprio_pose": proprio_diff,
        "max_abs_diff_point_clouds": cloud_diff,
        "finger_frames_copied_from_source_frame": copied_same,
        "finger_frames_copied_from_previous_frame": copied_before,
        "finger_frames_other": frames - copied_same - copied_before,
    }


def body(r: dict) -> str:
    ms = r["ms_per_demo"]
    s8, s31 = r["seconds"]["single_arm_8d"], r["seconds"]["dexterous_hand_31d"]
    return f"""
{r["n_demos"]} demos ({r["frames"]} frames) generated from one PickCube source (seed 0, default config)
and from its 31-D `DEXTEROUS_HAND(24)` copy (gripper replaced by 24 finger joints that flex with
it, plus a per-joint wobble), for the same random targets:

| | 8-D `SINGLE_ARM` | 31-D `DEXTEROUS_HAND(24)` |
|---|---|---|
| generation time (best of 3) | {s8} s ({ms["single_arm_8d"]} ms/demo) | {s31} s ({ms["dexterous_hand_31d"]} ms/demo) |

- max |31-D hand pose − 8-D EE pose| over all frames: {r["max_abs_diff_hand_pose_vs_ee_pose"]:g};
  proprio pose: {r["max_abs_diff_proprio_pose"]:g}; point clouds: {r["max_abs_diff_point_clouds"]:g}
  (the layout only says where the pose is; the fingers' grasp reads as the gripper's).
- finger joints: {r["finger_frames_copied_from_source_frame"]} frames copied from their source frame,
  {r["finger_frames_copied_from_previous_frame"]} from the one before (the held end pose of a motion
  into a skill keeps the command of its body's last frame, as the gripper always did),
  {r["finger_frames_other"]} otherwise.

Figures in `benchmarks/results/layouts/layouts.json`.
"""


def main(argv: list[str] | None = None) -> int:
    """Command line: ``--n 100 --workdir DIR``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=100, help="demos per layout")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/layouts"), help="where the datasets go")
    parser.add_argument("--results", type=Path, default=RESULTS, help="the index to write (the checkout's)")
    args = parser.parse_args(argv)
    r = measure(args.n, args.workdir)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(r, indent=2) + "\n")
    command = f".venv/bin/python -m benchmarks.layouts --n {args.n} --workdir DIR"
    ms = r["ms_per_demo"]
    key = (
        f"31-D against 8-D demos: max |hand pose - EE pose| {r['max_abs_diff_hand_pose_vs_ee_pose']:g}, proprio "
        f"{r['max_abs_diff_proprio_pose']:g}, clouds {r['max_abs_diff_point_clouds']:g}; "
        f"{ms['dexterous_hand_31d']} against {ms['single_arm_8d']} ms per demo"
    )
    write_section("Layouts", command, body(r), args.results, page="layouts", summary=key)
    print(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
