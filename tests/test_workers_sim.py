"""The sim trial through workers/: every method runs end to end, and a trial's result does not
depend on which trials share its cohort."""

import numpy as np
import pytest

from sim.env import ROTATION_ACTIONS
from workers.cohort import run_cohort
from workers.sim_cohort import policy_config
from workers.spec import DecodeSettings, EvalSettings, TrainSettings, TrialSpec

TINY = {
    "train": TrainSettings(
        hidden=32, depth=1, stage1_epochs=0.5, stage2_epochs=0.5, min_steps=12, warmup_steps=0,
        batch_size=64,
    ),
    "eval": EvalSettings(episodes_per_region=2),
}  # fmt: skip


def _spec(method: str, K: int = 2, seed: int = 0, N: int = 10) -> TrialSpec:
    return TrialSpec(N=N, K=K, method=method, seed=seed, radius=0.1, **TINY)


def test_a_trial_gives_the_same_result_alone_and_in_a_cohort():
    alone = run_cohort([_spec("aca")])[0]
    # A larger budget trains its ensemble member for more steps than the trial's own.
    other, shared = run_cohort([_spec("anchor", K=3, seed=1, N=30), _spec("aca")])
    assert len(other.curves["stage1_loss"]) > len(alone.curves["stage1_loss"])
    assert alone.metrics == shared.metrics
    assert alone.curves == shared.curves
    for key, value in alone.artifacts.items():
        np.testing.assert_array_equal(value, shared.artifacts[key])


@pytest.mark.parametrize("method", ["diverse", "anchor", "aca", "aca_random", "aca_fullft"])
def test_every_method_runs_and_reports_regions(method):
    spec = _spec(method, K=0 if method == "diverse" else 2)
    r = run_cohort([spec])[0]
    for key in ("S_1", "S_2", "S_3", "S_mean"):
        assert 0.0 <= r.metrics[f"{key}_lo"] <= r.metrics[key] <= r.metrics[f"{key}_hi"] <= 1.0
    assert r.episodes_per_region == 2 and r.metrics["demo_attempts"] >= spec.N
    # The credibility gate: training-condition success beside the expert's on the same conditions.
    m = r.metrics
    assert m["S_train_lo"] <= m["S_train"] <= m["S_train_hi"] and 0 < m["expert_train"] <= 1
    assert m["under_trained"] == float(m["S_train"] < m["expert_train"] - spec.eval.gate_tolerance)
    assert len(r.curves["stage1_loss"]) > 1
    phases = {"collect_s", "stage1_s", "eval_s"} | (
        {"deviation_s", "stage2_s"} if spec.has_stage2 else set()
    )
    assert {k for k in r.timings if k.endswith("_s")} == phases
    assert all(r.timings[k] > 0 for k in phases)
    if spec.has_stage2:
        art = r.artifacts
        assert art["deviation"].shape == (spec.N_probe,)
        assert art["boundary"].shape == (spec.k, 2)
        assert art["expansion_points"].shape == (spec.N_bd, 2)
        gap = np.linalg.norm(art["expansion_points"][:, None] - art["boundary"][None], axis=-1)
        assert (gap.min(axis=1) <= spec.radius + 1e-9).all()
        if method != "aca_random":
            top = np.sort(art["deviation"])[-spec.k :]
            picked = [np.flatnonzero((art["probe_points"] == b).all(1))[0] for b in art["boundary"]]
            np.testing.assert_allclose(np.sort(art["deviation"][picked]), top)
        assert "stage2_loss" in r.curves
    else:
        assert "stage2_loss" not in r.curves


def test_the_decode_setting_and_units_reach_the_policy():
    spec = TrialSpec(
        N=10, K=2, method="anchor", decode=DecodeSettings(noise_scale=0.3, flow_steps=4)
    )
    cfg = policy_config(spec)
    assert (cfg.noise_scale, cfg.flow_steps) == (0.3, 4)
    assert cfg.held_actions == ROTATION_ACTIONS  # d = 2: the hand never turns
    assert policy_config(spec.model_copy(update={"d": 3})).held_actions == ()
    assert set(cfg.obs_units) <= {"m", "rad", "1", "cmd"} and cfg.action_units[0] == "m/step"
