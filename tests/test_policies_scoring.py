"""Teacher-forced deviation by hand, its independence from the cohort, top-k and expansion."""

import numpy as np
import pytest
import torch

from policies import ChunkDataset, Ensemble, PolicyConfig, deviation, expansion_sampler

# Sampled with the training noise, so that the seed matters.
CFG = PolicyConfig(obs_dim=2, horizon=2, n_action_steps=1, hidden=16, depth=1, noise_scale=1.0)


@pytest.fixture(autouse=True)
def _seeded():
    """Fake inputs come from torch's global RNG: seed it so every run sees the same ones."""
    torch.manual_seed(0)


def _ensemble(members: int) -> Ensemble:
    ds = ChunkDataset(torch.randn(30, 2), torch.randn(30, 2, 7))
    return Ensemble.initialise(CFG, list(range(members)), [ds] * members)


def test_deviation_matches_a_hand_computation():
    ens = _ensemble(2)
    # A zero action span makes every decoded chunk equal the action centre, whatever the noise.
    ens.action_norm.span.zero_()
    ens.action_norm.centre[0] = 0.0
    ens.action_norm.centre[1] = 1.0
    a = torch.tensor([0.0, 1.0, 4.0])[:, None].expand(3, 7)  # 3 steps, every action dim alike
    b = torch.tensor([2.0, 2.0])[:, None].expand(2, 7)
    obs3, obs2 = torch.zeros(3, 2), torch.ones(2, 2)
    e = deviation(ens, [[(obs3, a), (obs2, b)], [(obs3, a)]], seed=0)
    # Member 0 decodes 0 everywhere. Demo a's chunks (H = 2, last action repeated):
    # [0, 1], [1, 4], [4, 4] -> mean |error| 0.5, 2.5, 4 -> e = 7 / 3. Demo b: [2, 2] twice -> 2.
    torch.testing.assert_close(e[0], torch.tensor([7 / 3, 2.0]))
    # Member 1 decodes 1: errors [1, 0], [0, 3], [3, 3] -> 0.5, 1.5, 3 -> e = 5 / 3.
    torch.testing.assert_close(e[1], torch.tensor([5 / 3]))


def test_deviation_of_a_member_does_not_depend_on_its_cohort():
    ens, gen = _ensemble(3), torch.Generator().manual_seed(0)
    demos = [
        [(torch.randn(t, 2, generator=gen), torch.randn(t, 7, generator=gen)) for t in (4, 9)],
        [(torch.randn(5, 2, generator=gen), torch.randn(5, 7, generator=gen))],
        [],
    ]
    together = deviation(ens, demos, seed=3)
    assert [e.shape for e in together] == [(2,), (1,), (0,)]
    for m in range(2):
        alone = deviation(ens.member(m), [demos[m]], seed=3)[0]
        torch.testing.assert_close(together[m], alone, rtol=1e-5, atol=1e-6)
    again = deviation(ens, demos, seed=3)
    assert all(torch.equal(x, y) for x, y in zip(together, again, strict=True))
    assert not torch.equal(deviation(ens, demos, seed=4)[0], together[0])


def test_deviation_decodes_with_the_policys_noise_scale():
    """Scoring samples as evaluation does: from noise scaled by the policy's noise_scale, so a
    deterministic decoding (0) scores the same whatever the seed, and the full noise does not."""
    ens, gen = _ensemble(2), torch.Generator().manual_seed(1)
    demos = [[(torch.randn(6, 2, generator=gen), torch.randn(6, 7, generator=gen))]] * 2
    full = [deviation(ens, demos, seed=s)[0] for s in (0, 1)]
    assert not torch.equal(*full)
    zero = ens.decoded(noise_scale=0.0)
    assert torch.equal(deviation(zero, demos, seed=0)[0], deviation(zero, demos, seed=1)[0])
    obs = torch.randn(2, 3, 2)
    assert torch.equal(
        zero.predict_action_chunk(obs, seed=0), zero.predict_action_chunk(obs, seed=5)
    )
    assert not torch.equal(
        ens.predict_action_chunk(obs, seed=0), ens.predict_action_chunk(obs, seed=5)
    )


def test_deviation_rejects_bad_probes():
    ens = _ensemble(1)
    with pytest.raises(ValueError, match=r"probe_episodes\[0\]\[1\] obs"):
        deviation(
            ens, [[(torch.zeros(3, 2), torch.zeros(3, 7)), (torch.zeros(3, 4), torch.zeros(3, 7))]]
        )
    with pytest.raises(ValueError, match="NaN"):
        deviation(ens, [[(torch.full((3, 2), float("nan")), torch.zeros(3, 7))]])
    with pytest.raises(ValueError, match="probe_episodes"):
        deviation(ens, [[], []])


def test_expansion_sampler_stays_in_the_workspace_and_the_disc():
    low, high = np.array([0.0, -1.0]), np.array([1.0, 1.0])
    centres = np.array([[0.98, 0.99], [0.5, 0.0], [0.02, -0.5]])  # two near the edge
    r = 0.2
    pts = expansion_sampler(centres, 3000, r, low, high, seed=0)
    assert pts.shape == (3000, 2)
    assert (pts >= low).all() and (pts <= high).all()
    own = centres[np.arange(3000) % 3]  # round-robin
    dist = np.linalg.norm(pts - own, axis=1)
    assert dist.max() <= r + 1e-12
    # Uniform in a disc around the interior centre: E|x - c| = 2r/3, every direction used.
    inner = pts[1::3] - centres[1]
    assert abs(np.linalg.norm(inner, axis=1).mean() - 2 * r / 3) < 0.01
    assert (np.sign(inner) == [1, 1]).all(1).mean() == pytest.approx(0.25, abs=0.05)
    assert np.array_equal(pts, expansion_sampler(centres, 3000, r, low, high, seed=0))
    as_tensor = expansion_sampler(
        torch.tensor(centres, dtype=torch.float32), 5, r, low, high, seed=0
    )
    assert isinstance(as_tensor, torch.Tensor) and as_tensor.shape == (5, 2)


def test_expansion_sampler_rejects_bad_arguments():
    c = np.zeros((2, 2))
    with pytest.raises(ValueError, match="radius"):
        expansion_sampler(c, 4, -0.1, [0, 0], [1, 1], seed=0)
    with pytest.raises(ValueError, match="high"):
        expansion_sampler(c, 4, 0.1, [0, 0], [1, -1], seed=0)
    with pytest.raises(ValueError, match="low"):
        expansion_sampler(c, 4, 0.1, [0, 0, 0], [1, 1], seed=0)
    with pytest.raises(ValueError, match="centres"):
        expansion_sampler(np.zeros((0, 2)), 4, 0.1, [0, 0], [1, 1], seed=0)
