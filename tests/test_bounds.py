"""Every input that passes validation runs: each float of the spec bounded on both sides, -0.0
the same trial as 0.0, a sweep's name and description bounded, the run flags bounded and named
in their errors, YAML merge keys read, and random specs drawn inside the bounds running to
finite metrics."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest
import yaml
from pydantic import BaseModel

from orchestrator.cli import MAX_COHORT, main
from orchestrator.engine.sweepfile import MAX_DESCRIPTION, load_sweep
from policies.kinds import POLICY_KINDS
from workers.spec import TrialSpec
from workers.surrogate import run_surrogate_trial


def _float_fields(model: type[BaseModel] = TrialSpec, prefix: str = ""):
    """(dotted key, FieldInfo) of every float field of the spec, nested settings included."""
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _float_fields(ann, f"{prefix}{name}.")
        elif ann is float or float in getattr(ann, "__args__", ()):
            yield f"{prefix}{name}", info


def _bounds(info) -> tuple[float | None, float | None, bool]:
    """(lowest, highest, whether the lowest is excluded) of a field's pydantic bounds."""
    lo = hi = None
    open_lo = False
    for m in info.metadata:
        if getattr(m, "ge", None) is not None:
            lo = m.ge
        if getattr(m, "gt", None) is not None:
            lo, open_lo = m.gt, True
        if getattr(m, "le", None) is not None:
            hi = m.le
        if getattr(m, "lt", None) is not None:
            hi = m.lt
    return lo, hi, open_lo


FLOATS = dict(_float_fields())
UNBOUNDED_BY_FIELD = {"policy.bandwidth"}
"""Checked by its model instead: 0, a width in a range, 'inf' or 'auto' (tested below)."""
KIND_OWN = {f"policy.{s}" for k in POLICY_KINDS.values() for s, _ in k.settings}
"""A policy kind's own settings: refused for the surrogate base's kind (flow), so not drawn for
it (their bounds are checked like every float's)."""


@pytest.mark.parametrize("key", sorted(set(FLOATS) - UNBOUNDED_BY_FIELD))
def test_every_float_of_the_spec_is_bounded_on_both_sides(key):
    lo, hi, open_lo = _bounds(FLOATS[key])
    assert lo is not None and hi is not None and lo < hi, key
    assert math.isfinite(hi) and hi <= 1e5, f"{key}: {hi} is no physical bound"
    # A subnormal passes only where the bound is 0 itself (an 'off' setting such as a noise).
    assert not open_lo or lo == 0 or lo >= 1e-8, key


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


SURROGATE = "base: surrogate\nset: {method: anchor, K: 2, surrogate.n_eval: 256, %s}\n"


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ("sigma: 1e308", "key 'sigma': 1e308 is over the limit of 10.0; use at most 10.0"),
        ("train.stage1_lr: 1e308", "key 'train.stage1_lr': 1e308 is over the limit of 1.0"),
        ("train.stage1_lr: 5e-324", "key 'train.stage1_lr': 5e-324 is below the least value, 1e-07"),
        ("surrogate.threshold: 1e308", "key 'surrogate.threshold': 1e308 is over the limit of 1000.0"),
        ("surrogate.threshold: 5e-324", "key 'surrogate.threshold': 5e-324 is below the least value, 1e-06"),
        ("eval.success_radius: 5e-324", "key 'eval.success_radius': 5e-324 is below the least value, 0.0001"),
        ("surrogate.L: 1e308", "key 'surrogate.L': 1e308 is over the limit of 1000.0"),
        ("radius: 5e-324", "key 'radius': 5e-324 is below the least value, 0.001"),
    ],
)  # fmt: skip
def test_a_float_past_its_bound_is_refused_naming_its_key(tmp_path, capsys, setting, message):
    path = _write(tmp_path, SURROGATE % setting)
    assert main(["expand", str(path)]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert f"error: {path}: {message}" in line


@pytest.mark.parametrize("value", [5e-324, 1e-5, 1e3])
def test_a_knn_bandwidth_is_0_or_a_width_in_range(value):
    with pytest.raises(ValueError, match="bandwidth: .* is neither 0 nor in 0.001..100.0"):
        TrialSpec(N=10, K=2, method="anchor", policy={"kind": "knn", "bandwidth": value})
    for ok in (0.0, 0.001, 0.06, 100.0, "inf", "auto"):
        TrialSpec(N=10, K=2, method="anchor", policy={"kind": "knn", "bandwidth": ok})


def test_minus_zero_is_the_same_trial_as_zero(tmp_path):
    ids = [
        load_sweep(_write(tmp_path, SURROGATE % f"sigma: {v}", f"z{i}.yaml")).specs[0].trial_id
        for i, v in enumerate(["0.0", "-0.0", "-0"])
    ]
    assert len(set(ids)) == 1
    nested = TrialSpec(N=10, K=2, method="anchor", difficulty={"calibration_yaw": -0.0})
    assert nested.trial_id == TrialSpec(N=10, K=2, method="anchor").trial_id
    assert math.copysign(1, nested.difficulty.calibration_yaw) == 1


def test_a_name_and_a_description_are_bounded(tmp_path, capsys):
    assert (
        main(["expand", str(_write(tmp_path, "name: " + "a" * 101 + "\nbase: surrogate\n"))]) == 2
    )
    assert (
        "key 'name': 'aaaaaaaaaaaaaaaaaaaa...(101 characters)' is not a plain name of at most 100"
        in capsys.readouterr().err
    )
    assert (
        main(["expand", str(_write(tmp_path, "name: " + "a" * 100 + "\nbase: surrogate\n"))]) == 0
    )
    text = "base: surrogate\ndescription: " + "d" * (MAX_DESCRIPTION + 1) + "\n"
    assert main(["expand", str(_write(tmp_path, text))]) == 2
    assert (
        "key 'description': 10,001 characters, over the limit of 10,000" in capsys.readouterr().err
    )
    text = "name: st\nsweeps: {theory_check: s.yaml}\ndescription: " + "d" * (MAX_DESCRIPTION + 1)
    assert main(["study", str(_write(tmp_path, text, "study.yaml")), "--dry-run"]) == 2
    assert "study.yaml: key 'description': 10,001 characters" in capsys.readouterr().err


def test_yaml_merge_keys_are_read_and_a_directory_is_named_as_such(tmp_path, capsys):
    text = """base: surrogate
grids:
  - &fine {set: {method: anchor, surrogate.n_eval: 256}, axes: {K: [1, 2]}}
  - <<: *fine
    axes: {K: [3]}
"""
    sweep = load_sweep(_write(tmp_path, text))
    assert [(s.K, s.method, s.surrogate.n_eval) for s in sweep.specs] == [
        (1, "anchor", 256), (2, "anchor", 256), (3, "anchor", 256)
    ]  # fmt: skip
    assert main(["expand", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"error: {tmp_path}: is a directory; name a sweep file in it, e.g. sweeps/smoke.yaml"
    )


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["sweep", "S", "--cohort-size", str(10**12)], f"argument --cohort-size: '1000000000000' is over the most trials a cohort task holds, {MAX_COHORT}"),
        (["sweep", "S", "--reports-dir", ""], "argument --reports-dir: is empty; name a folder"),
        (["report", "S", "--reports-dir", " "], "argument --reports-dir: is empty"),
        (["search", "--N", "20", "--task", "surrogate", "--trials", str(10**12)], "error: --trials: TRIALS = 1000000000000 is not in 1..100,000"),
    ],
)  # fmt: skip
def test_a_flag_out_of_bounds_is_refused_naming_it_before_any_work(
    tmp_path, capsys, monkeypatch, argv, message
):
    monkeypatch.chdir(tmp_path)
    sweep = _write(tmp_path, SURROGATE % "seed_note: 1").name  # never read: the flag fails first
    try:
        code = main([sweep if a == "S" else a for a in argv])
    except SystemExit as e:  # argparse's own check of a flag's type
        code = e.code
    assert code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert message in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]  # nothing written


