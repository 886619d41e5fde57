"""The act policy kind: shapes, decoding, ensemble = one by one, a fit that learns, the CVAE on
and off, checkpoints, device-clean steps, and its spec settings through a sweep file."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from orchestrator.engine.sweepfile import expand
from policies import (
    ActSpec,
    ChunkDataset,
    ModuleEnsemble,
    PolicyConfig,
    TrainConfig,
    train,
    train_ensemble,
)
from policies.act import ActTransformer
from policies.kinds import policy_kind
from tests.test_policies_train import _dataset as toy_dataset
from tests.test_policies_train import assert_identical_member
from workers.cohort import run_cohort
from workers.recipe import policy_config
from workers.spec import TrialSpec, without_later_defaults

SMALL = {"dim": 16, "heads": 2, "encoder_layers": 1, "decoder_layers": 2, "ff": 32}
CFG = PolicyConfig(
    obs_dim=5, horizon=8, n_action_steps=2, held_actions=(3,),
    network=policy_kind("act").network(**SMALL),
)  # fmt: skip
CVAE = replace(CFG, network=policy_kind("act").network(**SMALL, cvae=True))
TC = TrainConfig(steps=40, lr=3e-3, warmup_steps=10, batch_size=16)


@pytest.fixture(autouse=True)
def _seeded():
    """Fake inputs come from torch's global RNG: seed it so every run sees the same ones."""
    torch.manual_seed(0)


def _dataset(n_episodes: int, seed: int, shift: float = 0.0) -> ChunkDataset:
    return toy_dataset(n_episodes, seed, shift, horizon=CFG.horizon)


@pytest.mark.parametrize("cfg", [CFG, CVAE], ids=["plain", "cvae"])
def test_shapes_and_decoding_are_one_deterministic_pass(cfg):
    ens = ModuleEnsemble.initialise(cfg, [0, 1, 2], [_dataset(2, s) for s in range(3)])
    assert isinstance(ens.net, ActTransformer)
    obs = torch.randn(3, 4, 5)
    chunks = ens.predict_action_chunk(obs, seed=3)
    assert chunks.shape == (3, 4, 8, 7)
    # z = 0 and no noise enters: every seed decodes the same chunk, the sampler too.
    assert torch.equal(ens.predict_action_chunk(obs, seed=4), chunks)
    sampler = ens.chunk_sampler()
    assert torch.equal(sampler(obs, generator=torch.Generator().manual_seed(3)), chunks)
    lo = ens.action_norm.centre - ens.action_norm.span
    hi = ens.action_norm.centre + ens.action_norm.span
    assert (chunks >= lo[:, None, None] - 1e-5).all() and (chunks <= hi[:, None, None] + 1e-5).all()
    torch.testing.assert_close(
        chunks[..., 3], ens.action_norm.centre[:, None, None, 3].expand(3, 4, 8)
    )
    # Each query reads out its own step of the chunk.
    assert not torch.equal(chunks[:, :, 0], chunks[:, :, 1])
    with pytest.raises(ValueError, match="obs: expected shape"):
        ens.predict_action_chunk(torch.randn(2, 4, 5))


@pytest.mark.parametrize("cfg", [CFG, CVAE], ids=["plain", "cvae"])
def test_ensemble_members_match_individual_training_bit_for_bit(cfg):
    datasets = [_dataset(2, 0), _dataset(5, 2, shift=1.0)]
    seeds = [0, 7]
    # Own lengths (the first stops mid draw block), schedules and averaging rates.
    tcs = [replace(TC, steps=25), replace(TC, lr=1e-3, warmup_steps=0, ema_decay=0.99)]
    ens = train_ensemble(cfg, tcs, datasets, seeds)
    assert [len(x) for x in ens.losses] == [25, TC.steps]
    obs = torch.randn(2, 4, 5)
    chunks = ens.ensemble.predict_action_chunk(obs, seed=0)
    for m in range(2):
        alone = train(cfg, tcs[m], datasets[m], seed=seeds[m])
        assert_identical_member(ens.ensemble, m, alone.policy.ensemble)
        assert ens.losses[m].tolist() == alone.losses
        assert torch.equal(alone.policy.predict_action_chunk(obs[m], seed=0), chunks[m])
    weights = ens.ensemble.net.head.weight
    assert (weights[0] - weights[1]).abs().max() > 0.05  # the members really differ


def test_a_tiny_fit_lowers_the_l1_loss_and_is_deterministic():
    ds = _dataset(3, 0)
    empty = torch.zeros(1, len(ds), 0)
    noise = torch.zeros(1, len(ds), 8, 7)

    def loss(ens: ModuleEnsemble) -> float:
        with torch.no_grad():
            return ens.compute_loss(ds.obs[None], ds.actions[None], empty, noise).mean().item()

    a = train(CFG, replace(TC, steps=150), ds, seed=3)
    # Measured 0.49 -> 0.27 (the toy actions' noise is unpredictable: a floor).
    assert loss(a.policy.ensemble) < 0.7 * loss(ModuleEnsemble.initialise(CFG, [3], [ds]))
    b = train(CFG, replace(TC, steps=150), ds, seed=3)
    assert a.losses == b.losses
    pairs = zip(a.policy.state_dict().values(), b.policy.state_dict().values(), strict=True)
    assert all(torch.equal(p, q) for p, q in pairs)


