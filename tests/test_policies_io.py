"""Windows, checkpoints and the bad-input errors of the policies package."""

from dataclasses import replace

import pytest
import torch

from policies import (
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

CFG = PolicyConfig(obs_dim=4, horizon=3, n_action_steps=2, hidden=16, depth=2, flow_steps=4)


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
    assert stage1.obs_norm.mean.abs().max() > 0.5  # normalisers differ from their defaults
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
