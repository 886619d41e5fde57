"""docs/extending.md's examples, run as written from this module, as a contributor's own module
would register its record: each must then be accepted everywhere a name is checked (TrialSpec,
a sweep file expanded as `python -m orchestrator expand` expands it, the search's options) and
behave as the page says. The fixture pops every record an example registered once its test
ends. The same tests count what an extension touches: its records only, no site."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from bench.episode_s import measure
from core.methods import METHODS, MINING_RULES, choose_boundary
from orchestrator.engine.bases import BASES
from orchestrator.engine.sweepfile import load_sweep
from orchestrator.search.options import base_name
from policies.kinds import POLICY_KINDS
from sim.dataset import collect
from sim.env import OBS_LAYOUT
from sim.kinds import TASK_KINDS
from sim.tasks import TASKS
from workers.observation import cameras, state_dims
from workers.observation_modes import OBSERVATION_MODES
from workers.spec import TrialSpec
from workers.surrogate import run_surrogate_trial

PAGE = Path(__file__).resolve().parents[1] / "docs" / "extending.md"
EXAMPLE = re.compile(r"<!-- example: (\w+) -->\n```\w+\n(.*?)```", re.S)
REGISTRIES = (TASKS, TASK_KINDS, METHODS, MINING_RULES, OBSERVATION_MODES, POLICY_KINDS, BASES)


def examples() -> dict[str, str]:
    return dict(EXAMPLE.findall(PAGE.read_text()))


@pytest.fixture
def run_example():
    """Runs a named example of the page; once the test ends, pops what it registered and checks
    that it replaced no record that was there before."""
    before = [dict(r) for r in REGISTRIES]

    def run(name: str) -> dict:
        namespace: dict = {}
        exec(compile(examples()[name], f"{PAGE.name}:{name}", "exec"), namespace)
        return namespace

    yield run
    for registry, old in zip(REGISTRIES, before, strict=True):
        for added in set(registry) - set(old):
            registry.pop(added)
        assert all(registry[name] is record for name, record in old.items())


@pytest.fixture
def expand(tmp_path):
    """The specs of a sweep file with the given text, expanded as the CLI's `expand` does."""

    def run(text: str) -> list[TrialSpec]:
        path = tmp_path / f"{yaml.safe_load(text)['name']}.yaml"
        path.write_text(text)
        return load_sweep(path).specs

    return run


def test_the_page_has_one_example_per_extension_point():
    assert sorted(examples()) == sorted(
        ["task", "task_kind", "mining_rule", "observation_mode", "policy_kind", "sweep_base",
         "sweep_file"]
    )  # fmt: skip


def test_every_registered_task_names_a_known_kind():
    assert {t.kind for t in TASKS.values()} <= set(TASK_KINDS)


@pytest.mark.parametrize("mode", list(OBSERVATION_MODES))
def test_every_observation_mode_keeps_fields_of_the_layout_and_renders_as_its_record_says(mode):
    record = OBSERVATION_MODES[mode]
    # A misspelt field would be dropped without a word: state_dims keeps the layout's names.
    assert set(record.keeps or ()) <= {name for name, _ in OBS_LAYOUT}
    obs = TrialSpec(N=20, K=2, method="anchor", observation={"mode": mode}).observation
    assert len(state_dims(obs)) == sum(n for name, n in OBS_LAYOUT if record.sees(name))
    assert bool(cameras(obs)) == record.renders


def test_a_new_task_is_accepted_everywhere_and_demonstrated_by_its_kinds_expert(
    run_example, expand
):
    run_example("task")
    assert TrialSpec(task="stack_mirrored", N=20, K=2).task == "stack_mirrored"
    specs = expand("name: mirrored\nbase: franka_stack_cpu\nset: {task: stack_mirrored}\n")
    assert [s.task for s in specs] == ["stack_mirrored"]
    assert base_name("stack_mirrored", None) == "franka_stack"
    demos = collect("stack_mirrored", [[0.5, 0.0], [0.6, -0.1]], 0.0, seed=0, max_attempts=1)
    assert demos.success.all()