def test_the_cvae_draws_its_latent_from_the_loop_and_adds_its_weighted_kl():
    ds = _dataset(3, 0)
    ens = ModuleEnsemble.initialise(CVAE, [0], [ds])
    gen = torch.Generator().manual_seed(0)
    eps = ens.draw_time((1, len(ds)), gen, torch.device("cpu"))
    assert eps.shape == (1, len(ds), 32)
    assert ModuleEnsemble(CFG, 1).draw_time((1, 4), gen, torch.device("cpu")).shape == (1, 4, 0)
    obs, act, noise = ds.obs[None], ds.actions[None], torch.zeros(1, len(ds), 8, 7)
    with torch.no_grad():
        full = ens.compute_loss(obs, act, eps, noise)
        # The reparameterised z follows the loop's draw: another draw, another loss.
        assert not torch.equal(ens.compute_loss(obs, act, torch.randn_like(eps), noise), full)
        unweighted = replace(
            CVAE, network=policy_kind("act").network(**SMALL, cvae=True, kl_weight=0)
        )
        plain = ModuleEnsemble(unweighted, 1)
        plain.load_state_dict(ens.state_dict())
        l1 = plain.compute_loss(obs, act, eps, noise)
        cond = ens.condition(ens.obs_norm.normalize(obs))
        _, kl = ens.network(cond, ens.action_norm.normalize(act), eps)
    assert (kl > 0).all()
    torch.testing.assert_close(full, l1 + 10.0 * kl[..., None])
    # Without the CVAE the network has none of its layers.
    names = {n for n, _ in ModuleEnsemble(CFG, 1).named_parameters()}
    assert not any("posterior" in n or "latent" in n for n in names)


@pytest.mark.parametrize(
    ("update", "message"),
    [
        (
            {"policy": {"act_dim": 128}},
            "act_dim: policy kind 'flow' has no such setting; drop it or use kind act",
        ),
        (
            {"policy": {"kind": "diffusion", "act_cvae": True}},
            "act_cvae: policy kind 'diffusion' has no such setting",
        ),
        (
            {"policy": {"kind": "act", "down_dims": [16, 32]}},
            "down_dims: policy kind 'act' has no such setting; drop it or use kind diffusion",
        ),
        ({"policy": {"kind": "act", "act_dim": 60, "act_heads": 8}}, "act_dim: must be a multiple"),
        ({"policy": {"kind": "act", "act_kl_weight": 1.0}}, "act_kl_weight: .* set act_cvae"),
        ({"policy": {"kind": "act", "act_heads": 0}}, "greater than or equal to 1"),
        ({"policy": {"kind": "act"}, "method": "aca"}, "method: .* no LoRA Stage 2"),
        ({"policy": {"kind": "act"}, "pretrain": {"demos": 10}}, "no pretrained base"),
    ],
)
def test_bad_act_settings_are_refused_naming_the_field(update, message):
    fields = {"task": "stack", "method": "anchor", "N": 20, "K": 4, **update}
    with pytest.raises(ValueError, match=message):
        TrialSpec(**fields)


def test_the_spec_builds_the_transformer_and_unset_fields_keep_trial_ids():
    plain = TrialSpec(task="stack", method="anchor", N=20, K=4, policy={"kind": "act"})
    net = policy_config(plain).network
    assert net.module == "policies.act:ActTransformer" and net.spec == ActSpec()
    assert (
        plain.trial_id
        == plain.model_copy(
            update={"policy": plain.policy.model_copy(update={"act_dim": ActSpec.dim})}
        ).trial_id
    )  # the default, set or not
    sized = TrialSpec(
        task="stack", method="aca_fullft", N=20, K=4,
        policy={"kind": "act", "act_dim": 32, "act_cvae": True, "act_kl_weight": 5.0},
    )  # fmt: skip
    assert policy_config(sized).network.spec == ActSpec(dim=32, cvae=True, kl_weight=5.0)
    assert (
        sized.trial_id
        != sized.model_copy(
            update={"policy": sized.policy.model_copy(update={"act_dim": 64})}
        ).trial_id
    )
    assert sized.flat_params()["policy.act_cvae"] is True


