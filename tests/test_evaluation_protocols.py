"""Episode protocols of evaluate(): yaw offsets, disturbances, obstacle contacts, object stages (PickCube)."""

import json
import math

import numpy as np
import pytest

from demogen_gym.cli.evaluate import main
from demogen_gym.data import keys
from demogen_gym.exceptions import ProtocolError, WorkspaceError
from demogen_gym.experts import make_expert
from demogen_gym.geometry.pose import quat_to_yaw
from demogen_gym.learning.evaluation import EvalReport, evaluate, plan_episodes
from demogen_gym.learning.evaluation_protocols import (
    TAG_YAW_OFFSET,
    Disturbances,
    EpisodeProtocol,
    EvalEpisode,
    ObjectStages,
    ObstacleCourse,
    YawOffsets,
)

ENV = "DemoGen/PickCube-v0"
STEPS = 80  # the expert needs ~40-65 steps

# What the logging expert saw: per episode, the cube's sim pose before each action.
SEEN: list[list[list[float]]] = []


class _LoggingExpert:
    """The scripted expert, logging the cube's pose in the simulator before every action."""

    def __init__(self, env):
        self.env, self.expert = env, make_expert(env)

    def reset(self):
        SEEN.append([])
        self.expert.reset()

    def __call__(self, obs):
        SEEN[-1].append(self.env.unwrapped.object_poses()["cube"].tolist())
        return self.expert(obs)


def logging_expert(env):
    """``module:factory`` form of :class:`_LoggingExpert`."""
    return _LoggingExpert(env)


def _yaw_deg(quat):
    return math.degrees(float(quat_to_yaw(quat)))


def _angle_diff(a, b):
    return (a - b + 180.0) % 360.0 - 180.0


