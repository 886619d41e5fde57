"""Windows, checkpoints and the bad-input errors of the policies package."""

from dataclasses import replace

import pytest
import torch

from policies import (
    RANGE_FLOOR,
    STAGE2,
    ChunkDataset,
    Ensemble,
    FlowPolicy,
    LoraSpec,
    PolicyConfig,
    TrainConfig,
    load_checkpoint,
    save_checkpoint,
    train,
    train_ensemble,
)

CFG = PolicyConfig(
    obs_dim=4, horizon=3, n_action_steps=2, hidden=16, depth=2, flow_steps=4,
    obs_units=("m", "m", "rad", "cmd"), action_units=("m/step",) * 3 + ("rad/step",) * 3 + ("cmd",),
    held_actions=(3, 4, 5),
)  # fmt: skip


@pytest.fixture(autouse=True)
def _seeded():
    """Fake inputs come from torch's global RNG: seed it so every run sees the same ones."""
    torch.manual_seed(0)


def _dataset(seed: int, shift: float = 0.0) -> ChunkDataset:
    gen = torch.Generator().manual_seed(seed)
    obs = [torch.randn(6, 4, generator=gen) * 3 + shift for _ in range(3)]
    act = [torch.randn(6, 7, generator=gen) * 2 + shift for _ in range(3)]
    return ChunkDataset.from_episodes(obs, act, horizon=3)


def test_windows_repeat_the_last_action():
    obs = [torch.arange(3.0)[:, None].expand(3, 2), torch.full((1, 2), 9.0)]
    act = [torch.arange(3.0)[:, None].expand(3, 7), torch.full((1, 7), 5.0)]
    ds = ChunkDataset.from_episodes(obs, act, horizon=3)
    assert len(ds) == 4 and (ds.obs_dim, ds.horizon, ds.action_dim) == (2, 3, 7)
    expected = [[0, 1, 2], [1, 2, 2], [2, 2, 2], [5, 5, 5]]
    assert ds.actions[..., 0].tolist() == expected
    assert ds.obs[:, 0].tolist() == [0, 1, 2, 9]


def _assert_round_trip(obj, path) -> None:
    save_checkpoint(path, obj)
    loaded = load_checkpoint(path)
    assert type(loaded) is type(obj)
    for (k, v), (k2, v2) in zip(obj.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2), k
    ens = obj.ensemble if isinstance(obj, FlowPolicy) else obj
    back = loaded.ensemble if isinstance(loaded, FlowPolicy) else loaded
    assert (back.cfg, back.lora) == (ens.cfg, ens.lora)
    obs = torch.randn(ens.size, 5, 4)
    assert torch.equal(
        back.predict_action_chunk(obs, seed=1), ens.predict_action_chunk(obs, seed=1)
    )


def test_checkpoint_round_trip_is_exact(tmp_path):
    tc = TrainConfig(steps=30, lr=3e-3, warmup_steps=5, batch_size=8)
    stage1 = train_ensemble(CFG, tc, [_dataset(0), _dataset(1, shift=2.0)], [0, 1]).ensemble
    assert stage1.obs_norm.centre.abs().max() > 0.5  # normalisers differ from their defaults
    s2_tc = replace(STAGE2, steps=20, lr=3e-3, batch_size=8)
    lora = LoraSpec(rank=3, alpha=6, targets=("hidden", "out"))
    stage2 = train_ensemble(CFG, s2_tc, [_dataset(2), _dataset(3)], [0, 1], stage1, "lora", lora)
    assert stage2.ensemble.layers["out"].adapter.B.abs().max() > 0  # adapters hold real values
    _assert_round_trip(stage1, tmp_path / "s1.safetensors")
    _assert_round_trip(stage2.ensemble, tmp_path / "s2.safetensors")
    _assert_round_trip(stage2.ensemble.member(1), tmp_path / "member.safetensors")


def test_member_and_stack_are_inverse():
    policy = train(
        CFG, TrainConfig(steps=5, warmup_steps=0, batch_size=8), _dataset(0), seed=0
    ).policy
    other = train(
        CFG, TrainConfig(steps=5, warmup_steps=0, batch_size=8), _dataset(1), seed=1
    ).policy
    ens = Ensemble.stack([policy, other])
    obs = torch.randn(2, 3, 4)
    chunks = ens.predict_action_chunk(obs, seed=0)
    # Same weights and noise; only the batched matmul's rounding may differ with M.
    torch.testing.assert_close(chunks[1], other.predict_action_chunk(obs[1], seed=0))
    torch.testing.assert_close(ens.member(0).predict_action_chunk(obs[0], seed=0), chunks[0])
    assert torch.equal(
        Ensemble.stack([ens.member(0), ens.member(1)]).predict_action_chunk(obs, seed=0), chunks
    )
    with pytest.raises(ValueError, match="policies"):
        Ensemble.stack([policy, Ensemble(replace(CFG, hidden=8), 1)])


