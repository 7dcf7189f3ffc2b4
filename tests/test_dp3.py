import json
import math

import numpy as np
import pytest
import torch

from demogen_gym.cli.train import main
from demogen_gym.data import keys
from demogen_gym.data.dataset import DatasetInfo, DemoWriter, load_dataset
from demogen_gym.exceptions import DatasetError
from demogen_gym.experts.collect import collect
from demogen_gym.learning.training import (
    CheckpointError,
    SequenceDataset,
    load_checkpoint,
    lr_schedule,
    save_checkpoint,
    train,
)
from demogen_gym.policies.dp3 import (
    ACTION,
    ConditionalUnet1D,
    DDIMScheduler,
    DP3Config,
    DP3Encoder,
    DP3Policy,
    EMAModel,
    Normalizer,
    PointNetEncoderXYZ,
    get_config,
)

torch.set_num_threads(1)

# The cpu preset made smaller still, so a few hundred steps take seconds.
TINY = dict(
    down_dims=(16, 32),
    encoder_channels=(16, 32),
    encoder_output_dim=16,
    state_mlp_dims=(16,),
    diffusion_step_embed_dim=16,
    batch_size=16,
    lr=1e-3,
    lr_warmup_steps=20,
)


def tiny_config(**overrides):
    return get_config("cpu", **{**TINY, **overrides})


def fitted_policy(cfg, seed=0, n_points=64):
    torch.manual_seed(seed)
    policy = DP3Policy(cfg)
    g = torch.Generator().manual_seed(seed)
    policy.normalizer.fit(
        {
            ACTION: torch.rand(50, cfg.action_dim, generator=g),
            keys.AGENT_POS: torch.rand(50, cfg.agent_pos_dim, generator=g),
            keys.POINT_CLOUD: torch.rand(50, n_points, cfg.point_dim, generator=g),
        }
    )
    return policy.eval()


def random_obs(cfg, b=2, to=None, n=64, seed=1):
    g = torch.Generator().manual_seed(seed)
    to = to or cfg.n_obs_steps
    return {
        keys.POINT_CLOUD: torch.rand(b, to, n, cfg.point_dim, generator=g),
        keys.AGENT_POS: torch.rand(b, to, cfg.agent_pos_dim, generator=g),
    }


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    out = tmp_path_factory.mktemp("dp3") / "pick_cube.zarr"
    collect("DemoGen/PickCube-v0", episodes=2, seed=0, out=out, progress=False)
    return out


@pytest.fixture(scope="module")
def trained(source, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = tiny_config()
    result = train([source], out, cfg, obs_action_pairs=300 * cfg.batch_size, seed=0, progress=False)
    return result, out


# --- configuration ------------------------------------------------------------------
def test_paper_preset_is_the_published_setting_and_cpu_is_smaller():
    paper, cpu = get_config("paper"), get_config("cpu")
    assert (paper.n_obs_steps, paper.horizon, paper.n_action_steps) == (2, 4, 3)
    assert paper.down_dims == (512, 1024, 2048) and paper.encoder_channels == (64, 128, 256)
    assert paper.encoder_output_dim == 64 and paper.encoder_use_layernorm
    assert (paper.num_train_timesteps, paper.num_inference_steps) == (100, 10)
    assert paper.prediction_type == "sample" and paper.beta_schedule == "squaredcos_cap_v2"
    assert paper.lr == 1e-4 and paper.lr_warmup_steps == 500 and paper.use_ema
    big = fitted_policy(paper)
    n_paper = sum(p.numel() for p in big.unet.parameters())
    n_cpu = sum(p.numel() for p in DP3Policy(cpu).unet.parameters())
    assert n_cpu * 20 < n_paper
    # The published network honours the B, To, * -> B, Ta, Da contract too.
    out = big.predict_action(random_obs(paper, b=2, n=512))
    assert out["action"].shape == (2, 3, 8) and out["action_pred"].shape == (2, 4, 8)
    assert DP3Config.from_dict(json.loads(json.dumps(paper.to_dict()))) == paper


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"horizon": 6}, "divisible"),
        ({"n_action_steps": 4}, "must fit in horizon"),
        ({"down_dims": (20, 40, 80)}, "multiple of n_groups"),
        ({"prediction_type": "v"}, "prediction_type"),
        ({"num_inference_steps": 200}, "num_inference_steps"),
        ({"not_a_field": 1}, "unknown DP3Config fields"),
    ],
)
def test_bad_configs_are_rejected(overrides, match):
    with pytest.raises(ValueError, match=match):
        get_config("paper", **overrides)


