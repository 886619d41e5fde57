"""The pretrained base (workers.pretrain): its key, the cache that trains it once, Stage 1
fine-tuning from it, the source robot it learns on, and its run in a real sweep."""

from __future__ import annotations

import secrets
from pathlib import Path

import numpy as np
import pytest
import torch

from core.workspace import to_world
from policies import ChunkDataset, Ensemble, TrainConfig, train_ensemble
from sim.dataset import collect
from sim.env import OBS_DIM, OBS_LAYOUT
from workers import pretrain
from workers.keys import needs_base
from workers.pretrain import CACHE_ENV, base_key, load_or_train_base
from workers.recipe import policy_config
from workers.settings import (
    DecodeSettings,
    DifficultySettings,
    EvalSettings,
    PretrainSettings,
    TrainSettings,
)
from workers.sim_cohort import collect_stage1, start_trials, train_stage1
from workers.spec import TrialSpec

TINY = {
    "train": TrainSettings(
        hidden=32, depth=1, stage1_epochs=0.5, min_steps=10, warmup_steps=0, batch_size=64
    ),
    "eval": EvalSettings(episodes_per_region=2),
    "pretrain": PretrainSettings(demos=4, epochs=0.5),
}


def _spec(N: int = 4, K: int = 2, **fields) -> TrialSpec:
    return TrialSpec(**{"N": N, "K": K, "method": "anchor", **TINY, **fields})


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    return tmp_path


def _same_weights(a, b) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_the_base_key_names_exactly_what_shapes_the_base():
    spec = _spec()
    assert base_key(spec) == base_key(_spec()) and len(base_key(spec)) == 12
    assert base_key(TrialSpec(N=10, K=2)) == "cc1a4cab8a96"  # stable across processes
    other = {
        "pretrain.demos": {"pretrain": PretrainSettings(demos=5, epochs=0.5)},
        "pretrain.epochs": {"pretrain": PretrainSettings(demos=4, epochs=1)},
        "pretrain.tcp_offset": {"pretrain": PretrainSettings(demos=4, epochs=0.5, tcp_offset=0)},
        "pretrain.action_gain": {
            "pretrain": PretrainSettings(demos=4, epochs=0.5, action_gain=1.5)
        },
        "sigma": {"sigma": 0.3},
        "task": {"task": "push"},
        "d": {"d": 3},
        "difficulty": {"difficulty": DifficultySettings(obs_noise=0.01)},
        "train.hidden": {"train": TINY["train"].model_copy(update={"hidden": 64})},
        "train.stage1_lr": {"train": TINY["train"].model_copy(update={"stage1_lr": 3e-4})},
    }
    for name, change in other.items():
        assert base_key(_spec(**change)) != base_key(spec), name
    same = {
        "N, K": {"N": 8, "K": 4},
        "seed": {"seed": 3},
        "method": {"method": "aca", "N": 10},
        "layout": {"layout": "spread"},
        "decode": {"decode": DecodeSettings(noise_scale=0.5)},
        "eval": {"eval": EvalSettings(episodes_per_region=5)},
        "train.stage1_epochs": {"train": TINY["train"].model_copy(update={"stage1_epochs": 9})},
    }
    for name, change in same.items():
        assert base_key(_spec(**change)) == base_key(spec), name


def test_a_spec_without_a_base_keeps_its_trial_id():
    plain = TrialSpec(N=10, K=2)
    explicit = TrialSpec(N=10, K=2, pretrain=PretrainSettings(demos=0))
    assert explicit.trial_id == plain.trial_id and not needs_base(explicit)
    based = TrialSpec(N=10, K=2, pretrain=PretrainSettings(demos=8))
    assert based.trial_id != plain.trial_id and needs_base(based)


def test_a_base_is_trained_once_and_shared_bit_for_bit(cache, monkeypatch):
    calls = []
    real = pretrain.train_base

    def counted(spec, device):
        calls.append(spec.trial_id)
        return real(spec, device)

    monkeypatch.setattr(pretrain, "train_base", counted)
    first, second = _spec(), _spec(N=8, K=4, decode=DecodeSettings(noise_scale=0.3))
    assert base_key(first) == base_key(second)
    a, info = load_or_train_base(first, "cpu")
    b, again = load_or_train_base(second, "cpu")
    assert len(calls) == 1 and info == again
    assert _same_weights(a, b) and b.cfg == policy_config(second)  # decodes as its own spec
    assert 0 < info["demo_success"] <= 1 and info["steps"] >= 10 and np.isfinite(info["final_loss"])
    fresh, _ = real(first, "cpu")
    assert _same_weights(fresh, a)  # the same spec gives the same base, cached or not
    key = base_key(first)
    assert sorted(p.name for p in cache.iterdir()) == [
        f"{key}.json", f"{key}.lock", f"{key}.safetensors",
    ]  # fmt: skip


