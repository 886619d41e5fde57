"""Ensemble training equals individual training; determinism; schedules; the Stage-2 residual."""

from dataclasses import replace

import pytest
import torch

from policies import (
    STAGE2,
    ChunkDataset,
    Ensemble,
    LoraSpec,
    PolicyConfig,
    TrainConfig,
    ema_weight_at,
    lr_at,
    matmul_precision,
    steps_for_epochs,
    train,
    train_ensemble,
)
from policies.model import LoraAdapter, streams
from policies.training import DRAW_BLOCK, _draw

CFG = PolicyConfig(obs_dim=5, horizon=4, n_action_steps=2, hidden=32, depth=2)
TC = TrainConfig(steps=300, lr=3e-3, warmup_steps=20, batch_size=16)


@pytest.fixture(autouse=True)
def _seeded():
    """Fake inputs come from torch's global RNG: seed it so every run sees the same ones."""
    torch.manual_seed(0)


def _dataset(n_episodes: int, seed: int, shift: float = 0.0, horizon: int = 4) -> ChunkDataset:
    gen = torch.Generator().manual_seed(seed)
    obs = [torch.randn(12, 5, generator=gen) + shift for _ in range(n_episodes)]
    act = [o[:, :1] + 0.1 * torch.randn(12, 7, generator=gen) + shift for o in obs]
    return ChunkDataset.from_episodes(obs, act, horizon=horizon)


def _assert_same_member(ens: Ensemble, m: int, single: Ensemble) -> None:
    for (name, p), q in zip(ens.state_dict().items(), single.state_dict().values(), strict=True):
        torch.testing.assert_close(p[m : m + 1], q, rtol=1e-4, atol=1e-5, msg=name)


def assert_identical_member(ens: Ensemble, m: int, single: Ensemble) -> None:
    """Member m of a stacked ensemble equals `single` (a one-member ensemble) bit for bit."""
    for (name, p), q in zip(ens.state_dict().items(), single.state_dict().values(), strict=True):
        assert torch.equal(p[m : m + 1], q), name


def test_ensemble_members_match_individual_training():
    datasets = [_dataset(2, 0), _dataset(3, 1), _dataset(5, 2, shift=1.0)]  # 24, 36, 60 windows
    seeds = [0, 1, 7]
    # Members follow their own schedules and lengths (the first stops 110 steps early, in the
    # middle of a draw block) and average their weights at their own rates.
    tcs = [replace(TC, steps=190), TC, replace(TC, lr=1e-3, warmup_steps=0, ema_decay=0.99)]
    ens = train_ensemble(CFG, tcs, datasets, seeds)
    assert [len(x) for x in ens.losses] == [190, TC.steps, TC.steps]
    for m in range(3):
        alone = train(CFG, tcs[m], datasets[m], seed=seeds[m])
        _assert_same_member(ens.ensemble, m, alone.policy.ensemble)
        torch.testing.assert_close(ens.losses[m], torch.tensor(alone.losses), rtol=1e-4, atol=1e-5)
    # The members really differ, so the comparison above could fail.
    assert (
        ens.ensemble.layers["in"].weight[0] - ens.ensemble.layers["in"].weight[1]
    ).abs().max() > 0.1


def test_training_is_deterministic_and_depends_on_seed_and_data():
    ds = _dataset(3, 0)
    tc = replace(TC, steps=60)
    a, b = train(CFG, tc, ds, seed=3), train(CFG, tc, ds, seed=3)
    assert a.losses == b.losses
    for p, q in zip(a.policy.state_dict().values(), b.policy.state_dict().values(), strict=True):
        assert torch.equal(p, q)
    assert train(CFG, tc, ds, seed=4).losses != a.losses
    assert train(CFG, tc, _dataset(3, 9), seed=3).losses != a.losses


