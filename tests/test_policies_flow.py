"""Flow-matching helpers pinned analytically, the loss shape, seeded sampling, the action queue,
and a fit of a known conditional field."""

import pytest
import torch

from policies import ChunkDataset, Ensemble, FlowPolicy, PolicyConfig, TrainConfig, train
from policies.flow_matching import euler_integrate, interpolate, sample_time, target_velocity

# Sampled with the training noise, so that seeds and generators matter.
SMALL = PolicyConfig(obs_dim=3, horizon=4, hidden=32, depth=2, n_action_steps=3, noise_scale=1.0)


@pytest.fixture(autouse=True)
def _seeded():
    """Fake inputs come from torch's global RNG: seed it so every run sees the same ones."""
    torch.manual_seed(0)


def _fresh(cfg: PolicyConfig, seed: int = 0) -> FlowPolicy:
    ds = ChunkDataset(torch.randn(20, cfg.obs_dim), torch.randn(20, cfg.horizon, cfg.action_dim))
    return FlowPolicy(Ensemble.initialise(cfg, [seed], [ds]))


def test_euler_integrate_constant_velocity_is_exact():
    x1 = torch.tensor([[0.5, -2.0], [3.0, 1.25]])
    c = torch.tensor([[0.25, 1.0], [-0.5, 2.0]])
    # dt = -1/8 is exact in binary, so every partial sum is exact too.
    assert torch.equal(euler_integrate(lambda x, t: c, x1, n_steps=8), x1 - c)
    torch.testing.assert_close(euler_integrate(lambda x, t: c, x1, n_steps=10), x1 - c)


def test_euler_integrate_visits_times_from_noise_to_data():
    seen = []
    euler_integrate(lambda x, t: seen.append(t) or torch.zeros_like(x), torch.zeros(1), n_steps=4)
    assert seen == [1.0, 0.75, 0.5, 0.25]


def test_interpolate_endpoints_and_target_velocity():
    x0, noise = torch.randn(2, 5, 4, 7), torch.randn(2, 5, 4, 7)
    assert torch.equal(interpolate(x0, noise, torch.zeros(2, 5)), x0)
    assert torch.equal(interpolate(x0, noise, torch.ones(2, 5)), noise)
    t, h = torch.full((2, 5), 0.3), 1e-3
    finite_diff = (interpolate(x0, noise, t + h) - interpolate(x0, noise, t - h)) / (2 * h)
    torch.testing.assert_close(finite_diff, target_velocity(x0, noise), atol=1e-3, rtol=1e-3)


def test_sample_time_is_seeded_and_in_range():
    a = sample_time((4000,), torch.Generator().manual_seed(3))
    assert torch.equal(a, sample_time((4000,), torch.Generator().manual_seed(3)))
    assert not torch.equal(a, sample_time((4000,), torch.Generator().manual_seed(4)))
    assert a.min() >= 0.001 and a.max() <= 1.0
    # Beta(1.5, 1) has mean 0.6: the noisy end is weighted, as in openpi.
    assert abs(a.mean().item() - (0.6 * 0.999 + 0.001)) < 0.02


def test_loss_has_shape_batch_by_horizon_and_is_finite():
    policy, B = _fresh(SMALL), 5
    obs, act = torch.randn(B, 3), torch.randn(B, 4, 7)
    loss = policy.compute_loss(obs, act, torch.rand(B), torch.randn(B, 4, 7))
    assert loss.shape == (B, SMALL.horizon)
    assert torch.isfinite(loss).all() and (loss > 0).all()
    mean, metrics = policy({"obs": obs, "actions": act}, generator=torch.Generator().manual_seed(0))
    assert mean.shape == () and abs(metrics["loss"] - mean.item()) < 1e-6
    ens = Ensemble.stack([policy, _fresh(SMALL, seed=1)])
    stacked = ens.compute_loss(
        obs.expand(2, B, 3), act.expand(2, B, 4, 7), torch.rand(2, B), torch.randn(2, B, 4, 7)
    )
    assert stacked.shape == (2, B, SMALL.horizon)


def test_seeded_sampling_is_reproducible():
    policy, obs = _fresh(SMALL), torch.randn(6, 3)
    a = policy.predict_action_chunk(obs, seed=11)
    assert a.shape == (6, SMALL.horizon, SMALL.action_dim)
    assert torch.equal(a, policy.predict_action_chunk(obs, seed=11))
    assert not torch.equal(a, policy.predict_action_chunk(obs, seed=12))


def test_the_chunk_sampler_decodes_what_predict_action_chunk_does():
    """Evaluation decodes through chunk_sampler (graph-replayed on CUDA): the same generator
    gives the same chunks call after call, and a bad obs shape is refused as before."""
    ens = Ensemble.stack([_fresh(SMALL), _fresh(SMALL, seed=1)])
    obs = torch.randn(2, 5, 3)
    decode = ens.chunk_sampler(graph=True)
    gens = [torch.Generator().manual_seed(3) for _ in range(2)]
    for _ in range(3):
        want = ens.predict_action_chunk(obs, generator=gens[0])
        assert torch.equal(decode(obs, generator=gens[1]), want)
    with pytest.raises(ValueError, match="obs"):
        decode(torch.randn(3, 5, 3))


def test_select_action_executes_n_action_steps_per_chunk():
    policy, obs = _fresh(SMALL), torch.randn(2, 3)
    policy.reset(seed=5)
    actions = torch.stack([policy.select_action(obs) for _ in range(6)], dim=1)  # (B, 6, A)
    gen = torch.Generator().manual_seed(5)
    first = policy.ensemble.predict_action_chunk(obs[None], generator=gen)[0]
    second = policy.ensemble.predict_action_chunk(obs[None], generator=gen)[0]
    assert torch.equal(actions, torch.cat([first[:, :3], second[:, :3]], dim=1))
    policy.reset(seed=5)
    assert torch.equal(policy.select_action(obs), first[:, 0])


def test_fits_a_linear_conditional_field():
    # Each episode holds its condition p (3,) fixed; actions are W p + b plus noise, so the
    # best chunk is (W p + b) repeated and a policy that ignores p errs by the action spread.
    gen = torch.Generator().manual_seed(0)
    W, b = torch.randn(3, 7, generator=gen), torch.randn(7, generator=gen)
    ps = torch.rand(60, 3, generator=gen) * 2 - 1
    obs = [p.expand(10, 3) for p in ps]
    act = [(p @ W + b).expand(10, 7) + 0.02 * torch.randn(10, 7, generator=gen) for p in ps]
    ds = ChunkDataset.from_episodes(obs, act, horizon=4)
    cfg = PolicyConfig(obs_dim=3, horizon=4, n_action_steps=4, hidden=64, depth=2)
    res = train(cfg, TrainConfig(steps=1000, lr=3e-3, warmup_steps=50), ds, seed=0)
    assert sum(res.losses[-50:]) / 50 < 0.25 * sum(res.losses[:50]) / 50
    test_p = torch.rand(128, 3, generator=gen) * 2 - 1
    target = (test_p @ W + b)[:, None].expand(128, 4, 7)
    err = (res.policy.predict_action_chunk(test_p, seed=0) - target).abs().mean()
    spread = (target - target.mean(dim=0)).abs().mean()
    assert err < 0.1 * spread, (err, spread)
