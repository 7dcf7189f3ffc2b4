"""Resumable training, the validation split and checkpoint IO owned by the policy (issue 12, part 5)."""

import json
import random

import numpy as np
import pytest
import torch

from demogen_gym.cli.train import main as train_main
from demogen_gym.data.dataset import load_dataset
from demogen_gym.experts.collect import collect
from demogen_gym.learning import training
from demogen_gym.learning.training import SequenceDataset, load_checkpoint, split_episodes, train
from demogen_gym.policies.dp3 import checkpoint as dp3_checkpoint
from demogen_gym.policies.dp3 import get_config
from tests.test_dp3 import TINY as DP3_TINY

torch.set_num_threads(1)

# test_dp3's tiny preset, smaller batches and warm-up, so a dozen steps take well under a second.
TINY = {**DP3_TINY, "batch_size": 8, "lr_warmup_steps": 2}
STEPS = 12


class Killed(Exception):
    """Stands for the process dying right after a checkpoint reached the disk."""


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("resume") / "pick_cube.zarr"
    collect("DemoGen/PickCube-v0", episodes=3, seed=0, out=out, progress=False)
    return out


@pytest.fixture
def deterministic():
    before = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    yield
    torch.use_deterministic_algorithms(before)


def run(source, out, **kw):
    cfg = get_config("cpu", **TINY)
    # Every 3 steps: checkpoints at 3, 6 and 9 of 12.
    return train(
        [source],
        out,
        cfg,
        STEPS * cfg.batch_size,
        seed=0,
        progress=False,
        checkpoint_every_pairs=3 * cfg.batch_size,
        **kw,
    )


def stop_after(monkeypatch, step):
    real = training.save_checkpoint

    def save(*args, **kwargs):
        path = real(*args, **kwargs)
        if kwargs.get("steps") == step:
            raise Killed(step)
        return path

    monkeypatch.setattr(training, "save_checkpoint", save)


def weights(path):
    payload = torch.load(path, map_location="cpu", weights_only=True)
    return payload["state_dict"], payload


@pytest.mark.parametrize("val_fraction", [0.0, 0.34])
def test_a_resumed_run_ends_bit_for_bit_where_an_uninterrupted_one_does(
    source, tmp_path, monkeypatch, deterministic, val_fraction
):
    whole = run(source, tmp_path / "whole", val_fraction=val_fraction)
    with monkeypatch.context() as m:
        stop_after(m, 6)
        with pytest.raises(Killed):
            run(source, tmp_path / "cut", val_fraction=val_fraction)
    state = dp3_checkpoint.load_training_state(tmp_path / "cut" / "ckpt.pt")
    assert state["step"] == 6 and set(state["rng"]) >= {"torch", "numpy", "python", "sampler", "noise"}
    assert {"optimizer", "scheduler", "ema", "model"} <= set(state)
    # The global streams are scrambled: the resume must restore them, not inherit them.
    torch.manual_seed(123), np.random.seed(123), random.seed(123)
    resumed = run(source, tmp_path / "cut", val_fraction=val_fraction)
    assert resumed.losses == whole.losses and len(resumed.losses) == STEPS
    a, pa = weights(whole.checkpoint)
    b, pb = weights(resumed.checkpoint)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # The final checkpoint carries no training state (it is as small as before).
    assert "training_state" not in pa and "training_state" not in pb
    log_whole = json.loads((tmp_path / "whole" / "train_log.json").read_text())
    log_cut = json.loads((tmp_path / "cut" / "train_log.json").read_text())
    assert log_cut["resumed_from_step"] == 6 and log_whole["resumed_from_step"] == 0
    assert log_cut["losses"] == log_whole["losses"]
    assert log_cut.get("val_losses") == log_whole.get("val_losses")


def test_a_partial_run_with_other_arguments_is_not_resumed(source, tmp_path, monkeypatch):
    with monkeypatch.context() as m:
        stop_after(m, 6)
        with pytest.raises(Killed):
            run(source, tmp_path)
    cfg = get_config("cpu", **{**TINY, "lr": 5e-4})
    with pytest.warns(UserWarning, match="partial run with other arguments; starting afresh"):
        result = train([source], tmp_path, cfg, STEPS * cfg.batch_size, seed=0, progress=False)
    assert json.loads((tmp_path / "train_log.json").read_text())["resumed_from_step"] == 0
    assert result.steps == STEPS


