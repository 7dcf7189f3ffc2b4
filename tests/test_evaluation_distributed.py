"""evaluate.py --workers N on Ray: the report of one process, for any number of workers."""

import sys

import pytest

from demogen_gym.cli.evaluate import main
from demogen_gym.distributed import INSTALL_RAY
from demogen_gym.learning.evaluation import evaluate
from demogen_gym.learning.evaluation_protocols import Disturbances, YawOffsets

ENV = "DemoGen/PickCube-v0"


def _comparable(report):
    out = report.to_json()
    out.pop("seconds"), out.pop("workers")
    return out


def test_two_ray_workers_give_the_report_of_one_process():
    ray = pytest.importorskip("ray")

    def run(workers):
        # Protocols with per-episode state ride along: what they decide depends on the episode only.
        protocols = [YawOffsets([0, 60]), Disturbances(1, radius=0.03)]
        return evaluate(
            ENV, "expert", 3, seed=2, max_episode_steps=70, progress=False, protocols=protocols, workers=workers
        )

    one = run(1)
    try:
        two = run(2)
    finally:
        ray.shutdown()  # the local Ray would otherwise run until the test session ends
    assert one.workers == 1 and two.workers == 2
    assert _comparable(one) == _comparable(two)  # every episode, tag, record and summary, in plan order
    assert one.episodes == 6 and [r.seed for r in two.results] == [2, 2, 3, 3, 4, 4]
    assert sum(len(r.extra["disturbances"]["events"]) for r in one.results) > 0


def test_evaluate_workers_without_ray_say_install_the_extra(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as when it is not installed
    assert main(["--env", ENV, "--policy", "expert", "--episodes", "1", "--workers", "2", "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {INSTALL_RAY}"


def test_an_episode_of_a_stochastic_policy_does_not_depend_on_the_episodes_run_before_it():
    """What makes a split among workers safe: each episode reseeds the policy with its own seed."""
    from demogen_gym.learning.evaluation import _EpisodeRunner, _make_kwargs, plan_episodes

    kwargs = _make_kwargs({}, 4, ())
    runner = _EpisodeRunner(ENV, kwargs, "random", 0, None, ())
    try:
        plan = plan_episodes(runner.base, 3, seed=0, grid=None)
        actions = []
        sample = runner.act.action_space.sample

        def logged():
            actions.append(a := sample())
            return a

        runner.act.action_space.sample = logged
        runner.run(plan[2])  # alone, first
        alone = list(actions)
        actions.clear()
        for ep in plan:  # after the other two
            runner.run(ep)
        after = actions[-len(alone) :]
    finally:
        runner.close()
    assert len(alone) == 4 and len(actions) == 12
    for a, b in zip(alone, after, strict=True):
        assert (a == b).all()
    assert not (actions[0] == actions[4]).all()  # other episodes, other actions