def _draw(rng: random.Random, info) -> float:
    """A float inside the field's bounds: a bound itself a fifth of the time, else log-uniform
    over its range (uniform where it spans zero), so the extremes are drawn as well."""
    lo, hi, open_lo = _bounds(info)
    if rng.random() < 0.2:
        return hi if rng.random() < 0.5 or open_lo else lo
    if lo <= 0:
        return (
            rng.uniform(lo, hi) if lo < 0 or rng.random() < 0.5 else hi * 10 ** rng.uniform(-6, 0)
        )
    return math.exp(rng.uniform(math.log(lo), math.log(hi)))


SURROGATE_FLOATS = ("sigma", "radius", "surrogate.L", "surrogate.threshold")
"""The floats a surrogate trial computes with; the others are drawn too, and must validate."""
DRAWS = 50


def test_random_specs_inside_the_bounds_expand_and_run_to_finite_metrics(tmp_path):
    rng = random.Random(47)
    drawable = {k: info for k, info in FLOATS.items() if k not in UNBOUNDED_BY_FIELD | KIND_OWN}
    assert set(SURROGATE_FLOATS) <= set(drawable)
    for i in range(DRAWS):
        method = rng.choice(["diverse", "anchor", "aca"])
        N = rng.choice([1, 2, 5, 40, 300]) if method != "aca" else rng.choice([10, 40, 300])
        n_A = N if method != "aca" else N - max(1, round(0.2 * N)) - round(0.1 * N)
        fields = {
            "method": method, "N": N, "K": 0 if method == "diverse" else rng.randint(1, n_A),
            "d": rng.randint(1, 3), "layout": rng.choice(["center_rect", "spread", "sobol"]),
            "surrogate.n_eval": rng.choice([16, 256, 1024]),
            "surrogate.estimator": rng.choice(["nearest", "kernel"]),
        }  # fmt: skip
        keys = rng.sample(sorted(drawable), 8) + list(SURROGATE_FLOATS)
        fields |= {k: _draw(rng, drawable[k]) for k in keys}
        seed = rng.choice([0, rng.randint(0, 2**32 - 1)])
        text = yaml.safe_dump(
            {"name": f"p{i}", "base": "surrogate", "set": fields, "seeds": [seed]}
        )
        (spec,) = load_sweep(_write(tmp_path, text, f"p{i}.yaml")).specs
        result = run_surrogate_trial(spec)
        bad = {k: v for k, v in result.metrics.items() if not math.isfinite(v)}
        assert not bad, f"{fields}: {bad}"
        assert 0 <= result.metrics["S_mean"] <= 1, fields