def test_unknown_preset_names_the_presets():
    with pytest.raises(ValueError, match=r"\['cpu', 'paper'\]"):
        get_config("gpu")


# --- modules ------------------------------------------------------------------------
def test_point_encoder_shapes_and_permutation_invariance():
    enc = PointNetEncoderXYZ(3, 64, (64, 128, 256))
    pts = torch.rand(5, 100, 3)
    out = enc(pts)
    assert out.shape == (5, 64)
    torch.testing.assert_close(enc(pts[:, torch.randperm(100)]), out)  # max-pool: order does not matter
    cfg = get_config("cpu")
    feat = DP3Encoder(cfg)(torch.rand(7, 100, 3), torch.rand(7, 8))
    assert feat.shape == (7, cfg.obs_feature_dim) == (7, cfg.encoder_output_dim + cfg.state_mlp_dims[-1])


@pytest.mark.parametrize("horizon, down_dims", [(4, (16, 32, 64)), (8, (16, 32)), (16, (16, 32, 64))])
def test_unet_keeps_the_sequence_shape_and_uses_its_condition(horizon, down_dims):
    unet = ConditionalUnet1D(8, global_cond_dim=12, diffusion_step_embed_dim=16, down_dims=down_dims).eval()
    x = torch.randn(3, horizon, 8)
    cond = torch.randn(3, 12)
    out = unet(x, torch.tensor([0, 5, 99]), cond)
    assert out.shape == (3, horizon, 8)
    assert not torch.allclose(unet(x, 5, cond), unet(x, 50, cond))  # timestep conditioning is wired
    assert not torch.allclose(unet(x, 5, cond), unet(x, 5, cond + 1))  # FiLM conditioning is wired


def test_predict_action_contract_b_to_to_b_ta_da():
    cfg = tiny_config()
    policy = fitted_policy(cfg)
    obs = random_obs(cfg, b=3)
    out = policy.predict_action(obs, generator=torch.Generator().manual_seed(0))
    assert out["action"].shape == (3, cfg.n_action_steps, cfg.action_dim)
    assert out["action_pred"].shape == (3, cfg.horizon, cfg.action_dim)
    start = cfg.n_obs_steps - 1
    torch.testing.assert_close(out["action"], out["action_pred"][:, start : start + cfg.n_action_steps])
    # Predictions come back in action units: inside the (clipped) normalised range, unnormalised.
    lo, hi = policy.normalizer.action_min, policy.normalizer.action_max
    assert torch.all(out["action_pred"] >= lo - 1e-4) and torch.all(out["action_pred"] <= hi + 1e-4)
    with pytest.raises(ValueError, match="point_cloud must be"):
        policy.predict_action({**obs, keys.POINT_CLOUD: obs[keys.POINT_CLOUD][:, :1]})
    with pytest.raises(KeyError, match="agent_pos"):
        policy.predict_action({keys.POINT_CLOUD: obs[keys.POINT_CLOUD]})


def test_normalizer_round_trips_and_is_saved_with_the_weights():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(200, 4, generator=g) * torch.tensor([1.0, 10.0, 0.01, 0.0]) + torch.tensor([0.0, -5.0, 3.0, 0.7])
    norm = Normalizer({"x": 4}).fit({"x": x})
    y = norm.normalize("x", x)
    # Each varying channel spans [-1, 1] (to float32 resolution of the 1 cm wide channel at 3 m,
    # times its scale of 200); the constant one maps to 0.
    torch.testing.assert_close(y[:, :3].min(0).values, -torch.ones(3), atol=1e-4, rtol=0)
    torch.testing.assert_close(y[:, :3].max(0).values, torch.ones(3), atol=1e-4, rtol=0)
    torch.testing.assert_close(y[:, 3], torch.zeros(200))
    torch.testing.assert_close(norm.unnormalize("x", y), x)
    fresh = Normalizer({"x": 4})
    fresh.load_state_dict(norm.state_dict())
    torch.testing.assert_close(fresh.unnormalize("x", fresh.normalize("x", x)), x)
    with pytest.raises(RuntimeError, match="not fitted"):
        Normalizer({"x": 4}).normalize("x", x)
    with pytest.raises(ValueError, match="3 channels, expected 4"):
        Normalizer({"x": 4}).fit({"x": torch.rand(5, 3)})