def test_schedules_warm_up_then_decay_to_zero_and_stop():
    tc = TrainConfig(steps=1000, lr=1e-3, warmup_steps=100)
    lrs = [lr_at(tc, s) for s in range(tc.steps + 5)]
    assert lrs[0] == pytest.approx(1e-5) and lrs[99] == pytest.approx(1e-3)
    assert all(x < y for x, y in zip(lrs[:99], lrs[1:100], strict=True))
    assert all(x >= y for x, y in zip(lrs[100:], lrs[101:], strict=False))
    assert lrs[999] == pytest.approx(0.0, abs=1e-12) and lrs[1000:] == [0.0] * 5
    half = replace(tc, final_lr_fraction=0.5)
    assert lr_at(half, 999) == pytest.approx(0.5e-3)
    s2 = [lr_at(STAGE2, s) for s in range(STAGE2.steps)]
    assert s2[0] == pytest.approx(STAGE2.lr) and s2[-1] == pytest.approx(0.0, abs=1e-12)
    # The average's weight: 0.9 at step 0 (early weights fade fast), falling to 1 - ema_decay
    # once (1 + step) / (10 + step) passes the decay; 0 once the stage is over.
    w = [ema_weight_at(tc, s) for s in range(tc.steps + 1)]
    assert w[0] == pytest.approx(0.9) and w[500] == pytest.approx(9 / 510)
    assert all(x >= y for x, y in zip(w[:-1], w[1:-1], strict=False)) and w[-1] == 0.0
    assert ema_weight_at(replace(tc, steps=20_000), 10_000) == pytest.approx(1 - tc.ema_decay)


def test_epochs_set_the_steps_with_a_floor():
    assert steps_for_epochs(100, 5_000, 256, 500) == 1954  # ceil(100 * 5000 / 256)
    assert steps_for_epochs(100, 500, 256, 500) == 500  # the floor
    assert steps_for_epochs(200, 5_000, 256, 500) == 2 * steps_for_epochs(100, 5_000, 256, 0) - 1
    with pytest.raises(ValueError, match="windows"):
        steps_for_epochs(10, 0, 256, 1)


def test_adamw_and_ema_equal_torch_adamw_and_a_hand_average():
    """One member trained by train() against torch.optim.AdamW on the same minibatches, with
    the moving average written out by hand: the weights train() returns are that average."""
    ds, seed = _dataset(3, 0), 5
    tc = replace(TC, steps=70, weight_decay=0.1, ema_decay=0.95)
    got = train(CFG, tc, ds, seed=seed).policy.ensemble
    ref = Ensemble.initialise(CFG, [seed], [ds])
    params = [p for p in ref.parameters()]
    opt = torch.optim.AdamW(params, lr=tc.lr, weight_decay=tc.weight_decay)
    avg = [p.detach().clone() for p in params]
    gen = torch.Generator().manual_seed(streams(seed).data)
    with torch.no_grad():
        obs, act = ref.obs_norm.normalize(ds.obs[None]), ref.action_norm.normalize(ds.actions[None])
    for step in range(tc.steps):
        if step % DRAW_BLOCK == 0:
            block = _draw(
                [gen], [len(ds)], DRAW_BLOCK, (tc.batch_size, CFG.horizon, CFG.action_dim)
            )
        idx, t, noise = (x[step % DRAW_BLOCK] for x in block)
        for group in opt.param_groups:
            group["lr"] = lr_at(tc, step)
        opt.zero_grad()
        ref.normalised_loss(obs[:, idx[0]], act[:, idx[0]], t, noise).mean().backward()
        opt.step()
        with torch.no_grad():
            for a, p in zip(avg, params, strict=True):
                a.mul_(1 - ema_weight_at(tc, step)).add_(p, alpha=ema_weight_at(tc, step))
    for (name, p), a in zip(got.named_parameters(), avg, strict=True):
        torch.testing.assert_close(p, a, rtol=1e-4, atol=1e-5, msg=name)
    # The average is not the last weights, so the comparison above could fail.
    assert max((a - p).abs().max() for a, p in zip(avg, params, strict=True)) > 1e-3