def test_yaw_offsets_turn_every_object_in_the_simulator_about_its_position(make_env):
    env = make_env(ENV, workspace="evaluation")
    base = plan_episodes(env, 2, seed=3, grid=None)
    plan = plan_episodes(env, 2, seed=3, grid=None, protocols=[YawOffsets([30, 135])])
    assert [e.index for e in plan] == [0, 1, 2, 3]
    assert [e.tags[TAG_YAW_OFFSET] for e in plan] == [30.0, 135.0, 30.0, 135.0]
    assert [e.seed for e in plan] == [3, 3, 4, 4]  # the configuration's seed, once per offset
    for e in plan:
        src = base[e.index // 2].object_poses["cube"]
        assert e.options == {keys.OPT_CHECK_RANGE: False}
        env.reset(seed=e.seed, options={keys.OPT_OBJECT_POSES: e.object_poses, **e.options})
        sim = env.unwrapped.object_poses()["cube"]
        np.testing.assert_allclose(sim[:2], src[:2], atol=1e-6)  # turned about its own position
        assert abs(_angle_diff(_yaw_deg(sim[3:]), _yaw_deg(src[3:]) + e.tags[TAG_YAW_OFFSET])) < 0.1
    # Without the protocol's option the env keeps to the evaluation range: the offset is refused.
    with pytest.raises(WorkspaceError, match="yaw"):
        env.reset(seed=0, options={keys.OPT_OBJECT_POSES: plan[1].object_poses})


def test_yaw_offset_evaluation_reports_success_per_offset(tmp_path):
    report = evaluate(
        ENV,
        "expert",
        2,
        seed=0,
        max_episode_steps=STEPS,
        progress=False,
        protocols=[YawOffsets([0, 90])],
        report=tmp_path / "yaw.json",
    )
    assert report.episodes == 4 == len(report.results)
    for r in report.results:
        offset = r.tags[TAG_YAW_OFFSET]
        assert abs(_angle_diff(r.extra["yaw_offsets"]["sim_yaw_deg"]["cube"], offset)) < 0.1  # cube yaw 0 + offset
    by = report.success_by_tag[TAG_YAW_OFFSET]
    assert list(by) == ["0.0", "90.0"]
    for value, rate in by.items():
        assert rate == np.mean([r.success for r in report.results if str(r.tags[TAG_YAW_OFFSET]) == value])
    assert report.protocols["yaw_offsets"]["episodes"] == {"0.0": 2, "90.0": 2}
    assert report.protocols["yaw_offsets"]["success_rate"] == by
    saved = json.loads((tmp_path / "yaw.json").read_text())
    assert saved["success_by_tag"] == report.success_by_tag
    assert json.loads(json.dumps(EvalReport.from_json(saved).to_json())) == saved


def test_success_by_tag_groups_every_tag_value():
    class Tagger(EpisodeProtocol):
        name = "tagger"

        def plan(self, env, episodes):
            return [e.__class__(**{**e.__dict__, "tags": {"parity": e.index % 2}}) for e in episodes]

    rand = evaluate(ENV, "random", 4, seed=0, max_episode_steps=3, progress=False, protocols=[Tagger()])
    assert rand.success_by_tag == {"parity": {"0": 0.0, "1": 0.0}}
    assert [r.tags for r in rand.results] == [{"parity": i % 2} for i in range(4)]
    assert rand.protocols == {"tagger": {}}


def test_disturbances_move_the_cube_by_the_radius_at_the_planned_steps():
    SEEN.clear()
    radius = 0.04
    proto = Disturbances(2, radius=radius)
    report = evaluate(
        ENV,
        "tests.test_evaluation_protocols:logging_expert",
        3,
        seed=0,
        max_episode_steps=STEPS,
        progress=False,
        protocols=[proto],
    )
    assert len(SEEN) == 3
    for r, seen in zip(report.results, SEEN, strict=True):
        rec = r.extra["disturbances"]
        planned, _ = proto.moments(r.seed)
        assert rec["planned_steps"] == planned and len(planned) == 2
        assert all(0.1 * STEPS <= s <= 0.6 * STEPS for s in planned)
        assert [e["step"] for e in rec["events"]] == [s for s in planned if s <= r.steps]
        for e in rec["events"]:
            assert e["spot"] is not None and e["object"] == "cube"
            frm, to = np.array(e["from"]), np.array(e["to"])
            assert abs(np.linalg.norm(to[:2] - frm[:2]) - radius) < 1e-5
            # The policy's next call (step e["step"] + 1) saw the cube where it was moved, in the sim.
            np.testing.assert_allclose(seen[e["step"]][:3], to[:3], atol=1e-5)
            assert np.linalg.norm(np.array(seen[e["step"] - 1][:2]) - to[:2]) > radius / 2
    summary = report.protocols["disturbances"]
    assert summary["k"] == 2 and summary["skipped"] == 0
    # The same seed gives the same plan, moves and results (the report but for its clock).
    again = evaluate(
        ENV, "expert", 3, seed=0, max_episode_steps=STEPS, progress=False, protocols=[Disturbances(2, radius=radius)]
    )
    a, b = report.to_json(), again.to_json()
    for x in (a, b):
        x.pop("seconds"), x.pop("policy"), x.pop("policy_kind")
    assert a == b
    assert Disturbances(2).moments(7, STEPS) == proto.moments(7)
    assert len({tuple(proto.moments(s)[0]) for s in range(10)}) > 5  # moments vary with the seed


def test_a_spot_outside_the_range_is_skipped_to_the_next_one(make_env):
    env = make_env(ENV, workspace="evaluation")
    cube = env.unwrapped.workspace.range_of("cube")
    at_edge = cube.pose(cube.high[0], (cube.low[1] + cube.high[1]) / 2)
    env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"cube": at_edge}})
    proto = Disturbances(1, radius=0.05, spots=5)
    proto.plan(env, [])
    # Spots 0 (+x) and 1 (72 degrees: +1.5 cm in x) leave the range; spot 2 (144 degrees) is inside.
    spot, to = proto._target(env, "cube", 0)
    assert spot == 2
    np.testing.assert_allclose(
        to[:2], at_edge[:2] + 0.05 * np.array([math.cos(0.8 * math.pi), math.sin(0.8 * math.pi)])
    )
    assert proto._target(env, "cube", 3)[0] == 3  # an allowed drawn spot is kept


