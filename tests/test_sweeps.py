"""Sweep files: every shipped file expands, the zip/cross semantics, and errors that name the fix."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from importlib.metadata import entry_points
from operator import attrgetter
from pathlib import Path
from typing import get_args

import pytest
from pydantic import BaseModel, ValidationError

from orchestrator import cli
from orchestrator.engine import sweepfile
from orchestrator.engine.bases import BASES, get_base, register
from orchestrator.engine.errors import BadInput
from orchestrator.engine.sweepfile import expand, load_sweep
from workers.spec import TrialSpec

SWEEPS = sorted((Path(__file__).resolve().parents[1] / "sweeps").glob("*.yaml"))
STUDY = ["main_table", "anchor_count", "layout", "anchor_budget", "ablation", "theory_check"]


def test_the_study_and_the_defaults_are_shipped():
    names = {p.stem for p in SWEEPS}
    assert {"default", "smoke", *STUDY} <= names


@pytest.mark.parametrize("path", SWEEPS, ids=lambda p: p.stem)
def test_every_sweep_file_expands(path):
    specs = expand(path)
    assert len(specs) >= 1
    ids = [s.trial_id for s in specs]
    assert len(set(ids)) == len(ids)
    for spec in specs:
        again = TrialSpec.model_validate(json.loads(json.dumps(spec.model_dump(mode="json"))))
        assert again == spec and again.trial_id == spec.trial_id


def test_default_sweep_shows_k_star_for_two_budgets():
    sweep = load_sweep(Path(SWEEPS[0]).with_name("default.yaml"))
    assert ("K",) in sweep.groups
    assert len({s.N for s in sweep.specs}) >= 2
    assert len({s.K for s in sweep.specs if s.K > 0}) >= 3


def test_theory_check_runs_on_the_surrogate():
    specs = expand(Path(SWEEPS[0]).with_name("theory_check.yaml"))
    assert {s.kind for s in specs} == {"surrogate"}
    assert {s.d for s in specs} == {1, 2, 3}


@pytest.mark.parametrize("name", list(BASES))
def test_bases_are_valid_and_handed_out_as_copies(name):
    TrialSpec.model_validate(get_base(name))
    first = get_base(name)
    first["N"] = -1
    first.setdefault("train", {})["hidden"] = -1
    assert get_base(name)["N"] != -1
    assert get_base(name).get("train", {}).get("hidden") != -1


def test_a_base_name_is_registered_once():
    with pytest.raises(ValueError, match="base: 'franka_stack' is registered twice"):
        register("franka_stack", "another", N=10)
    assert get_base("franka_stack")["N"] == 100


def _write(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


EXPANSIONS = {
    "axes cross, zip groups zip, seeds innermost": (
        "base: surrogate\naxes:\n  N: [40, 80]\nzip:\n  - {method: [anchor, aca], K: [2, 4]}\nseeds: [5, 7]\n",
        ("N", "method", "K", "seed"),
        [
            (n, m, k, seed)
            for n in (40, 80)
            for m, k in (("anchor", 2), ("aca", 4))
            for seed in (5, 7)
        ],
        (("N",), ("method", "K")),
        {"N": 40, "method": "anchor", "K": 2},
    ),
    "set overrides the base, nested keys work both ways": (
        "base: surrogate\nset:\n  sigma: 0.5\n  surrogate: {L: 2.0}\naxes:\n  surrogate.n_eval: [64, 128]\nseeds: 2\n",
        ("sigma", "surrogate.L", "surrogate.n_eval", "seed"),
        [(0.5, 2.0, n, seed) for n in (64, 128) for seed in (0, 1)],
        (("surrogate.n_eval",),),
        {"surrogate.n_eval": 64},
    ),
}
"""Case -> (sweep file, spec fields read, those fields of every spec in expansion order, the
sweep's groups, the first trial's cell)."""


@pytest.mark.parametrize("case", EXPANSIONS, ids=list(EXPANSIONS))
def test_files_expand_in_order_with_their_groups_and_cells(tmp_path, case):
    text, fields, rows, groups, cell = EXPANSIONS[case]
    sweep = load_sweep(_write(tmp_path, text))
    assert [attrgetter(*fields)(s) for s in sweep.specs] == rows
    assert sweep.groups == groups
    assert sweep.trials[0].cell == cell


def test_the_name_defaults_to_the_file_stem(tmp_path):
    assert load_sweep(_write(tmp_path, "base: surrogate\n", "my_sweep.yaml")).name == "my_sweep"


BAD = {
    "unknown base": ("base: nope\n", "base", "use one of"),
    "missing base": ("axes: {N: [10]}\n", "base", "use one of"),
    "unknown field": (
        "base: surrogate\naxes: {layot: [spread]}\n",
        "axes.layot",
        "did you mean 'layout'",
    ),
    "unknown top key": ("base: surrogate\naxis: {N: [10]}\n", "axis", "use name"),
    "empty axis": ("base: surrogate\naxes: {N: []}\n", "axes.N", "non-empty list"),
    "zip lengths": ("base: surrogate\nzip: [{K: [1, 2], N: [50]}]\n", "zip[0]", "same number"),
    "seed in axes": ("base: surrogate\naxes: {seed: [1, 2]}\n", "axes.seed", "seeds: 3"),
    "bad seeds": ("base: surrogate\nseeds: -1\n", "seeds", "seeds: 3"),
    "twice": ("base: surrogate\nset: {K: 2}\naxes: {K: [3]}\n", "'K'", "keep one"),
    "K > N_A": ("base: surrogate\naxes: {K: [4, 500]}\n", "'K'", "K <= N_A"),
    "unknown layout": ("base: surrogate\nset: {layout: spiral}\n", "'layout'", "use one of"),
    "diverse with anchors": ("base: surrogate\naxes: {method: [diverse]}\n", "'K'", "K = 0"),
    "k > N_probe": (
        "base: surrogate\nset: {method: aca, N_probe: 2, N_bd: 8, k: 3}\n",
        "'k'",
        "N_probe",
    ),
    "duplicate trials": (
        "base: surrogate\naxes: {sigma: [1.0, 1.0]}\n",
        "sigma",
        "remove the duplicate",
    ),
    "yaml syntax": ("base: surrogate\naxes: {N: [1\n", "", "invalid YAML"),
    "duplicate key": ("base: surrogate\naxes:\n  N: [10]\n  N: [20]\n", "'N'", "lines 3 and 4"),
    "duplicate key under set": ("base: surrogate\nset:\n  K: 2\n  K: 3\n", "'K'", "keep one"),
    "boolean number": ("base: surrogate\nset: {N: true}\n", "set.N", "boolean"),
    "boolean on an axis": ("base: surrogate\naxes: {sigma: [0.5, no]}\n", "axes.sigma", "quote"),
    "word for a number": ("base: surrogate\naxes: {N: [forty]}\n", "'N'", "write a whole number"),
    "not a mapping": ("- base\n", "", "YAML mapping"),
    "nan": ("base: surrogate\nset: {sigma: .nan}\n", "'sigma'", "nan is not a finite number; give"),
    "inf on an axis": ("base: surrogate\naxes: {sigma: [0.1, .inf]}\n", "'sigma'", "inf is not a finite"),
    "nan as a word": ("base: surrogate\nset: {difficulty.mode_prob: nan}\n", "'difficulty.mode_prob'", "not a finite"),
    "nan bandwidth": ("base: surrogate\nset: {policy.bandwidth: .nan}\n", "'policy.bandwidth'", "not a finite"),
    "a 32-digit N": (
        "base: surrogate\naxes: {N: [12345678901234567890123456789012]}\n", "'N'",
        "over the limit of 100000; use at most 100000",
    ),
    "a 400-digit N": (f"base: surrogate\nset: {{N: 1{'0' * 400}}}\n", "'N'", "(401 characters) is over the limit"),
    "an evaluation count of 10^12": (
        "base: franka_stack\nset: {eval.episodes_per_region: 1000000000000}\n",
        "'eval.episodes_per_region'", "use at most 100000",
    ),
    "a seed count of 10^12": ("base: surrogate\nseeds: 1000000000000\n", "'seeds'", "count in 1..1000"),
    "a seed past 32 bits": ("base: surrogate\nseeds: [0, 4294967296]\n", "'seed'", "use at most 4294967295"),
    "a mapping for a description": ("base: surrogate\ndescription: {a: 1}\n", "'description'", "got a dict"),
    "an alias bomb": (
        "description: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n"
        + "".join(f"{x}: &{x} [{', '.join([f'*{p}'] * 9)}]\n" for p, x in zip("abcdefgh", "bcdefghi"))
        + "base: surrogate\n",
        "", "more values, over the limit of 10,000",
    ),
    "an alias inside itself": ("base: surrogate\ndescription: &a [*a]\n", "", "expands without end"),
}  # fmt: skip


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_bad_files_name_the_file_the_key_and_the_fix(tmp_path, case):
    text, key, fix = BAD[case]
    path = _write(tmp_path, text, "bad.yaml")
    with pytest.raises(BadInput) as err:
        expand(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    assert key in message and fix in message


def test_non_utf8_bytes_are_one_line(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("base: surrogate\ndescription: caf\u00e9\n".encode("latin-1"))
    with pytest.raises(BadInput, match=r"not UTF-8 text \(byte 0xe9 at offset 32\); save the file"):
        expand(path)


def test_a_grid_past_the_cap_is_counted_and_refused_before_any_spec(tmp_path, monkeypatch):
    """10^9 trials: refused at once with the count, not after hours of building specs."""
    axes = "\n".join(f"  {k}: [{', '.join(str(v) for v in range(1, 1001))}]" for k in ("K", "N"))
    path = _write(
        tmp_path,
        f"base: surrogate\naxes:\n{axes}\n  sigma: [{', '.join(str(0.001 * i) for i in range(1, 1001))}]\n",
        "big.yaml",
    )

    def no_spec_built(*args, **kwargs):
        raise AssertionError("a spec was built")

    monkeypatch.setattr(sweepfile, "_expand", no_spec_built)
    with pytest.raises(BadInput, match="1,000,000,000 trials, over the limit of 100,000"):
        expand(path)


def test_a_missing_file_is_bad_input(tmp_path):
    with pytest.raises(BadInput, match="no such sweep file"):
        expand(tmp_path / "absent.yaml")


def test_grids_are_unions_of_their_own_grids_crossed_with_the_top_level(tmp_path):
    path = _write(
        tmp_path,
        "base: franka_debug\nset: {method: anchor}\naxes: {N: [12, 24]}\n"
        "grids:\n"
        "  - {set: {policy.kind: knn}, axes: {K: [0, 2, 12]}, seeds: 3}\n"
        "  - {set: {policy.kind: flow}, axes: {K: [0, 2]}}\n"
        "  - {axes: {K: [0, 2]}}\n"  # the flow grid again: its trials are listed once
        "seeds: 2\n",
    )
    sweep = load_sweep(path)
    cells = {(s.policy.kind, s.N, s.K, s.seed) for s in sweep.specs}
    assert len(cells) == len(sweep.specs) == 2 * 3 * 3 + 2 * 2 * 2
    assert ("knn", 24, 12, 2) in cells and ("flow", 24, 2, 2) not in cells
    assert {"N", "K", "policy.kind"} <= set(sweep.swept_keys)
    assert len(set(sweep.swept_keys)) == len(sweep.swept_keys)  # one report column each


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("grids: {set: {K: 2}}\n", "grids"),
        ("grids: []\n", "grids"),
        ("grids:\n  - {base: surrogate}\n", "grids[0]"),
        ("grids:\n  - {axes: {K: [1, 30]}}\n", "K"),
        ("axes: {K: [1, 2]}\ngrids:\n  - {axes: {K: [1, 2]}}\n", "K"),
        ("grids:\n  - {set: {K: 2}, axes: {K: [1, 2]}}\n", "K"),
    ],
)
def test_a_bad_grid_names_its_key(tmp_path, text, where):
    path = _write(tmp_path, "base: franka_debug\nset: {method: anchor}\n" + text)
    with pytest.raises(BadInput) as e:
        load_sweep(path)
    assert where in str(e.value)


def test_a_grids_set_overrides_the_top_level_set(tmp_path):
    path = _write(
        tmp_path,
        "base: franka_debug\nset: {method: anchor, K: 2, sigma: 0.3}\n"
        "grids:\n  - {}\n  - {set: {sigma: 0.1}}\n",
    )
    assert sorted(s.sigma for s in load_sweep(path).specs) == [0.1, 0.3]


def _numeric_fields():
    """(dotted key, int or float) of every numeric field of TrialSpec and its settings."""
    for name, info in TrialSpec.model_fields.items():
        nested = info.annotation if isinstance(info.annotation, type) else None
        if nested is not None and issubclass(nested, BaseModel):
            fields = [(f"{name}.{sub}", f) for sub, f in nested.model_fields.items()]
        else:
            fields = [(name, info)]
        for key, f in fields:
            types = {f.annotation, *get_args(f.annotation)}
            yield from ((key, t) for t in (int, float) if t in types)


def test_every_numeric_field_refuses_non_finite_floats_and_integers_past_its_cap():
    """A field added without a cap (or given a float without the finite check) fails here."""
    keys = dict(_numeric_fields())
    assert {"N", "seed", "sigma", "train.stage1_steps", "policy.bandwidth"} <= keys.keys()
    base = get_base("franka_debug")
    for key, kind in keys.items():
        bad = [10**32] if kind is int else [math.nan, -math.inf]
        for value in bad:
            head, _, sub = key.partition(".")
            spec = (
                {**base, head: {**base.get(head, {}), sub: value}} if sub else {**base, key: value}
            )
            with pytest.raises(ValidationError) as e:
                TrialSpec.model_validate(spec)
            where, problem = sweepfile.validation_problem(e.value)
            assert where == key, (key, problem)
            expected = "is over the limit of" if kind is int else "is not a finite number"
            assert expected in problem, (key, problem)


def test_an_infinite_bandwidth_still_means_every_demo(tmp_path):
    """policy.bandwidth is the one float field where inf is a value (pool every demo): YAML's
    .inf and the word inf are one trial."""
    specs = [
        expand(_write(tmp_path, f"base: knn_positive_cpu\nset: {{policy.bandwidth: {v}}}\n"))[0]
        for v in (".inf", "inf")
    ]
    assert [s.policy.bandwidth for s in specs] == ["inf", "inf"]
    assert specs[0].trial_id == specs[1].trial_id


def test_the_installed_command_is_the_cli_and_lists_a_sweeps_trials(monkeypatch, capsys):
    (script,) = entry_points(group="console_scripts", name="anchorsweep")
    assert script.value == "orchestrator.cli:main"
    root = Path(__file__).resolve().parents[1]
    exe = Path(sys.executable).with_name("anchorsweep")
    out = subprocess.run([exe, "expand", "sweeps/default.yaml"], cwd=root, capture_output=True, text=True)  # fmt: skip
    ids = [line.split()[0] for line in out.stdout.splitlines()]
    assert out.returncode == 0
    assert ids == [t.spec.trial_id for t in load_sweep(root / "sweeps/default.yaml").trials]
    # Its errors name the command as typed.
    monkeypatch.setattr(sys, "argv", [str(exe)])
    with pytest.raises(SystemExit, match="2"):
        cli.main(["sweep"])
    assert capsys.readouterr().err.startswith("error: anchorsweep sweep:")