@pytest.mark.slow
def test_a_debug_sized_act_sweep_expands_and_runs_every_stage(tmp_path):
    """A sweep file naming the kind, through `expand` and a franka_debug-sized cohort of a
    full-fine-tune ACA trial and a diverse one, evaluated under temporal ensembling: every stage
    runs, the gate is reported, and a trial's result does not depend on the trial sharing its
    cohort."""
    path = tmp_path / "act_debug.yaml"
    path.write_text(
        "name: act_debug\nbase: franka_debug\n"
        "set: {N: 10, policy.kind: act, policy.act_dim: 16, policy.act_heads: 2, "
        "policy.act_ff: 32, policy.act_cvae: true, eval.episodes_per_region: 2, "
        "eval.temporal_ensemble: 0.01}\n"
        "zip: [{method: [aca_fullft, diverse], K: [2, 0]}]\n"
    )
    specs = expand(path)
    assert [(s.method, s.policy.kind, s.policy.act_cvae) for s in specs] == [
        ("aca_fullft", "act", True), ("diverse", "act", True)
    ]  # fmt: skip
    both = run_cohort(specs)
    for r in both:
        m = r.metrics
        assert 0 <= m["S_train"] <= 1 and 0 < m["expert_train"] <= 1
        assert m["under_trained"] == float(m["S_train"] < m["expert_train"] - 0.1)
        assert len(r.curves["stage1_loss"]) > 1
    assert len(both[0].curves["stage2_loss"]) > 1 and both[0].timings["stage2_s"] > 0
    alone = run_cohort(specs[:1])[0]
    assert alone.metrics == both[0].metrics and alone.curves == both[0].curves


def _algorithm_2(chunks: np.ndarray, k: float) -> np.ndarray:
    """ACT's temporal ensembling as its paper writes it (Zhao et al. 2023, Algorithm 2): a
    table of every step's prediction for every later step, the column for now averaged with
    weights exp(-k i), i = 0 the oldest. chunks (T, W, H, 7) -> actions (T, W, 7)."""
    T, W, H, A = chunks.shape
    table = np.full((T, T + H, W, A), np.nan)
    out = np.zeros((T, W, A))
    for t in range(T):
        table[t, t : t + H] = chunks[t].transpose(1, 0, 2)
        column = table[: t + 1, t]
        have = column[~np.isnan(column[:, 0, 0])]  # oldest first
        w = np.exp(-k * np.arange(len(have)))
        out[t] = (w[:, None, None] * have).sum(0) / w.sum()
    return out


@pytest.mark.parametrize("k", [0.0, 0.01, 0.5])
def test_temporal_ensembling_is_act_algorithm_2(k):
    """The rollout's ensembler, fed a chunk each step, runs the actions ACT's Algorithm 2 does;
    the first step runs the first chunk's first action, and a large k the oldest prediction."""
    from sim.evaluate import TemporalEnsembler

    chunks = np.random.default_rng(0).normal(size=(12, 3, 4, 7))
    ens = TemporalEnsembler(k)
    ran = np.stack([ens(torch.tensor(c)).numpy() for c in chunks])
    np.testing.assert_allclose(ran, _algorithm_2(chunks, k), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ran[0], chunks[0][:, 0])
    oldest = TemporalEnsembler(50.0)
    last = [oldest(torch.tensor(c)) for c in chunks][-1]
    np.testing.assert_allclose(last.numpy(), chunks[-4][:, 3], atol=1e-12)


def test_temporal_ensembling_decodes_every_step_and_is_a_later_field():
    """With eval.temporal_ensemble set, the rollout calls the policy at every control step (not
    once a chunk); unset, trial ids stay as they were and set, the trial is another, priced as
    its own cost class."""
    from sim.env import TabletopEnv
    from sim.evaluate import rollout_policy
    from workers.cost import cost_class

    env = TabletopEnv("stack", 2)
    calls = {"te": 0, "open": 0}

    def policy(name):
        def fn(obs):
            calls[name] += 1
            return torch.zeros(len(obs), 8, 7)

        return fn

    conditions = np.array([[0.5, 0.0], [0.55, 0.05]])
    rollout_policy(env, policy("open"), conditions, 8, temporal_ensemble=None)
    rollout_policy(env, policy("te"), conditions, 8, temporal_ensemble=0.01)
    # Both hold the arm still, so both run the same steps: one decode each, or one a chunk.
    assert calls["te"] > 8 and calls["open"] == -(-calls["te"] // 8)
    with pytest.raises(ValueError, match="temporal_ensemble"):
        rollout_policy(env, policy("te"), conditions, 8, temporal_ensemble=-1.0)
    plain = TrialSpec(task="stack", method="anchor", N=20, K=4, policy={"kind": "act"})
    te = plain.model_copy(
        update={"eval": plain.eval.model_copy(update={"temporal_ensemble": 0.01})}
    )
    hashed = without_later_defaults(plain, plain.model_dump(mode="json"))
    assert "temporal_ensemble" not in hashed["eval"]  # unset: the id as before the field
    assert "temporal_ensemble" in without_later_defaults(te, te.model_dump(mode="json"))["eval"]
    assert te.trial_id != plain.trial_id
    assert cost_class(te) == "act+temporal/state" and cost_class(plain) == "act/state"