def test_obstacle_course_sums_contacts_and_summarises_avoidance(tmp_path):
    path = tmp_path / "obstacles.json"
    path.write_text("[]")
    proto = ObstacleCourse(path)
    assert proto.env_kwargs() == {"obstacles": str(path)}
    ep = EvalEpisode(0, 0, {})
    records = []
    for contacts in ([0, 2, 1, 0], [0, 0, 0]):
        proto.on_reset(None, ep, None)
        for t, n in enumerate(contacts, 1):
            proto.on_step(None, ep, t, None, {keys.INFO_OBSTACLE_CONTACTS: n, keys.IS_SUCCESS: False})
        records.append(proto.episode_record())
    assert records == [{"contacts": 3, "contact_steps": 2}, {"contacts": 0, "contact_steps": 0}]

    class R:  # the fields of an EpisodeResult that the summary reads
        def __init__(self, success, rec):
            self.success, self.extra = success, {"obstacles": rec}

    summary = proto.summary([R(True, records[0]), R(True, records[1])])
    assert summary["mean_contacts"] == 1.5 and summary["contact_fraction"] == 0.5 and summary["avoided"] == 1
    assert summary["success_without_contact"] == 0.5
    with pytest.raises(ProtocolError, match="step info has no 'obstacle_contacts'"):
        proto.on_step(None, ep, 1, None, {keys.IS_SUCCESS: False})


def test_old_reports_without_tags_stay_readable():
    old = {
        "env_id": ENV,
        "policy": "expert",
        "policy_kind": "expert",
        "episodes": 1,
        "seed": 0,
        "max_episode_steps": 80,
        "success_rate": 1.0,
        "seconds": 1.0,
        "results": [
            {"object_poses": {"cube": [0, 0.5, 0.02, 1, 0, 0, 0]}, "success": True, "steps": 5, "first_success_step": 5}
        ],
        "workspace": [],
        "grid": None,
        "cell_success_rate": None,
    }
    report = EvalReport.from_json(old)
    assert report.success_by_tag == {} and report.protocols == {} and report.results[0].tags == {}
    with pytest.raises(ValueError, match="not an evaluation report: no 'env_id'"):
        EvalReport.from_json({"results": []})


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--yaw-offsets", "nan"], "--yaw-offsets: offsets must be finite degrees, got nan"),
        (["--yaw-offsets", "45", "45"], "--yaw-offsets: offsets must differ, got [45.0, 45.0]"),
        (["--disturb", "0"], "--disturb must be a positive number of disturbances per episode, got 0"),
        (["--disturb", "2", "--disturb-radius", "-0.1"], "--disturb-radius must be a positive distance in metres"),
        (["--disturb-radius", "0.1"], "--disturb-radius needs --disturb K"),
        (["--obstacles", "/no/such/obstacles.json"], "--obstacles: no such obstacle file '/no/such/obstacles.json'"),
        (["--workers", "0"], "--workers must be positive, got 0"),
    ],
)
def test_bad_protocol_flags_fail_in_one_line(argv, message, capsys):
    with pytest.raises(SystemExit) as err:
        main(["--env", ENV, "--policy", "expert", "--episodes", "1", "--no-progress", *argv])
    assert err.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]


def test_protocol_arguments_are_checked_against_the_env(make_env):
    env = make_env(ENV, workspace="evaluation", max_episode_steps=10)
    with pytest.raises(ProtocolError, match=r"window \(0.1, 0.6\) of a 10-step episode holds 6 steps, fewer than 7"):
        Disturbances(7).plan(env, [])
    with pytest.raises(ProtocolError, match="disturbance object 'mug' is not an object of the task"):
        Disturbances(1, objects=["mug"]).plan(env, [])
    with pytest.raises(ProtocolError, match="--yaw-offsets needs at least one offset"):
        YawOffsets([])
    # A toaster turns at most 30 degrees: a 45-degree offset is refused when planned, naming the object.
    toaster = make_env("DemoGen/HandlePress-v0", workspace="evaluation")
    episodes = plan_episodes(toaster, 1, seed=0, grid=None)
    assert len(YawOffsets([-20, 20]).plan(toaster, episodes)) == 2
    refused = r"--yaw-offsets 45: object 'toaster': yaw = 0.7854 rad is outside .*\(yaw_limit\)"
    with pytest.raises(ProtocolError, match=refused):
        YawOffsets([20, 45]).plan(toaster, episodes)
    with pytest.raises(ValueError, match="each protocol may be given once"):
        evaluate(ENV, "random", 1, progress=False, protocols=[YawOffsets([1]), YawOffsets([2])])