def test_train_rejects_inconsistent_inputs():
    ds = _dataset(2, 0)
    with pytest.raises(ValueError, match="obs_dim"):
        train(replace(CFG, obs_dim=6), TC, ds)
    with pytest.raises(ValueError, match="seeds"):
        train_ensemble(CFG, TC, [ds, ds], [0])
    with pytest.raises(ValueError, match="batch_size"):
        train_ensemble(CFG, [TC, replace(TC, batch_size=8)], [ds, ds], [0, 1])
    with pytest.raises(ValueError, match="init"):
        train_ensemble(CFG, TC, [ds], [0], trainable="lora")
    with pytest.raises(ValueError, match="lora"):
        train_ensemble(CFG, TC, [ds], [0], lora=LoraSpec())
    with pytest.raises(ValueError, match="warmup_steps"):
        TrainConfig(steps=10, warmup_steps=20)
    with pytest.raises(ValueError, match="ema_decay"):
        TrainConfig(ema_decay=1.0)


@pytest.fixture(scope="module")
def stage1() -> Ensemble:
    return train_ensemble(
        CFG, replace(TC, steps=100), [_dataset(3, 0), _dataset(4, 1)], [0, 1]
    ).ensemble


S2 = replace(STAGE2, steps=80, lr=3e-3, batch_size=16)
LORA = LoraSpec(rank=4, alpha=8)


def _boundary() -> list[ChunkDataset]:
    return [_dataset(2, 5, shift=2.0), _dataset(3, 6, shift=-2.0)]


def test_zero_init_lora_equals_theta0_exactly(stage1):
    s2 = train_ensemble(
        CFG, replace(S2, steps=0), _boundary(), [0, 1], stage1, "lora", LORA
    ).ensemble
    obs = torch.randn(2, 9, 5)
    assert (
        s2.predict_action_chunk(obs, seed=0) - stage1.predict_action_chunk(obs, seed=0)
    ).abs().max() == 0
    assert all(s2.layers[n].adapter is not None for n in CFG.layer_names)


def test_only_adapters_receive_gradients(stage1):
    s2 = stage1.with_lora(LORA, seeds=[0, 1])
    s2.set_trainable("lora")
    obs, act = torch.randn(2, 6, 5), torch.randn(2, 6, 4, 7)
    s2.compute_loss(obs, act, torch.rand(2, 6), torch.randn(2, 6, 4, 7)).mean().backward()
    for name, p in s2.named_parameters():
        if ".adapter." in name:
            assert p.grad is not None, name
        else:
            assert p.grad is None, name
    # B starts at zero, so it is the adapter tensor that moves first.
    assert s2.layers["out"].adapter.B.grad.abs().max() > 0


def test_stage2_lora_keeps_theta0_bit_identical_and_learns(stage1):
    before = {k: v.clone() for k, v in stage1.state_dict().items()}
    res = train_ensemble(CFG, S2, _boundary(), [0, 1], stage1, "lora", LORA)
    s2 = res.ensemble.state_dict()
    for k, v in before.items():
        assert torch.equal(s2[k], v), k  # theta_0 and the normalisers inside Stage 2
        assert torch.equal(stage1.state_dict()[k], v), k  # and the caller's init
    assert s2["layers.out.adapter.B"].abs().max() > 0 and s2["layers.in.adapter.G"].abs().max() > 0
    assert all(x[-10:].mean() < x[:10].mean() for x in res.losses)


def test_fullft_trains_every_parameter_and_leaves_init_alone(stage1):
    before = stage1.layers["in"].weight.clone()
    res = train_ensemble(CFG, S2, _boundary(), [0, 1], stage1, "all")
    assert torch.equal(stage1.layers["in"].weight, before)
    assert not torch.equal(res.ensemble.layers["in"].weight, before)
    assert res.ensemble.lora is None