def test_the_episode_length_recipe_fits_the_pages_task(run_example):
    run_example("task")
    task = TASKS["stack_mirrored"]
    m = measure(task, demos=1)
    assert m.demos == 12 and m.failed == 0 and m.control_hz == 20
    # The page's value: the variant keeps stack's 10 s, and its slowest demonstration fits.
    assert m.episode_s == task.episode_s == 10.0


def test_a_new_task_kind_drives_the_expert_and_the_success_test(run_example):
    run_example("task_kind")
    assert TrialSpec(task="point", N=20, K=2).task == "point"
    demos = collect("point", [[0.5, 0.0], [0.6, 0.12]], 0.0, seed=0, max_attempts=1)
    assert demos.success.all()
    # Its success test, not pick-and-place's: the box never moved.
    assert np.allclose(demos.final[:, :2], demos.placed[:, :2], atol=1e-3)


def test_a_new_mining_rule_is_accepted_everywhere_and_mines_the_surrogate_trial(
    run_example, expand
):
    spread = run_example("mining_rule")["spread"]
    sim = expand("name: spread\nbase: franka_stack_cpu\nset: {method: aca_spread}\n")
    assert [(s.method, s.has_stage2) for s in sim] == [("aca_spread", True)]
    (spec,) = expand("name: spread\nbase: surrogate\nset: {method: aca_spread, N: 150, K: 5}\n")
    art = run_surrogate_trial(spec).artifacts
    dev, probes = art["deviation"], art["probe_points"]
    picked = spread(dev, probes, spec.k, None)
    assert np.array_equal(art["boundary"], probes[picked])
    assert not np.array_equal(picked, choose_boundary("top_k", dev, probes, spec.k, None))


def test_a_new_observation_mode_is_accepted_everywhere_and_keeps_its_fields(run_example, expand):
    run_example("observation_mode")
    (spec,) = expand("name: blind\nbase: franka_stack_cpu\nset: {observation.mode: proprio}\n")
    rgb = TrialSpec(N=20, K=2, method="anchor", observation={"mode": "rgb"}).observation
    assert np.array_equal(state_dims(spec.observation), state_dims(rgb))
    assert cameras(spec.observation) == {}
    # Every hint lists the modes from the registry, the new one among them where it fits.
    with pytest.raises(ValueError, match=r"unknown mode 'x'; use one of .*proprio"):
        TrialSpec(N=20, K=2, observation={"mode": "x"})
    with pytest.raises(ValueError, match=r"reads the state; use a mode without frames \(.*proprio"):
        TrialSpec(N=20, K=2, method="anchor", policy={"kind": "knn"}, observation={"mode": "rgb"})
    with pytest.raises(ValueError, match="mode 'proprio' does not observe the object") as e:
        TrialSpec(N=20, K=2, observation={"mode": "proprio"}, policy={"fourier_scale": 1.0})
    assert "proprio" not in str(e.value).partition("use a mode that does")[2]


def test_a_new_policy_kind_is_accepted_and_held_to_what_its_record_says(run_example, expand):
    run_example("policy_kind")
    specs = expand(
        "name: ridge\nbase: franka_stack_cpu\nset: {method: anchor, policy.kind: ridge}\n"
    )
    assert [s.policy.kind for s in specs] == ["ridge"]
    with pytest.raises(ValueError, match="policy kind 'ridge' has no Stage 2"):
        TrialSpec(N=20, K=2, method="aca", policy={"kind": "ridge"})
    with pytest.raises(ValueError, match="policy kind 'ridge' reads the state"):
        TrialSpec(N=20, K=2, method="anchor", policy={"kind": "ridge"}, observation={"mode": "rgb"})


def test_a_new_sweep_base_expands_the_pages_sweep_file(run_example, expand):
    run_example("sweep_base")
    text = examples()["sweep_file"]
    specs = expand(text)
    assert len(specs) == 3 * yaml.safe_load(text)["seeds"]
    assert {(s.task, s.method, s.N, s.eval.episodes_per_region) for s in specs} == {
        ("push", "anchor", 24, 16)
    }
    assert base_name("push", "franka_push_cpu") == "franka_push_cpu"