def test_normalizer_leaves_unit_channels_alone_and_the_policy_uses_them_for_the_proprio_quaternion():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(100, 3, generator=g) * torch.tensor([0.3, 0.02, 0.02]) + torch.tensor([0.5, 0.7, 0.0])
    norm = Normalizer({"x": 3}, unit_channels={"x": [1, 2]}).fit({"x": x})
    y = norm.normalize("x", x)
    torch.testing.assert_close(y[:, 1:], x[:, 1:])  # a 0.02 wide channel is not stretched 100x
    torch.testing.assert_close(y[:, 0].min(), torch.tensor(-1.0), atol=1e-4, rtol=0)
    torch.testing.assert_close(norm.unnormalize("x", y), x)
    with pytest.raises(ValueError, match="unit_channels 'x'"):
        Normalizer({"x": 3}, unit_channels={"x": [3]})
    # The proprio quaternion (channels 3:7) of a near-constant orientation: kept as it is by
    # default, stretched to [-1, 1] with agent_pos_quat_norm="range".
    data = {
        "action": torch.rand(50, 8, generator=g),
        "agent_pos": torch.rand(50, 8, generator=g) * 0.03 + 0.5,
        "point_cloud": torch.rand(50, 3, generator=g),
    }
    for mode, span in (("unit", 0.03), ("range", 2.0)):
        policy = DP3Policy(get_config("cpu", agent_pos_quat_norm=mode))
        policy.normalizer.fit(data)
        q = policy.normalizer.normalize("agent_pos", data["agent_pos"])[:, 3:7]
        assert float((q.max(0).values - q.min(0).values).max()) == pytest.approx(span, rel=0.05)
    with pytest.raises(ValueError, match="agent_pos_quat_norm"):
        get_config("cpu", agent_pos_quat_norm="none")
    with pytest.raises(ValueError, match="agent_pos_dim=4 has none"):
        get_config("cpu", agent_pos_dim=4)
    assert get_config("cpu", agent_pos_dim=4, agent_pos_quat_norm="range").agent_pos_dim == 4


@pytest.mark.parametrize("prediction_type", ["sample", "epsilon"])
def test_ddim_with_a_perfect_model_returns_the_clean_sample(prediction_type):
    s = DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", prediction_type=prediction_type)
    s.set_timesteps(10)
    assert s.timesteps.tolist() == list(range(90, -1, -10))
    g = torch.Generator().manual_seed(0)
    x0 = torch.rand(4, 4, 8, generator=g) * 2 - 1
    x = torch.randn(4, 4, 8, generator=g)
    for t in s.timesteps:
        a = s.alphas_cumprod[t]
        oracle = x0 if prediction_type == "sample" else (x - a.sqrt() * x0) / (1 - a).sqrt()
        x = s.step(oracle, t, x).prev_sample
    torch.testing.assert_close(x, x0, atol=1e-4, rtol=0)
    # Forward noising goes from almost clean (t = 0) to almost pure noise (t = T - 1).
    ac = s.alphas_cumprod
    assert ac[0] > 0.99 and ac[-1] < 1e-3 and torch.all(ac[1:] < ac[:-1])
    noise = torch.randn(2, 4, 8, generator=g)
    noisy = s.add_noise(x0[:2], noise, torch.tensor([0, 99]))
    assert (noisy[0] - x0[0]).abs().max() < 0.2 and (noisy[1] - noise[1]).abs().max() < 0.05


# Computed once with the hand-written DDIM scheduler and lr schedule this package had before
# it used diffusers' (commit 902c032); diffusers must give the same numbers.
FROZEN_DDIM_LOOP = {
    "sample": [0.764664, -0.764296, -0.765453, 0.764556, -0.764623, -0.764647,
               0.764463, 0.764603, -0.764589, -0.764463, -0.764564, 0.764365],
    "epsilon": [-0.00587, -0.003955, -0.004589, 0.005496, -0.000131, 0.004566,
                0.003933, 0.839872, -0.004283, -0.003933, -0.004564, 0.0003],
}  # fmt: skip
FROZEN_ALPHAS_CUMPROD = [0.99936873, 0.99825251, 0.96671665, 0.47826457, 0.01954437, 2.4e-07]  # t = 0 1 10 50 90 99
FROZEN_ADD_NOISE = [0.506234, 0.789035, 0.070378, 0.121855, -0.086168, 0.625168,
                    -0.083669, 1.363119, -1.070963, 0.123013, -0.566145, 0.373313]  # fmt: skip