def test_dataset_rejects_bad_episodes():
    good_o, good_a = torch.zeros(4, 4), torch.zeros(4, 7)
    with pytest.raises(ValueError, match="obs_list"):
        ChunkDataset.from_episodes([], [], horizon=3)
    nan = good_a.clone()
    nan[2, 1] = float("nan")
    with pytest.raises(ValueError, match=r"act_list\[1\]: contains NaN"):
        ChunkDataset.from_episodes([good_o, good_o], [good_a, nan], horizon=3)
    with pytest.raises(ValueError, match=r"obs_list\[1\]: width 5"):
        ChunkDataset.from_episodes([good_o, torch.zeros(4, 5)], [good_a, good_a], horizon=3)
    with pytest.raises(ValueError, match=r"act_list\[0\]: 3 steps"):
        ChunkDataset.from_episodes([good_o], [good_a[:3]], horizon=3)
    with pytest.raises(ValueError, match="act_list"):
        ChunkDataset.from_episodes([good_o], [good_a, good_a], horizon=3)


def test_policy_rejects_bad_batches():
    policy = train(CFG, TrainConfig(steps=2, warmup_steps=0, batch_size=4), _dataset(0)).policy
    with pytest.raises(ValueError, match=r"obs: expected shape \(\*, 4\)"):
        policy.predict_action_chunk(torch.zeros(2, 5))
    with pytest.raises(ValueError, match="obs"):
        policy.select_action(torch.zeros(2, 3))
    bad_obs = torch.zeros(2, 4)
    bad_obs[1, 2] = float("nan")
    with pytest.raises(ValueError, match="obs: contains NaN"):
        policy({"obs": bad_obs, "actions": torch.zeros(2, 3, 7)})
    bad_act = torch.zeros(2, 3, 7)
    bad_act[0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="actions: contains NaN"):
        policy({"obs": torch.zeros(2, 4), "actions": bad_act})
    with pytest.raises(ValueError, match="actions: expected shape"):
        policy({"obs": torch.zeros(2, 4), "actions": torch.zeros(2, 4, 7)})
    with pytest.raises(ValueError, match="obs"):
        policy.ensemble.predict_action_chunk(torch.zeros(2, 3, 4))  # 2 members for an ensemble of 1


def test_normaliser_maps_the_data_to_unit_range_and_back():
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(50, 4, generator=gen) * torch.tensor([0.2, 0.1, 0.5, 0.0]) + 0.3
    act = torch.randn(50, 1, 7, generator=gen) * 0.004
    ens = Ensemble.initialise(CFG, [0], [ChunkDataset(obs, act.expand(50, 3, 7).contiguous())])
    z = ens.obs_norm.normalize(obs[None])
    # Min-max: the data span exactly [-1, 1] on every dimension that varies.
    torch.testing.assert_close(z[0, :, :3].amin(0), -torch.ones(3))
    torch.testing.assert_close(z[0, :, :3].amax(0), torch.ones(3))
    torch.testing.assert_close(ens.obs_norm.unnormalize(z), obs[None], rtol=1e-5, atol=1e-6)
    # A constant dimension divides by its unit's floor ('cmd': 0.5), so 0.1 off reads 0.2.
    assert ens.obs_norm.span[0, 3] == RANGE_FLOOR["cmd"]
    off = obs[None, :1].clone()
    off[..., 3] += 0.1
    assert ens.obs_norm.normalize(off)[0, 0, 3].item() == pytest.approx(0.2)


def test_normaliser_floors_follow_the_units():
    """Positions in metres and per-step displacements differ a hundredfold: each has its floor."""
    still = ChunkDataset(torch.full((10, 4), 0.5), torch.full((10, 3, 7), 1e-4))
    ens = Ensemble.initialise(CFG, [0], [still])
    assert ens.obs_norm.span[0].tolist() == pytest.approx([RANGE_FLOOR[u] for u in CFG.obs_units])
    assert ens.action_norm.span[0, :3].tolist() == pytest.approx([RANGE_FLOOR["m/step"]] * 3)
    assert ens.action_norm.span[0, 6].item() == pytest.approx(RANGE_FLOOR["cmd"])
    assert RANGE_FLOOR["m/step"] < RANGE_FLOOR["m"]
    with pytest.raises(ValueError, match="obs_units"):
        replace(CFG, obs_units=("m", "furlong", "m", "m"))
    with pytest.raises(ValueError, match="obs_units"):
        replace(CFG, obs_units=("m",))


def test_held_actions_are_never_learned_or_sampled():
    """Held dimensions (rotation deltas when yaw is no condition) normalise to 0, drop out of the
    loss and decode to their training mean whatever the network outputs."""
    gen = torch.Generator().manual_seed(0)
    act = torch.randn(40, 3, 7, generator=gen)
    ds = ChunkDataset(torch.randn(40, 4, generator=gen), act)
    ens = Ensemble.initialise(CFG, [0], [ds])
    assert (ens.action_norm.normalize(act[None])[..., 3:6] == 0).all()
    chunk = ens.predict_action_chunk(torch.randn(1, 8, 4), seed=0)
    mean = act[:, 0, 3:6].mean(0)
    torch.testing.assert_close(chunk[..., 3:6], mean.expand(1, 8, 3, 3))
    # The loss ignores what the network says on held dimensions.
    obs_n, act_n = ens.obs_norm.normalize(ds.obs[None]), ens.action_norm.normalize(act[None])
    t, noise = torch.rand(1, 40), torch.randn(1, 40, 3, 7)
    before = ens.normalised_loss(obs_n, act_n, t, noise)
    with torch.no_grad():
        ens.layers["out"].bias.view(1, 3, 7)[..., 3:6] += 5.0
    torch.testing.assert_close(ens.normalised_loss(obs_n, act_n, t, noise), before)
    with pytest.raises(ValueError, match="held_actions"):
        replace(CFG, held_actions=tuple(range(7)))