def test_a_protocol_keyword_that_contradicts_env_kwargs_is_refused(tmp_path):
    path = tmp_path / "o.json"
    path.write_text("[]")
    with pytest.raises(ValueError, match="protocol 'obstacles' sets gym.make obstacles=.*env_kwargs has 'other.json'"):
        evaluate(
            ENV, "random", 1, env_kwargs={"obstacles": "other.json"}, progress=False, protocols=[ObstacleCourse(path)]
        )


def test_evaluate_cli_prints_success_per_yaw_offset(capsys):
    assert (
        main(
            ["--env", ENV, "--policy", "expert", "--episodes", "1", "--yaw-offsets", "0", "60"]
            + ["--max-episode-steps", str(STEPS), "--no-progress"]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "by yaw_offset: 0.0 " in out and "60.0 " in out


def test_obstacle_course_counts_the_robots_contacts_in_the_simulator(tmp_path):
    # A slab over the whole evaluation range between the arm's start height and the cube: every
    # descent to the cube touches it; a box in a far corner of the table is never touched.
    slab, far = tmp_path / "slab.json", tmp_path / "far.json"
    slab.write_text(json.dumps([{"type": "box", "low": [-0.3, 0.3, 0.07], "high": [0.3, 0.8, 0.09]}]))
    far.write_text(json.dumps([{"type": "box", "low": [0.4, 0.85, 0.0], "high": [0.45, 0.9, 0.05]}]))
    reports = {
        name: evaluate(ENV, "expert", 2, seed=0, max_episode_steps=40, progress=False, protocols=[ObstacleCourse(p)])
        for name, p in (("slab", slab), ("far", far))
    }
    hit, clear = reports["slab"].protocols["obstacles"], reports["far"].protocols["obstacles"]
    assert hit["contact_fraction"] == 1.0 and hit["mean_contacts"] > 0 and hit["avoided"] == 0
    assert clear["contact_fraction"] == 0.0 and clear["mean_contacts"] == 0 and clear["avoided"] == 2
    for r in reports["slab"].results:
        assert r.extra["obstacles"]["contacts"] >= r.extra["obstacles"]["contact_steps"] > 0


def test_a_spot_overlapping_another_object_is_skipped(make_env):
    env = make_env("DemoGen/StackCube-v0", workspace="evaluation")
    red = env.unwrapped.workspace.range_of("red_cube").pose(-0.03, 0.60)
    proto = Disturbances(1, radius=0.02, objects=["red_cube"])
    proto.plan(env, [])
    # Spot 0 (+2 cm in x) is inside the red range but 7 cm from a green cube at x = 0.06 (8 cm apart
    # is the least allowed); spot 1 (72 degrees) is 8.6 cm away.
    for green_x, expected in ((0.06, 1), (0.15, 0)):
        green = env.unwrapped.workspace.range_of("green_cube").pose(green_x, 0.60)
        env.reset(seed=0, options={keys.OPT_OBJECT_POSES: {"red_cube": red, "green_cube": green}})
        assert proto._target(env, "red_cube", 0)[0] == expected


def test_a_move_the_env_refuses_is_recorded_as_skipped_not_raised(make_env):
    import mujoco

    env = make_env(ENV, workspace="evaluation")
    env.reset(seed=0)
    base = env.unwrapped
    proto = Disturbances(1, radius=0.03)
    proto.plan(env, [])
    ep = EvalEpisode(0, 0, {})
    proto.on_reset(env, ep, None)
    step = proto.moments(0)[0][0]
    # The cube up at 0.6 m, above the workspace's top (0.45 m): move_object refuses any pose there.
    body = base._pose_body_ids["cube"]
    adr = base.model.jnt_qposadr[base.model.body_jntadr[body]]
    base.data.qpos[adr + 2] = 0.6
    mujoco.mj_forward(base.model, base.data)
    proto.on_step(env, ep, step, None, {})
    (event,) = proto.episode_record()["events"]
    assert event["spot"] is None and event["to"] is None and "top of the workspace" in event["refused"]
    assert base.object_poses()["cube"][2] == pytest.approx(0.6)  # not moved


def test_object_stages_say_how_far_each_episode_got_and_change_nothing():
    plain = evaluate(ENV, "expert", 2, seed=0, progress=False)
    staged = evaluate(ENV, "expert", 2, seed=0, progress=False, protocols=[ObjectStages()])
    assert [(r.success, r.steps) for r in staged.results] == [(r.success, r.steps) for r in plain.results]
    for r in staged.results:  # the expert picks the cube up: it reached, moved and lifted it
        (cube,) = r.extra["stages"].values()
        assert r.success and cube["stage"] == "lifted"
        assert cube["closest_mm"] < 30 and cube["moved_mm"] >= cube["lifted_mm"] >= 20
    # Stopped after 5 steps the expert is still above the cube: two failures that never reached it.
    short = evaluate(ENV, "expert", 2, seed=0, max_episode_steps=5, progress=False, protocols=[ObjectStages()])
    ((name, summary),) = [(k, v) for k, v in short.protocols["stages"].items() if k != "thresholds_mm"]
    assert short.success_rate == 0.0
    assert summary["failures_by_stage"] == {"not reached": 2, "reached": 0, "moved": 0, "lifted": 0}
    assert summary["closest_mm_failed"] > 30 and summary["closest_mm_succeeded"] is None
    assert all(r.extra["stages"][name]["moved_mm"] < 1 for r in short.results)


def test_object_stages_order_and_thresholds():
    stages = ObjectStages(reach_m=0.03, move_m=0.01, lift_m=0.02)
    assert stages.stage(0.05, 0.0, 0.0) == "not reached"
    assert stages.stage(0.02, 0.005, 0.0) == "reached"
    assert stages.stage(0.05, 0.012, 0.0) == "moved"  # pushed from afar (by a held object, say): moved all the same
    assert stages.stage(0.0, 0.03, 0.025) == "lifted"
    with pytest.raises(ProtocolError, match="ObjectStages: lift_m must be a positive distance in metres, got -1"):
        ObjectStages(lift_m=-1)


def test_evaluate_cli_prints_the_failures_per_stage(capsys, tmp_path):
    report = tmp_path / "r.json"
    argv = ["--env", ENV, "--policy", "expert", "--episodes", "1", "--max-episode-steps", "5", "--stages"]
    assert main([*argv, "--no-progress", "--report", str(report)]) == 0
    assert '"failures_by_stage": {"not reached": 1, "reached": 0, "moved": 0, "lifted": 0}' in capsys.readouterr().out
    saved = EvalReport.from_json(json.loads(report.read_text()))
    assert next(iter(saved.results[0].extra["stages"].values()))["stage"] == "not reached"


def test_object_stages_keep_where_the_ee_came_closest():
    report = evaluate(ENV, "expert", 1, seed=0, max_episode_steps=5, progress=False, protocols=[ObjectStages()])
    ((name, cube),) = report.results[0].extra["stages"].items()
    start, ee = np.array(cube["start"]), np.array(cube["closest_ee"])
    assert np.allclose(start, np.asarray(report.results[0].object_poses[name])[:3], atol=2e-3)
    assert abs(1000 * np.linalg.norm(ee - start) - cube["closest_mm"]) < 1.0
    offset = report.protocols["stages"][name]["approach_offset_mm"]
    assert np.allclose(offset, 1000 * (ee - start), atol=0.1)  # one episode: its own offset
