"""The sim trial through workers/: every method runs end to end, and a trial's result does not
depend on which trials share its cohort."""

import numpy as np
import pytest

from policies.model import resolve
from sim.env import ROTATION_ACTIONS
from workers.cohort import run_cohort
from workers.recipe import policy_config
from workers.settings import DecodeSettings, EvalSettings, TrainSettings
from workers.spec import TrialSpec

TINY = {
    "train": TrainSettings(
        hidden=32, depth=1, stage1_epochs=0.5, stage2_epochs=0.5, min_steps=12, warmup_steps=0,
        batch_size=64,
    ),
    "eval": EvalSettings(episodes_per_region=2),
}  # fmt: skip


def _spec(method: str, K: int = 2, seed: int = 0, N: int = 10) -> TrialSpec:
    return TrialSpec(N=N, K=K, method=method, seed=seed, radius=0.1, **TINY)


def test_auto_precision_is_resolved_and_recorded():
    spec = _spec("anchor")
    auto = spec.model_copy(update={"train": spec.train.model_copy(update={"matmul": "auto"})})
    r = run_cohort([auto])[0]
    assert r.matmul == resolve("auto", "cpu") and auto.trial_id != spec.trial_id
    # The precision is how a trial computes, not what it learns from: the same random streams.
    assert auto.data_id == spec.trial_id == spec.data_id


def test_a_trial_gives_the_same_result_alone_and_in_a_cohort():
    alone = run_cohort([_spec("aca")])[0]
    # A larger budget trains its ensemble member for more steps than the trial's own.
    other, shared = run_cohort([_spec("anchor", K=3, seed=1, N=30), _spec("aca")])
    assert len(other.curves["stage1_loss"]) > len(alone.curves["stage1_loss"])
    assert alone.metrics == shared.metrics
    assert alone.curves == shared.curves
    # Its demonstrations, as the store records them, are its own wherever its cohort put it.
    assert alone.demos == shared.demos and alone.demos != other.demos
    assert alone.demos["profile"] == {
        "demonstrations": 10, "anchor": 7, "probe": 2, "boundary": 1,
        "steps": alone.demos["profile"]["steps"], "attempts": alone.metrics["demo_attempts"],
        "cameras": [],
    }  # fmt: skip
    for key, value in alone.artifacts.items():
        np.testing.assert_array_equal(value, shared.artifacts[key])


@pytest.mark.parametrize("method", ["diverse", "anchor", "aca", "aca_random", "aca_fullft"])
def test_every_method_runs_and_reports_regions(method):
    spec = _spec(method, K=0 if method == "diverse" else 2)
    r = run_cohort([spec])[0]
    for key in ("S_1", "S_2", "S_3", "S_mean"):
        assert 0.0 <= r.metrics[f"{key}_lo"] <= r.metrics[key] <= r.metrics[f"{key}_hi"] <= 1.0
    assert r.episodes_per_region == 2 and r.metrics["demo_attempts"] >= spec.N
    assert r.matmul == "fp32"  # train.matmul as it ran on this device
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


def _pixels(method: str, mode: str = "rgb", K: int = 2, **observation) -> TrialSpec:
    seen = {"mode": mode, "image_size": 16, **observation}
    return TrialSpec(N=10, K=K, method=method, radius=0.1, observation=seen, **TINY)


def test_a_pixel_trial_runs_end_to_end_sees_frames_and_is_deterministic():
    """'rgb': the policy takes both cameras' frames and the robot's own state only, through
    Stage 1, the teacher-forced deviation, the Stage-2 residual and the closed-loop evaluation;
    the same spec gives the same result, in a cohort with another pixel trial or alone."""
    spec = _pixels("aca")
    cfg = policy_config(spec)
    assert cfg.vision.cameras == 2 and cfg.vision.size == 16
    assert cfg.obs_dim == 7 + 1 + 3 + 6 + 3 + 1  # no object or target pose
    assert (
        policy_config(_pixels("aca", mode="rgb+state")).obs_dim
        == policy_config(_spec("aca")).obs_dim
    )
    alone = run_cohort([spec])[0]
    assert set(alone.curves) == {"stage1_loss", "stage2_loss"}
    assert alone.artifacts["deviation"].shape == (spec.N_probe,)
    assert 0.0 <= alone.metrics["S_mean"] <= 1.0
    _, shared = run_cohort([_pixels("diverse", K=0), spec])
    assert shared.metrics == alone.metrics and shared.curves == alone.curves


def test_stage2_of_a_pixel_policy_adapts_the_encoder_only_when_asked(monkeypatch):
    from workers import sim_cohort

    seen = []
    real = sim_cohort.train_ensemble

    def spy(*args, trainable="all", **kwargs):
        seen.append(trainable)
        return real(*args, trainable=trainable, **kwargs)

    monkeypatch.setattr(sim_cohort, "train_ensemble", spy)
    run_cohort([_pixels("aca", stage2_encoder="adapted")])
    run_cohort([_pixels("aca")])
    assert seen == ["all", "lora+encoder", "all", "lora"]


def test_a_pixel_trial_learns_from_its_state_twins_demonstrations(monkeypatch):
    """The same allocation, demonstrations and evaluation conditions whatever the policy sees:
    the state-vs-pixels comparison is on the same data."""
    from workers import recipe, sim_cohort

    collected = []
    real = recipe.collect

    def spy(task, conditions, sigma, seed, **kwargs):
        collected.append((np.asarray(conditions).copy(), np.asarray(seed).copy()))
        return real(task, conditions, sigma, seed, **kwargs)

    monkeypatch.setattr(recipe, "collect", spy)
    state, pixels = _spec("anchor"), _pixels("anchor")
    assert state.trial_id != pixels.trial_id and pixels.data_id == state.trial_id
    a, b = (sim_cohort.start_trials([s])[0] for s in (state, pixels))
    np.testing.assert_array_equal(a.alloc.anchor_conditions, b.alloc.anchor_conditions)
    sim_cohort.collect_stage1([a], "cpu", None)
    sim_cohort.collect_stage1([b], "cpu", None)
    for x, y in zip(*collected, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.anchor_demos.actions, b.anchor_demos.actions)
    assert a.anchor_demos.images is None and b.anchor_demos.images.shape[3:] == (16, 16, 3)