FROZEN_POLICY_PRED_SUM = 28.52589
FROZEN_POLICY_PRED_FIRST = [0.48016, 0.54846, 0.18498, 0.1416, 0.30434, 0.99462, 0.0161, 0.18892]
FROZEN_LOSS = 0.44537
FROZEN_LR = {"cosine": [0.0, 0.3, 1.0, 0.83065593, 0.20610737, 0.0], "constant": [0.0, 0.3, 1.0, 1.0, 1.0, 1.0]}


@pytest.mark.parametrize("prediction_type", ["sample", "epsilon"])
def test_ddim_gives_the_frozen_outputs_of_the_hand_written_scheduler(prediction_type):
    s = DDIMScheduler(
        num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", prediction_type=prediction_type, clip_sample=True
    )
    s.set_timesteps(10)
    x = torch.randn(2, 3, 2, generator=torch.Generator().manual_seed(0))
    for t in s.timesteps:
        x = s.step(torch.sin(3 * x), t, x).prev_sample
    np.testing.assert_allclose(x.flatten().numpy(), FROZEN_DDIM_LOOP[prediction_type], atol=2e-6)
    np.testing.assert_allclose(
        s.alphas_cumprod[[0, 1, 10, 50, 90, 99]].numpy(), FROZEN_ALPHAS_CUMPROD, rtol=1e-6, atol=1e-8
    )
    g = torch.Generator().manual_seed(0)
    x0, noise = torch.rand(3, 2, 2, generator=g), torch.randn(3, 2, 2, generator=g)
    noisy = s.add_noise(x0, noise, torch.tensor([0, 37, 99]))
    np.testing.assert_allclose(noisy.flatten().numpy(), FROZEN_ADD_NOISE, atol=2e-6)


def test_policy_sampling_and_loss_give_the_frozen_outputs():
    cfg = tiny_config()
    policy = fitted_policy(cfg)
    assert type(policy.noise_scheduler).__module__.startswith("diffusers.")
    pred = policy.predict_action(random_obs(cfg), generator=torch.Generator().manual_seed(0))["action_pred"]
    assert pred.sum().item() == pytest.approx(FROZEN_POLICY_PRED_SUM, abs=1e-4)
    np.testing.assert_allclose(pred[0, 0].numpy(), FROZEN_POLICY_PRED_FIRST, atol=1e-5)
    batch = {
        **random_obs(cfg),
        ACTION: torch.rand(2, cfg.horizon, cfg.action_dim, generator=torch.Generator().manual_seed(2)),
    }
    loss = policy.compute_loss(batch, generator=torch.Generator().manual_seed(3))
    assert loss.item() == pytest.approx(FROZEN_LOSS, abs=1e-5)


def test_ema_starts_as_a_copy_and_then_averages_ever_more_slowly():
    model = torch.nn.Linear(3, 2)
    ema = EMAModel(model, power=0.75, max_decay=0.9999)
    decays = [ema.decay(s) for s in range(2000)]
    assert decays[0] == 0 and all(b >= a for a, b in zip(decays, decays[1:], strict=False)) and decays[-1] < 0.9999
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.step(model)
    ema.step(model)  # the first two steps have decay 0: plain copies
    torch.testing.assert_close(ema.averaged_model.weight, model.weight)
    with torch.no_grad():
        model.weight.fill_(2.0)
    d = ema.decay(ema.optimization_step)
    ema.step(model)
    w = ema.averaged_model.weight
    assert 0 < d < 1 and torch.all((w > 1.0) & (w < 2.0))  # moved towards the new weights, not onto them
    torch.testing.assert_close(w, torch.full_like(w, d * 1.0 + (1 - d) * 2.0))


def lr_factors(schedule, steps, warmup=10, total=110):
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    sched = lr_schedule(opt, warmup, total, schedule)
    out = []
    for s in range(max(steps) + 1):
        if s in steps:
            out.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return out


