"""The search space, objective and fingerprint (FixedTrial and real samplers), and the search
CLI's input checks: fast, no Ray."""

from __future__ import annotations

import itertools
import subprocess
import sys

import optuna
import pytest
from optuna.trial import FixedTrial, TrialState

from orchestrator.cli import main
from orchestrator.engine.driver import driver_alive, driver_id
from orchestrator.engine.errors import BadInput
from orchestrator.search import (
    ATTR_DRIVER,
    ATTR_RETRY_OF,
    SearchOptions,
    build_plan,
    check_sampler,
    make_sampler,
    open_storage,
    open_study,
    recover,
)
from orchestrator.search.space import Objective, SearchPlan, SearchSpace, differences
from workers.spec import TrialSpec

FRACTIONS = (0.0, 0.13, 0.5, 0.87, 1.0)


def _aca_plan(N: int, **kw) -> SearchPlan:
    return build_plan(N, "surrogate", "surrogate", ["method=aca", *kw.pop("sets", [])], **kw)


def _check_split(split, N: int) -> None:
    assert split.N_A + split.N_probe + split.N_bd == N
    assert 1 <= split.K <= split.N_A
    assert 1 <= split.k <= split.N_probe
    assert split.N_bd >= 0


@pytest.mark.parametrize("N", [3, 4, 10, 57, 100, 400])
def test_fixed_trials_over_the_whole_stage2_space_are_feasible_specs(N):
    plan = _aca_plan(N)
    space = plan.space
    for K, a, p, m in itertools.product(
        sorted({1, 2, space.K_max // 2, space.K_max} - {0}), FRACTIONS, FRACTIONS, FRACTIONS
    ):
        params = {"K": K, "layout": "sobol", "anchor_frac": a, "probe_frac": p}
        params |= {"mined_frac": m, "radius": 0.05}
        split = space.suggest(FixedTrial(params))
        _check_split(split, N)
        specs = plan.specs(split)  # TrialSpec validates every constraint again
        assert [s.seed for s in specs] == [0, 1]
        assert {(s.N_A, s.N_probe, s.N_bd, s.k, s.K) for s in specs} == {
            (split.N_A, split.N_probe, split.N_bd, split.k, split.K)
        }


def test_stick_breaking_reaches_both_ends_of_every_range():
    space = _aca_plan(100).space
    lo = space.suggest(
        FixedTrial(
            {
                "K": 7,
                "layout": "spread",
                "anchor_frac": 0.0,
                "probe_frac": 0.0,
                "mined_frac": 0.0,
                "radius": 0.1,
            }
        )
    )
    assert (lo.N_A, lo.N_probe, lo.k) == (7, 1, 1)  # K = N_A, one probe, one mined
    hi = space.suggest(
        FixedTrial(
            {
                "K": 7,
                "layout": "spread",
                "anchor_frac": 1.0,
                "probe_frac": 1.0,
                "mined_frac": 1.0,
                "radius": 0.1,
            }
        )
    )
    assert (hi.N_A, hi.N_probe, hi.N_bd, hi.k) == (99, 1, 0, 1)
    mid = space.suggest(
        FixedTrial(
            {
                "K": 7,
                "layout": "spread",
                "anchor_frac": 0.5,
                "probe_frac": 1.0,
                "mined_frac": 1.0,
                "radius": 0.1,
            }
        )
    )
    assert mid.N_A == 7 + 46 and mid.N_probe == 100 - mid.N_A and mid.N_bd == 0
    assert mid.k == mid.N_probe
    assert space.K_max == 99


def test_stage1_space_spends_all_of_N_on_anchors():
    plan = build_plan(50, "surrogate", "surrogate", ["method=anchor"])
    assert not plan.space.stage2
    split = plan.space.suggest(FixedTrial({"K": 50, "layout": "top_left"}))
    assert (split.N_A, split.N_probe, split.N_bd, split.k) == (50, 0, 0, 0)
    (spec, _) = plan.specs(split)
    assert spec.method == "anchor" and spec.K == 50 and spec.layout == "top_left"


@pytest.mark.parametrize("sampler", ["random", "tpe"])
def test_sampled_points_are_feasible(sampler):
    plan = _aca_plan(23)
    make = {"random": optuna.samplers.RandomSampler, "tpe": optuna.samplers.TPESampler}[sampler]
    study = optuna.create_study(sampler=make(seed=1), direction="maximize")
    for _ in range(150):
        trial = study.ask()
        split = plan.space.suggest(trial)
        _check_split(split, 23)
        plan.specs(split)
        study.tell(trial, split.K / 23)


def test_fixing_a_searched_setting_takes_it_out_of_the_space():
    plan = _aca_plan(40, sets=["layout=spread", "radius=0.2"])
    assert plan.space.layouts == () and plan.space.radius is None
    split = plan.space.suggest(
        FixedTrial({"K": 3, "anchor_frac": 0.5, "probe_frac": 0.5, "mined_frac": 0.5})
    )
    (spec, _) = plan.specs(split)
    assert spec.layout == "spread" and spec.radius == 0.2
    sim = build_plan(40, "franka_stack", "stack", ranks="8,4,16")
    assert sim.space.ranks == (4, 8, 16)
    split = sim.space.suggest(
        FixedTrial(
            {
                "K": 3,
                "layout": "sobol",
                "anchor_frac": 0.5,
                "probe_frac": 0.5,
                "mined_frac": 0.5,
                "radius": 0.1,
                "lora_rank": 16,
            }
        )
    )
    assert sim.specs(split)[0].lora.rank == 16


def test_objectives():
    m = {"S_1": 0.9, "S_2": 0.6, "S_3": 0.3}
    assert Objective.make("mean").value(m) == pytest.approx(0.6)
    assert Objective.make("s3").value(m) == pytest.approx(0.3)
    area = (0.25 * 0.9 + 0.5 * 0.6 + 0.9 * 0.3) / 1.65
    assert Objective.make("weighted").value(m) == pytest.approx(area)
    assert Objective.make("weighted", [1, 0, 1]).value(m) == pytest.approx(0.6)
    with pytest.raises(ValueError, match="unknown objective"):
        Objective.make("max")
    with pytest.raises(ValueError, match="weights"):
        Objective.make("mean", [1, 1, 1])


def test_fingerprint_follows_what_gives_a_value_its_meaning():
    a = _aca_plan(60)
    assert a.fingerprint() == _aca_plan(60).fingerprint()
    for other in (
        _aca_plan(60, seeds=3),
        _aca_plan(60, objective="s3"),
        _aca_plan(60, sets=["sigma=0.2"]),
        _aca_plan(60, sets=["layout=sobol"]),
        _aca_plan(61),
    ):
        assert other.fingerprint() != a.fingerprint()
    assert _aca_plan(61).family() == a.family()  # studies of one family differ in N only
    assert _aca_plan(60, seeds=3).family() != a.family()
    assert "seeds" in differences(a.describe(), _aca_plan(60, seeds=3).describe())


def test_space_rejects_unknown_layouts_and_bad_ranges():
    with pytest.raises(ValueError, match="layouts"):
        SearchSpace(10, True, layouts=("hexagon",))
    with pytest.raises(ValueError, match="radius"):
        SearchSpace(10, True, radius=(0.3, 0.1))


@pytest.mark.parametrize(
    ("flags", "flag", "problem"),
    [
        (["--sampler", "bayes"], "--sampler", "unknown sampler 'bayes'"),
        (["--trials", "0"], "--trials", "TRIALS = 0"),
        (["--N", "2", "--set", "method=aca"], "--N", "too small"),
        (["--N", "1"], "--N", "too small"),
        (
            ["--storage", "postgresql+psycopg2://postgres@127.0.0.1:1/none"],
            "--storage",
            "cannot connect",
        ),
        (["--storage", "sqlite:///no/such/folder/optuna.db"], "--storage", "does not exist"),
        (["--storage", "redis://127.0.0.1"], "--storage", "unsupported database"),
        (["--set", "colour=red"], "--set", "not a TrialSpec field"),
        (["--set", "K=4"], "--set", "set by the search"),
        (["--set", "method=diverse"], "--set", "no anchors"),
        (["--task", "juggle"], "--task", "unknown task"),
        (["--base", "franka_stack"], "--base", "does not run task 'surrogate'"),
        (["--objective", "median"], "--objective", "unknown objective"),
        (["--ranks", "8,16"], "--ranks", "Stage-2 rank"),
        (["--tracking-uri", "ftp://x"], "--tracking-uri", "no known scheme"),
        (["--tracking-uri", ""], "--tracking-uri", "is empty"),
        (["--reports-dir", __file__], "--reports-dir", "is a file; point it at a folder"),
    ],
)
def test_bad_input_is_one_line_naming_the_flag_and_writes_nothing(
    flags, flag, problem, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    argv = ["search", "--N", "100", "--trials", "5", "--task", "surrogate"]
    argv += ["--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db", *flags]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {flag}")
    assert problem in err
    assert list(tmp_path.iterdir()) == []  # no storage, no tracking store, no report


def test_cmaes_is_refused_clearly_when_its_package_is_missing():
    import importlib.util

    if importlib.util.find_spec("cmaes") is None:
        with pytest.raises(BadInput, match="--sampler: cmaes needs the 'cmaes' package"):
            check_sampler("cmaes")
    else:
        check_sampler("cmaes")


def _opts(plan: SearchPlan, storage: str, name: str = "s") -> SearchOptions:
    return SearchOptions(plan, name, "surrogate", "surrogate", 5, storage, "sqlite:///unused.db")


def test_a_study_resumed_with_another_space_is_refused(tmp_path):
    url = f"sqlite:///{tmp_path}/optuna.db"
    storage = open_storage(url)
    study = open_study(_opts(_aca_plan(30), url), storage)
    study.enqueue_trial({"K": 2})
    assert open_study(_opts(_aca_plan(30), url), storage).study_name == "s"  # same space: resumes
    with pytest.raises(BadInput, match=r"different search space \(seeds: \[0, 1\] -> \[0, 1, 2\]"):
        open_study(_opts(_aca_plan(30, seeds=3), url), storage)
    optuna.create_study(storage=storage, study_name="foreign").enqueue_trial({"x": 1})
    with pytest.raises(BadInput, match="no anchorsweep search space"):
        open_study(_opts(_aca_plan(30), url, "foreign"), storage)


def test_driver_liveness():
    me = driver_id()
    assert driver_alive(me) is True
    host, pid, start = me.rsplit(":", 2)
    assert driver_alive(f"{host}:{pid}:{int(start) + 1}") is False  # a recycled pid
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert driver_alive(f"{host}:{child.pid}:1") is False
    assert driver_alive(f"some-other-host:{pid}:{start}") is None


@pytest.mark.filterwarnings("ignore:Heartbeat of storage")
def test_recover_fails_lost_trials_once_and_requeues_their_params(tmp_path):
    url = f"sqlite:///{tmp_path}/optuna.db"
    plan = _aca_plan(30)
    study = open_study(_opts(plan, url), open_storage(url))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = driver_id().rsplit(":", 2)[0]
    lost, mine = study.ask(), study.ask()
    lost.set_user_attr(ATTR_DRIVER, f"{host}:{dead.pid}:1")
    mine.set_user_attr(ATTR_DRIVER, driver_id())
    params = plan.space.suggest(lost)
    plan.space.suggest(mine)
    assert recover(study, driver_id()) == [lost.number]
    assert recover(study, driver_id()) == []  # exactly once
    states = {t.number: t.state for t in study.trials}
    assert states[lost.number] == TrialState.FAIL and states[mine.number] == TrialState.RUNNING
    retry = study.ask()
    assert retry.user_attrs[ATTR_RETRY_OF] == lost.number
    assert plan.space.suggest(retry) == params
    assert isinstance(plan.specs(params)[0], TrialSpec)


def test_samplers_tpe_is_multivariate_with_a_constant_liar_and_gp_selectable():
    tpe = make_sampler("tpe", seed=3)
    assert isinstance(tpe, optuna.samplers.TPESampler)
    assert tpe._multivariate and tpe._constant_liar  # the settings parallel asks rely on
    assert isinstance(make_sampler("gp", seed=3), optuna.samplers.GPSampler)
    with pytest.raises(BadInput, match="--sampler: unknown sampler 'grid'"):
        check_sampler("grid")