def test_lora_targets_select_layers_and_gate_follows_time():
    ens = Ensemble(CFG, 1, LoraSpec(rank=2, targets=("out",)))
    assert [n for n in CFG.layer_names if ens.layers[n].adapter is not None] == ["out"]
    with pytest.raises(ValueError, match="targets"):
        LoraSpec(targets=("decoder",)).targeted(CFG.layer_names)
    adapter = LoraAdapter(1, 3, 2, 8, LoraSpec(rank=2, alpha=4))
    assert adapter.scaling == 2.0
    torch.nn.init.normal_(adapter.A), torch.nn.init.normal_(adapter.B)
    x, t0, t1 = torch.randn(1, 4, 3), torch.zeros(1, 4, 8), torch.ones(1, 4, 8)
    assert torch.equal(adapter(x, t0), adapter(x, t1))  # G = 0: g(t) = 1 for every t
    torch.nn.init.normal_(adapter.G)
    assert not torch.allclose(adapter(x, t0), adapter(x, t1))


def test_bf16_training_keeps_ensemble_equal_to_one_by_one_and_leaves_decoding_in_fp32():
    """train.matmul bf16: training's matmuls run in bfloat16 (the weights differ from fp32's,
    the loss barely), an ensemble member still equals the same policy trained alone bit for bit,
    and decoding is fp32 whatever the setting."""
    datasets, seeds = [_dataset(2, 0), _dataset(3, 1)], [0, 1]
    tc = replace(TC, steps=60)
    fp32 = train_ensemble(CFG, tc, datasets, seeds)
    with matmul_precision("bf16", "cpu") as resolved:
        assert resolved == "bf16"
        bf16 = train_ensemble(CFG, tc, datasets, seeds)
        for m in range(2):
            alone = train(CFG, tc, datasets[m], seed=seeds[m]).policy.ensemble
            assert_identical_member(bf16.ensemble, m, alone)
    w32, w16 = fp32.ensemble.layers["in"].weight, bf16.ensemble.layers["in"].weight
    assert (w32 - w16).abs().max() > 1e-6  # bf16 really ran
    torch.testing.assert_close(
        bf16.losses[0][-20:].mean(), fp32.losses[0][-20:].mean(), rtol=0.05, atol=0
    )
    obs = torch.randn(2, 6, CFG.obs_dim)
    plain = fp32.ensemble.predict_action_chunk(obs, seed=3)
    with matmul_precision("bf16", "cpu"):
        assert torch.equal(fp32.ensemble.predict_action_chunk(obs, seed=3), plain)


def test_auto_precision_resolves_by_device(monkeypatch):
    from policies import model

    monkeypatch.setattr(model, "native_bf16", lambda: True)
    assert [model.resolve(p, "cpu") for p in ("auto", "tf32", "fp32", "bf16")] == [
        "bf16", "fp32", "fp32", "bf16"
    ]  # fmt: skip
    assert model.resolve("auto", "cuda") == "tf32"
    monkeypatch.setattr(model, "native_bf16", lambda: False)
    assert model.resolve("auto", "cpu") == "fp32"
    with pytest.raises(ValueError, match="precision: use one of"):
        model.resolve("fp16", "cpu")


def test_matmul_precision_sets_cudnn_the_same_way_and_restores_torch_settings():
    """The convolutions follow train.matmul (torch's default is TF32 for them whatever the
    matmuls do) with cuDNN's deterministic algorithms only, and the block leaves torch's global
    settings as it found them. The flags are torch's and settable without a GPU."""
    matmul, cudnn = torch.backends.cuda.matmul, torch.backends.cudnn
    before = matmul.fp32_precision, cudnn.conv.fp32_precision, cudnn.deterministic
    for precision, expected in (("tf32", "tf32"), ("fp32", "ieee"), ("bf16", "ieee")):
        with matmul_precision(precision, "cuda"):
            assert (matmul.fp32_precision, cudnn.conv.fp32_precision) == (expected, expected)
            assert cudnn.deterministic
        assert (matmul.fp32_precision, cudnn.conv.fp32_precision, cudnn.deterministic) == before
