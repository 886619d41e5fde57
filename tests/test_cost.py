"""The cohort cost model: a trial's work, rates calibrated from the trials' own timings, and
cohorts cut under a target in seconds with whole rounds of the device slots kept."""

from __future__ import annotations

import pytest

from orchestrator.cli import _parser
from orchestrator.engine.cohorts import plan_cohorts
from orchestrator.engine.cost import (
    MIN_SAMPLES,
    TEMPORAL_EVAL_FACTOR,
    CostModel,
    calibrate,
    default_rate,
)
from workers.cost import trial_work
from workers.spec import TrialSpec


def _sim(**kw) -> TrialSpec:
    base = {"kind": "sim", "task": "stack", "method": "anchor", "N": 50, "K": 6}
    return TrialSpec(**(base | kw))


def test_work_grows_with_the_budget_the_episodes_and_the_stages():
    small, big = trial_work(_sim(N=50), "cuda"), trial_work(_sim(N=150), "cuda")
    assert big["collect"] == pytest.approx(3 * small["collect"])
    assert big["train"] > small["train"] > 0
    assert trial_work(_sim(), "cpu")["eval"] * 200 / 16 == pytest.approx(small["eval"])
    aca = _sim(method="aca", N=100, K=6)  # Stage 2 trains on top of Stage 1
    stage1_only = _sim(N=aca.N_A)
    assert trial_work(aca, "cuda")["train"] > trial_work(stage1_only, "cuda")["train"]
    knn = trial_work(_sim(policy={"kind": "knn", "bandwidth": 0.06}), "cuda")
    assert knn["train"] == 0 and knn["eval"] == small["eval"]
    surrogate = TrialSpec(kind="surrogate", task="surrogate", method="anchor", N=40, K=4)
    assert set(trial_work(surrogate, "cpu").values()) == {0.0}


def test_a_pixel_policy_costs_more_than_its_state_twin_where_unmeasured():
    for phase in ("collect", "train", "eval"):
        assert default_rate("cuda", "flow/rgb", phase) > default_rate("cuda", "flow/state", phase)
    assert default_rate("cpu", "flow+fourier/state", "train") == default_rate(
        "cpu", "flow/state", "train"
    )


def _timed(spec: TrialSpec, model: CostModel, scale: float, m: int = 4) -> dict[str, float]:
    """The metrics a trial in a cohort of m such trials logs where every phase ran at `scale`
    times the model's rate."""
    w = model.work(spec)
    cls_rate = {p: model.rate("flow/state", p) * scale for p in w}
    return {
        "time.cohort_size": float(m),
        "time.collect_s": m * w["collect"] * cls_rate["collect"],
        "time.stage1_s": m * w["train"] * cls_rate["train"],
        "time.eval_s": m * w["eval"] * cls_rate["eval"],
    }


def test_calibration_recovers_the_measured_rates_once_there_are_enough_trials():
    prior = CostModel("cuda")
    specs = [_sim(seed=s) for s in range(MIN_SAMPLES)]
    rates = calibrate([(s, _timed(s, prior, 3.0)) for s in specs], "cuda")
    for phase in ("collect", "train", "eval"):
        assert rates[("flow/state", phase)] == pytest.approx(3 * prior.rate("flow/state", phase))
    assert calibrate([(s, _timed(s, prior, 3.0)) for s in specs[:-1]], "cuda") == {}
    slow = CostModel("cuda", rates)
    assert slow.seconds(specs) > prior.seconds(specs)


def test_cohorts_stay_under_the_target_and_fill_whole_rounds():
    specs = [_sim(N=n, seed=s) for n in (50, 100, 150) for s in range(13)]
    model = CostModel("cuda")
    whole = plan_cohorts(specs, "cuda", slots=2, model=model, target_s=10_000)
    target = 0.6 * max(map(model.seconds, whole))
    cohorts = plan_cohorts(specs, "cuda", slots=2, model=model, target_s=target)
    assert len(cohorts) > len(whole)
    assert all(model.seconds(c) <= target for c in cohorts)
    assert len(cohorts) % 2 == 0  # whole rounds of the two slots
    assert sorted(s.trial_id for c in cohorts for s in c) == sorted(s.trial_id for s in specs)
    # Longest first, and one trial that alone exceeds the target still runs, alone.
    assert [model.seconds(c) for c in cohorts] == sorted(map(model.seconds, cohorts))[::-1]
    (lone,) = plan_cohorts(specs[:1], "cuda", slots=1, model=model, target_s=1e-3)
    assert lone == specs[:1]


def test_a_slower_measured_device_cuts_smaller_cohorts():
    specs = [_sim(seed=s) for s in range(32)]
    prior = CostModel("cuda")
    slow = CostModel("cuda", calibrate([(s, _timed(s, prior, 4.0)) for s in specs], "cuda"))
    target = prior.seconds(specs)
    assert len(plan_cohorts(specs, "cuda", 1, model=prior, target_s=target)) == 1
    assert len(plan_cohorts(specs, "cuda", 1, model=slow, target_s=target)) >= 4


def test_the_cohort_seconds_flag_reaches_the_options():
    args = _parser().parse_args(["sweep", "sweeps/smoke.yaml", "--cohort-seconds", "60"])
    assert args.cohort_seconds == 60
    with pytest.raises(SystemExit):
        _parser().parse_args(["sweep", "sweeps/smoke.yaml", "--cohort-seconds", "0"])


def test_temporal_ensembling_prices_evaluation_as_decoding_every_step_where_unmeasured():
    for device in ("cuda", "cpu"):
        assert default_rate(device, "act+temporal/state", "eval") == pytest.approx(
            TEMPORAL_EVAL_FACTOR * default_rate(device, "act/state", "eval")
        )
        assert default_rate(device, "act+temporal/state", "train") == default_rate(
            device, "act/state", "train"
        )
