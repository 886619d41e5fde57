"""docs/extending.md's examples, run as written: each block is executed with the registries it
adds to restored afterwards, and the sites that ask those registries must pick the new record up.
The same tests count what an extension touches: its records only, no site."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from core.methods import METHODS, MINING_RULES, choose_boundary
from orchestrator.engine import bases, sweepfile
from policies.kinds import POLICY_KINDS
from sim.dataset import collect
from sim.kinds import TASK_KINDS
from sim.tasks import TASKS
from workers.observation import cameras, state_dims
from workers.observation_modes import OBSERVATION_MODES
from workers.spec import TrialSpec
from workers.surrogate import run_surrogate_trial

PAGE = Path(__file__).resolve().parents[1] / "docs" / "extending.md"
EXAMPLE = re.compile(r"<!-- example: (\w+) -->\n```\w+\n(.*?)```", re.S)
REGISTRIES = (TASKS, TASK_KINDS, METHODS, MINING_RULES, OBSERVATION_MODES, POLICY_KINDS)


def examples() -> dict[str, str]:
    return dict(EXAMPLE.findall(PAGE.read_text()))


@pytest.fixture
def run_example():
    """Runs a named example of the page; every registry is as it was once the test ends."""
    saved = [dict(r) for r in REGISTRIES]

    def run(name: str, **namespace) -> dict:
        exec(compile(examples()[name], f"{PAGE.name}:{name}", "exec"), namespace)
        return namespace

    yield run
    for registry, before in zip(REGISTRIES, saved, strict=True):
        registry.clear()
        registry.update(before)


def test_the_page_has_one_example_per_extension_point():
    assert sorted(examples()) == sorted(
        ["task", "task_kind", "mining_rule", "observation_mode", "policy_kind", "sweep_base",
         "sweep_file"]
    )  # fmt: skip


def test_every_registered_task_names_a_known_kind():
    assert {t.kind for t in TASKS.values()} <= set(TASK_KINDS)


def test_a_new_task_is_demonstrated_by_its_kinds_expert(run_example):
    run_example("task")
    demos = collect("stack_wide", [[0.5, 0.0], [0.6, -0.1]], 0.0, seed=0, max_attempts=1)
    assert demos.success.all()


def test_a_new_task_kind_drives_the_expert_and_the_success_test(run_example):
    run_example("task_kind")
    demos = collect("point", [[0.5, 0.0], [0.6, 0.12]], 0.0, seed=0, max_attempts=1)
    assert demos.success.all()
    # Its success test, not pick-and-place's: the box never moved.
    assert np.allclose(demos.final[:, :2], demos.placed[:, :2], atol=1e-3)


def test_a_new_mining_rule_mines_the_surrogate_trial(run_example):
    spread = run_example("mining_rule")["spread"]
    spec = TrialSpec(kind="surrogate", task="surrogate", method="aca_spread", N=150, K=5, d=1)
    art = run_surrogate_trial(spec).artifacts
    dev, probes = art["deviation"], art["probe_points"]
    picked = spread(dev, probes, spec.k, None)
    assert np.array_equal(art["boundary"], probes[picked])
    assert not np.array_equal(picked, choose_boundary("top_k", dev, probes, spec.k, None))


def test_a_new_observation_mode_is_validated_and_keeps_its_fields(run_example):
    run_example("observation_mode")
    obs = TrialSpec(N=20, K=2, method="anchor", observation={"mode": "proprio"}).observation
    rgb = TrialSpec(N=20, K=2, method="anchor", observation={"mode": "rgb"}).observation
    assert np.array_equal(state_dims(obs), state_dims(rgb)) and cameras(obs) == {}
    with pytest.raises(ValueError, match="mode 'proprio' does not observe the object"):
        TrialSpec(N=20, K=2, observation={"mode": "proprio"}, policy={"fourier_scale": 1.0})
    with pytest.raises(ValueError, match="unknown mode 'x'; use one of state, rgb, rgb"):
        TrialSpec(N=20, K=2, observation={"mode": "x"})


def test_a_new_policy_kind_is_held_to_what_its_record_says(run_example):
    run_example("policy_kind")
    assert TrialSpec(N=20, K=2, method="anchor", policy={"kind": "ridge"}).policy.kind == "ridge"
    with pytest.raises(ValueError, match="policy kind 'ridge' has no Stage 2"):
        TrialSpec(N=20, K=2, method="aca", policy={"kind": "ridge"})
    with pytest.raises(ValueError, match="policy kind 'ridge' reads the state"):
        TrialSpec(N=20, K=2, method="anchor", policy={"kind": "ridge"}, observation={"mode": "rgb"})


def test_a_new_sweep_base_expands_a_sweep_file(run_example, monkeypatch, tmp_path):
    base = eval(examples()["sweep_base"], {"_base": bases._base, "_STACK": bases._STACK})
    monkeypatch.setitem(bases._BY_NAME, base.name, base)
    monkeypatch.setattr(sweepfile, "BASE_NAMES", (*bases.BASE_NAMES, base.name))
    path = tmp_path / "push_anchor_count.yaml"
    path.write_text(examples()["sweep_file"])
    specs = sweepfile.load_sweep(path).specs
    assert len(specs) == 3 * yaml.safe_load(path.read_text())["seeds"]
    assert {(s.task, s.method, s.N, s.eval.episodes_per_region) for s in specs} == {
        ("push", "anchor", 24, 16)
    }