def test_lr_schedule_warms_up_then_decays_to_zero():
    f = lr_factors("cosine", range(111))
    assert f[0] == 0 and f[5] == pytest.approx(0.5) and f[10] == pytest.approx(1.0)
    assert f[60] == pytest.approx(0.5) and f[110] == pytest.approx(0.0, abs=1e-12)
    assert all(a >= b for a, b in zip(f[10:], f[11:], strict=False))
    for schedule, expected in FROZEN_LR.items():
        np.testing.assert_allclose(lr_factors(schedule, [0, 3, 10, 37, 80, 110]), expected, atol=1e-7)
    with pytest.raises(ValueError, match="'cosine' or 'constant'"):
        lr_schedule(torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0), 1, 2, "step")


# --- data ---------------------------------------------------------------------------
def reference_windows(episode_ends, horizon, pad_before, pad_after):
    """diffusion_policy's SequenceSampler (create_indices + sample_sequence), row indices only."""
    windows = []
    for i, end in enumerate(episode_ends):
        start = 0 if i == 0 else episode_ends[i - 1]
        length = end - start
        for idx in range(-pad_before, length - horizon + pad_after + 1):
            b0, b1 = max(idx, 0) + start, min(idx + horizon, length) + start
            s0 = b0 - (idx + start)
            s1 = horizon - ((idx + horizon + start) - b1)
            rows = np.zeros(horizon, np.int64)
            rows[s0:s1] = np.arange(b0, b1)
            rows[:s0] = rows[s0]
            rows[s1:] = rows[s1 - 1]
            windows.append(rows)
    return np.array(windows)


def test_sequence_windows_pad_at_episode_edges_as_diffusion_policy(source):
    ds = load_dataset(source)
    cfg = get_config("paper")
    data = SequenceDataset([ds], cfg.horizon, cfg.n_obs_steps, cfg.n_action_steps)
    ref = reference_windows(ds.episode_ends, cfg.horizon, cfg.n_obs_steps - 1, cfg.n_action_steps - 1)
    assert len(data) == len(ref)
    np.testing.assert_array_equal(data.rows(np.arange(len(data)), cfg.horizon), ref)
    # The first window of an episode repeats its first observation; no window crosses episodes.
    item = data[0]
    np.testing.assert_array_equal(item[keys.POINT_CLOUD][0], item[keys.POINT_CLOUD][1])
    np.testing.assert_array_equal(item[ACTION], ds.data[keys.DATA_ACTION][[0, 0, 1, 2]])
    e0 = ds.episode_ends[0]
    rows = data.rows(np.arange(len(data)), cfg.horizon)
    assert not np.any((rows.min(1) < e0) & (rows.max(1) >= e0))
    batch = data.batch(np.array([0, 5, len(data) - 1]))
    assert batch[keys.POINT_CLOUD].shape == (3, 2, 512, 3) and batch[keys.AGENT_POS].shape == (3, 2, 8)
    assert batch[ACTION].shape == (3, 4, 8)


def test_datasets_of_different_tasks_are_not_mixed(source, tmp_path):
    ds = load_dataset(source)
    info = DatasetInfo(
        "DemoGen/ButtonSmall-v0", {}, ("button",), ds.info.camera_intrinsics, ds.info.camera_extrinsics, (1, 1)
    )
    other = tmp_path / "other.zarr"
    writer = DemoWriter.create(other, info)
    ep = ds.episode(0)
    writer.append(ep)
    with pytest.raises(
        DatasetError, match="different tasks: .* is 'DemoGen/PickCube-v0', .* is 'DemoGen/ButtonSmall-v0'"
    ):
        train([source, other], tmp_path / "run", tiny_config(), 16, progress=False)


# --- training and checkpoints -----------------------------------------------------
def test_training_lowers_the_loss_and_writes_a_checkpoint(trained):
    result, out = trained
    cfg = tiny_config()
    assert result.steps == 300 and result.obs_action_pairs == 300 * cfg.batch_size
    losses = np.array(result.losses)
    assert np.all(np.isfinite(losses))
    assert losses[-30:].mean() < 0.3 * losses[:30].mean()
    log = json.loads((out / "train_log.json").read_text())
    assert log["steps"] == 300 and len(log["losses"]) == 300 and log["env_id"] == "DemoGen/PickCube-v0"
    ckpt = load_checkpoint(result.checkpoint, device="cpu")
    assert ckpt.env_id == "DemoGen/PickCube-v0" and ckpt.config == cfg
    assert ckpt.meta["obs_action_pairs"] == result.obs_action_pairs and ckpt.meta["num_points"] == 512
    assert bool(ckpt.policy.normalizer.fitted)