def test_held_out_episodes_are_never_sampled_and_their_loss_is_logged(source, tmp_path, monkeypatch):
    ds = load_dataset(source)
    train_eps, val_eps = split_episodes(ds.num_episodes, 0.34, seed=0)
    assert len(val_eps) == 1 and sorted(train_eps + val_eps) == list(range(ds.num_episodes))
    assert split_episodes(ds.num_episodes, 0.34, seed=0) == (train_eps, val_eps)  # deterministic in the seed
    ends = np.asarray(ds.episode_ends)
    drawn: list[np.ndarray] = []
    real_batch = SequenceDataset.batch

    def batch(self, indices):
        if len(self.episodes) == len(train_eps):  # the training set (the val set has one episode)
            drawn.append(self.rows(indices, self.horizon).ravel())
        return real_batch(self, indices)

    monkeypatch.setattr(SequenceDataset, "batch", batch)
    run(source, tmp_path, val_fraction=0.34)
    episode_of_row = np.searchsorted(ends, np.concatenate(drawn), side="right")
    assert set(episode_of_row.tolist()) <= set(train_eps) and len(drawn) == STEPS
    log = json.loads((tmp_path / "train_log.json").read_text())
    assert log["val_episodes"] == val_eps
    assert [v["step"] for v in log["val_losses"]] == [3, 6, 9, 12]
    assert all(np.isfinite(v["loss"]) and v["loss"] > 0 for v in log["val_losses"])
    assert len(log["losses"]) == STEPS
    with pytest.raises(ValueError, match="none is left to train on"):
        split_episodes(2, 0.9, seed=0)


def test_without_a_split_the_log_has_no_val_loss(source, tmp_path):
    run(source, tmp_path)
    log = json.loads((tmp_path / "train_log.json").read_text())
    assert "val_losses" not in log and "val_episodes" not in log


def test_checkpoints_in_the_old_format_load_for_evaluation(source, tmp_path):
    result = run(source, tmp_path / "run")
    payload = torch.load(result.checkpoint, map_location="cpu", weights_only=True)
    # What save_checkpoint wrote before training states and policy-owned IO existed.
    old_keys = (
        "format",
        "format_version",
        "config",
        "state_dict",
        "weights",
        "raw_state_dict",
        "env_id",
        "env_kwargs",
        "meta",
    )
    torch.save({k: payload[k] for k in old_keys}, tmp_path / "old.pt")
    old = dp3_checkpoint.load_checkpoint(tmp_path / "old.pt", device="cpu")
    assert dp3_checkpoint.load_training_state(tmp_path / "old.pt") is None
    new = load_checkpoint(result.checkpoint, device="cpu")  # the training alias is the policy's loader
    assert load_checkpoint is dp3_checkpoint.load_checkpoint and old.config == new.config
    for k, v in new.policy.state_dict().items():
        assert torch.equal(v, old.policy.state_dict()[k]), k
    # Evaluation loads the old file through the policy's module and acts.
    import gymnasium as gym

    from demogen_gym.learning.evaluation import load_policy

    env = gym.make("DemoGen/PickCube-v0")
    try:
        loaded = load_policy(str(tmp_path / "old.pt"), env, seed=0, device="cpu")
        obs, _ = loaded.env.reset(seed=0)
        loaded.policy.reset()
        assert np.all(np.isfinite(loaded.policy(obs)))
    finally:
        env.close()


def test_train_cli_resumes_and_logs_the_val_loss(source, tmp_path, monkeypatch, capsys):
    sets = [f"--set={k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in TINY.items()]
    args = ["--dataset", str(source), "--obs-action-pairs", str(STEPS * 8), "--out", str(tmp_path)]
    args += [*sets, "--checkpoint-every", "24", "--val-fraction", "0.34", "--no-progress"]
    with monkeypatch.context() as m:
        stop_after(m, 6)
        with pytest.raises(Killed):
            train_main(args)
    assert train_main(args) == 0
    assert f"trained {STEPS} steps" in capsys.readouterr().out
    log = json.loads((tmp_path / "train_log.json").read_text())
    assert log["resumed_from_step"] == 6 and [v["step"] for v in log["val_losses"]] == [3, 6, 9, 12]
