"""Synthetic observations against their definition, on every task's real source demo.

Under a pure x-y translation of the objects, the paper's segment-and-transform has an exact
answer for every skill frame: an object at rest (to-do, or doing before the hand holds it)
is its source points plus its own translation; a held object is its source points plus
the translation of the skill the hand is in. The tracking-lag model describes the arm, so
it must never move an object off that answer (it did: 27 mm median in PickCube's first
``lag`` frames of the grasp skill).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from demogen_gym.data import keys
from demogen_gym.data.dataset import load_dataset
from demogen_gym.envs.robosuite_env import ROBOSUITE_TASKS
from demogen_gym.envs.tasks import TASKS
from demogen_gym.experts.collect import collect
from demogen_gym.generation.dataset_io import sources_from_dataset
from demogen_gym.generation.observation_synthesis import DOING, DONE, TODO
from demogen_gym.generation.pipeline import GenerationConfig, generate_one, parse_source
from demogen_gym.geometry.pose import GRIPPER

ALL_TASKS = sorted(TASKS) + sorted(ROBOSUITE_TASKS)
TOLERANCE = 5e-4  # m: the 0.5 mm (float32 points: the real error is ~1e-7 m)
MARGIN = 0.01  # m around an object's first-frame points: where its points are while at rest


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """One expert source per task (seed 0), parsed with the task's own parse settings."""
    cache: dict[str, tuple] = {}

    def get(env_id: str):
        if env_id not in cache:
            path = Path(tmp_path_factory.mktemp("src")) / "src.zarr"
            collect(env_id, 1, 0, path, progress=False)
            ds = load_dataset(path)
            cfg = GenerationConfig(
                parse_threshold=float(ds.attrs[keys.ATTR_PARSE_DISTANCE]),
                parse_metric=str(ds.attrs.get(keys.ATTR_PARSE_METRIC, "centre")),
            )
            source = sources_from_dataset(ds)[0]
            cache[env_id] = (source, parse_source(source, cfg), cfg)
        return cache[env_id]

    return get


def _at_rest_points(source, k: int, frame: int) -> np.ndarray:
    """Indices of the points inside object k's first-frame box (+ margin) at a source frame."""
    first = source.point_clouds[0][:, :3]
    mine = first[source.first_frame_labels == k + 1]
    lo, hi = mine.min(0) - MARGIN, mine.max(0) + MARGIN
    pts = source.point_clouds[frame][:, :3]
    return np.all((pts >= lo) & (pts <= hi), axis=1)


def _grasp_frame(source, skill) -> int | None:
    """First source frame of the skill at which the gripper is commanded closed (if it closes)."""
    grip = source.actions[skill.start : skill.end, GRIPPER] > 0
    if grip[0] or not grip.any():
        return None
    return skill.start + int(np.argmax(grip))


@pytest.mark.parametrize("env_id", ALL_TASKS)
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_skill_frames_move_objects_exactly_with_their_translation(sources, env_id, data):
    source, parsed, cfg = sources(env_id)
    assert parsed.analysis.lag > 0, "the default config models the arm's lag on every backend"
    k_len = len(source.object_names)
    shifts = np.array(
        [
            [data.draw(st.floats(-0.1, 0.1), label=f"dx{k}"), data.draw(st.floats(-0.1, 0.1), label=f"dy{k}")]
            for k in range(k_len)
        ]
    )
    target = source.object_poses.copy()
    target[:, :2] += shifts
    translation = np.concatenate([shifts, np.zeros((k_len, 1))], 1)

    demo = generate_one(parsed, target, cfg)
    s = demo.source_frame
    skills_out = [seg for seg in demo.segments if seg.kind == "skill"]
    skills_src = {seg.obj: seg for seg in parsed.segments if seg.kind == "skill"}
    grasp = {k: _grasp_frame(source, skills_src[k]) for k in range(k_len)}
    checked = 0
    for seg in skills_out:
        for t in range(seg.start, seg.end):
            src_pts = source.point_clouds[s[t]][:, :3].astype(np.float64)
            out_pts = demo.point_clouds[t][:, :3].astype(np.float64)
            for k in range(k_len):
                stage = demo.stages[t, k]
                expected = translation[k] if stage == TODO else translation[seg.obj]
                # Objects at rest, found independently of the synthesis: inside their first-frame box.
                resting = stage == TODO or (stage == DOING and (grasp[k] is None or s[t] < grasp[k]))
                if resting:
                    others = [_at_rest_points(source, j, s[t]) for j in range(k_len) if j != k]
                    mask = _at_rest_points(source, k, s[t]) & ~np.any(others, axis=0) if others else None
                    mask = _at_rest_points(source, k, s[t]) if mask is None else mask
                # Held (doing after the grasp) and done objects: the points synthesis assigns to them.
                elif stage == DOING:
                    mask = parsed.analysis.group[s[t]] == k + 1
                else:
                    continue  # done: checked below
                err = np.abs(out_pts[mask] - (src_pts[mask] + expected)).max(initial=0.0)
                assert err <= TOLERANCE, (env_id, t, source.object_names[k], stage, err)
                checked += int(mask.sum())
    assert checked > 0
    # A done object stays where the skill that released it put it.
    for k in range(k_len):
        done = np.flatnonzero(demo.stages[:, k] == DONE)
        if len(done) == 0:
            continue
        r = done[0]
        releasing = next((seg for seg in skills_out if seg.start <= r < seg.end), None)
        if releasing is None:
            continue  # released during a motion: moved by the (lagged) EE change, no pure translation
        mask = parsed.analysis.group[s[done]] == k + 1
        moved = demo.point_clouds[done][:, :, :3].astype(np.float64)[mask]
        orig = source.point_clouds[s[done]][:, :, :3].astype(np.float64)[mask]
        np.testing.assert_allclose(moved, orig + translation[releasing.obj], atol=TOLERANCE)