def test_budget_in_pairs_rounds_up_to_whole_batches(source, tmp_path):
    cfg = tiny_config(batch_size=8)
    with pytest.warns(UserWarning, match="3-step budget ends within the 20-step warm-up"):
        result = train([source], tmp_path, cfg, obs_action_pairs=20, seed=0, progress=False)
    assert result.steps == math.ceil(20 / 8) and result.obs_action_pairs == 24
    # A batch larger than the dataset still trains (windows repeat within the batch).
    big = tiny_config(batch_size=500, lr_warmup_steps=0)
    assert train([source], tmp_path / "big", big, obs_action_pairs=1000, progress=False).steps == 2


def test_checkpoint_reloads_and_predicts_identically(trained, tmp_path):
    result, _ = trained
    obs = random_obs(get_config("cpu"), b=2, n=512)
    a = load_checkpoint(result.checkpoint, device="cpu").policy
    b = load_checkpoint(result.checkpoint, device="cpu").policy
    act = lambda p, seed: p.predict_action(obs, generator=torch.Generator().manual_seed(seed))["action"]
    torch.testing.assert_close(act(a, 3), act(b, 3), rtol=0, atol=0)
    assert not torch.equal(act(a, 3), act(a, 4))  # the seed does drive the sampling
    with pytest.raises(CheckpointError, match="only EMA weights"):
        load_checkpoint(result.checkpoint, use_ema=False)
    # An in-memory policy saved and reloaded acts exactly as before; with EMA the EMA
    # weights are the default and the raw ones come back on request.
    policy = fitted_policy(tiny_config())
    path = save_checkpoint(tmp_path / "p.pt", policy, "DemoGen/PickCube-v0")
    torch.testing.assert_close(act(policy, 7), act(load_checkpoint(path, device="cpu").policy, 7), rtol=0, atol=0)
    ema = EMAModel(policy)
    with torch.no_grad():
        for w in policy.parameters():
            w.add_(0.1)
    path = save_checkpoint(tmp_path / "ema.pt", policy, "DemoGen/PickCube-v0", ema=ema, include_raw=True)
    averaged = load_checkpoint(path, device="cpu").policy
    raw = load_checkpoint(path, device="cpu", use_ema=False).policy
    torch.testing.assert_close(act(averaged, 7), act(ema.averaged_model, 7), rtol=0, atol=0)
    torch.testing.assert_close(act(raw, 7), act(policy, 7), rtol=0, atol=0)
    assert not torch.equal(act(raw, 7), act(averaged, 7))
    # A checkpoint written before agent_pos_quat_norm existed reads as the min-max scaling it
    # was fitted with, and acts as before (the normaliser's statistics are in the weights).
    payload = torch.load(result.checkpoint, map_location="cpu", weights_only=True)
    del payload["config"]["agent_pos_quat_norm"]
    torch.save(payload, tmp_path / "old.pt")
    old = load_checkpoint(tmp_path / "old.pt", device="cpu")
    assert old.config.agent_pos_quat_norm == "range"
    torch.testing.assert_close(act(old.policy, 3), act(a, 3), rtol=0, atol=0)


def test_bad_checkpoints_say_what_was_expected(trained, tmp_path):
    result, _ = trained
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="format='demogen_gym.dp3'.*found \\['weights'\\]"):
        load_checkpoint(tmp_path / "foreign.pt")
    (tmp_path / "text.pt").write_text("not torch")
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        load_checkpoint(tmp_path / "text.pt")
    with pytest.raises(CheckpointError, match="trained on 'DemoGen/PickCube-v0', but the task is 'DemoGen/BoxLid-v0'"):
        load_checkpoint(result.checkpoint, env_id="DemoGen/BoxLid-v0")


def test_train_cli(source, tmp_path, capsys):
    sets = [f"--set={k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in TINY.items()]
    args = ["--dataset", str(source), "--config", "cpu", "--obs-action-pairs", "32", "--out", str(tmp_path)]
    assert main([*args, *sets, "--set", "lr_warmup_steps=1", "--no-progress"]) == 0
    assert "trained 2 steps (32 obs-action pairs)" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "ckpt.pt", device="cpu").config == tiny_config(lr_warmup_steps=1)
    with pytest.raises(SystemExit):
        main([*args, "--set", "no_such_field=1"])
    assert "unknown DP3Config fields ['no_such_field']" in capsys.readouterr().err