def test_zero_steps_of_fine_tuning_return_the_base(cache):
    spec = _spec()
    base, _ = load_or_train_base(spec, "cpu")
    gen = torch.Generator().manual_seed(0)
    obs, acts = torch.randn(40, OBS_DIM, generator=gen), torch.randn(40, 7, generator=gen)
    data = ChunkDataset.from_episodes([obs], [acts], base.cfg.horizon)  # never stepped on
    init = Ensemble.stack([base])
    zero = TrainConfig(steps=0, warmup_steps=0, batch_size=8)
    res = train_ensemble(base.cfg, zero, [data], [2], init=init, trainable="all")
    assert _same_weights(res.ensemble, base.ensemble) and len(res.losses[0]) == 0
    assert res.ensemble is not init  # a copy: fine-tuning never writes into the base


def test_stage1_fine_tunes_every_weight_of_the_base_and_keeps_its_normalisers(cache):
    spec = _spec()
    trials = start_trials([spec])
    collect_stage1(trials, "cpu", None)
    train_stage1(trials, policy_config(spec), "cpu")
    base, _ = load_or_train_base(spec, "cpu")
    tuned, source = trials[0].policy.ensemble, base.ensemble
    for norm in ("obs_norm", "action_norm"):
        assert _same_weights(getattr(tuned, norm), getattr(source, norm))
    assert not torch.equal(tuned.layers["in"].weight, source.layers["in"].weight)
    assert len(trials[0].curves["stage1_loss"]) >= 10


def test_the_source_robot_reports_its_tcp_offset():
    conditions = to_world(np.array([[0.5, 0.5], [0.2, 0.8]]))
    target = collect("stack", conditions, 0.5, seed=3)
    source = collect("stack", conditions, 0.5, seed=3, embodiment={"tcp_offset": 0.02})
    names = [name for name, _ in OBS_LAYOUT]
    for field in ("tcp_pos", "tcp_pos_cmd"):
        at = sum(size for _, size in OBS_LAYOUT[: names.index(field)])
        shift = source.obs[:, 0, at : at + 3] - target.obs[:, 0, at : at + 3]
        np.testing.assert_allclose(shift, [[0.02, 0, 0]] * 2, atol=1e-6)
    assert source.meta["embodiment"] == {"tcp_offset": 0.02}


def test_a_base_task_that_raises_comes_back_with_its_error(ray_cluster):
    from orchestrator.engine.dispatch import run_bases

    spec = TrialSpec(
        kind="surrogate", task="surrogate", method="anchor", N=8, K=2, pretrain=TINY["pretrain"]
    )  # no robot to collect on
    (outcome,) = run_bases([spec], ray_cluster)
    assert outcome.spec == spec and outcome.info == {} and outcome.checkpoint == b""
    assert "surrogate" in outcome.error and "\n" not in outcome.error and outcome.detail


def test_a_sweep_logs_its_one_base_and_a_rerun_reuses_it(tmp_path, sqlite_uri, ray_cluster):
    """Two trials with one base: one base run, FINISHED, outside every trial count; a later
    invocation with a new trial of the same base neither logs nor trains it again."""
    from mlflow import MlflowClient

    from orchestrator.engine.sweep import SweepOptions, run_sweep
    from orchestrator.engine.sweepfile import load_sweep

    name = f"pre_{secrets.token_hex(4)}"
    text = (
        f"name: {name}\nbase: franka_debug\nset:\n  method: anchor\n  N: 4\n"
        "  eval.episodes_per_region: 2\n  pretrain: {demos: 4, epochs: 0.5}\n"
    )
    path = tmp_path / f"{name}.yaml"
    opts = SweepOptions(sqlite_uri, cohort_size=2, reports_dir=tmp_path / "reports")
    path.write_text(text + "axes:\n  K: [1, 2]\n")
    summary = run_sweep(load_sweep(path), opts)
    assert (summary.ran, summary.failures) == (2, ())
    assert "2 finished trials (0 missing" in summary.report.markdown

    client = MlflowClient(sqlite_uri)
    exp = client.get_experiment_by_name(name).experiment_id
    key = base_key(load_sweep(path).specs[0])
    runs = client.search_runs([exp], "tags.kind = 'base'")
    assert [(r.info.run_name, r.info.status) for r in runs] == [(f"base-{key}", "FINISHED")]
    base = runs[0]
    assert base.data.params["pretrain.demos"] == "4" and base.data.tags["base_key"] == key
    assert {"demo_success", "final_loss"} <= base.data.metrics.keys()
    assert [a.path for a in client.list_artifacts(base.info.run_id)] == ["base.safetensors"]
    trials = client.search_runs([exp], "tags.`anchorsweep.role` = 'trial'")
    assert [r.data.tags["matmul"] for r in trials] == ["fp32", "fp32"]  # as each ran
    checkpoint = Path(pretrain.cache_dir()) / f"{key}.safetensors"  # the workers' cache
    written = checkpoint.stat().st_mtime_ns

    path.write_text(text + "axes:\n  K: [1, 2, 3]\n")
    again = run_sweep(load_sweep(path), opts)
    assert (again.ran, again.failures) == (1, ())
    assert len(client.search_runs([exp], "tags.kind = 'base'")) == 1
    assert checkpoint.stat().st_mtime_ns == written
