"""Difficulty: the expert's strategies, operator noise and pauses, and perception noise, as
trial-spec fields reaching collection and evaluation."""

import dataclasses
import typing

import numpy as np
import pytest
import torch

from core.workspace import to_world
from sim.dataset import _seed as _stream
from sim.dataset import collect
from sim.env import OBS_LAYOUT, TabletopEnv
from sim.evaluate import rollout_policy
from sim.expert import PLAIN, Difficulty, demonstrators
from sim.tasks import get_task
from workers import recipe, sim_cohort
from workers.spec import TrialSpec


def _columns(name: str) -> slice:
    names = [n for n, _ in OBS_LAYOUT]
    start = sum(size for _, size in OBS_LAYOUT[: names.index(name)])
    return slice(start, start + dict(OBS_LAYOUT)[name])


def test_difficulty_fields_are_spec_fields_hashed_only_when_set():
    """A plain spec's id is pinned: the difficulty and pretraining groups enter it only when set."""
    plain = TrialSpec(task="stack", method="anchor", N=20, K=4)
    assert plain.trial_id == "37d8e6f8a849"
    noisy = plain.model_copy(
        update={"difficulty": plain.difficulty.model_copy(update={"obs_noise": 0.02})}
    )
    assert noisy.trial_id != plain.trial_id
    assert noisy.flat_params()["difficulty.obs_noise"] == 0.02
    with pytest.raises(ValueError, match="modes"):
        TrialSpec(task="stack", method="anchor", N=20, K=4, difficulty={"modes": 0})
    assert recipe.expert_difficulty(plain) == PLAIN


def test_strategy_choice_is_the_seeds_alone_at_the_stated_odds():
    diff = Difficulty(modes=2, mode_prob=0.3, mode_separation=0.05)
    seeds = np.arange(4000)
    first = demonstrators(diff, seeds).route
    np.testing.assert_array_equal(first, demonstrators(diff, seeds).route)
    np.testing.assert_array_equal(first[7:9], demonstrators(diff, seeds[7:9]).route)
    assert set(np.unique(first)) == {-0.05, 0.05}
    share = (first > 0).mean()
    assert abs(share - 0.3) < 4 * np.sqrt(0.3 * 0.7 / len(seeds))
    assert not demonstrators(PLAIN, seeds).route.any()


def _bow(demos, task) -> np.ndarray:
    """(M,) mean signed sideways offset of each demo's TCP over its transit (gripping, at cruise
    height) from the straight line between the object's start and the target (left: positive)."""
    target = np.array(get_task(task).target)
    out = []
    for o, start in zip(demos.obs, demos.placed, strict=True):
        tcp = o[:, _columns("tcp_pos")]
        transit = (tcp[:, 2] > 0.11) & (o[:, _columns("gripper_cmd")][:, 0] > 0.5)
        line = (target - start[:2]) / np.linalg.norm(target - start[:2])
        rel = tcp[transit, :2] - start[:2]
        out.append((line[0] * rel[:, 1] - line[1] * rel[:, 0]).mean())
    return np.array(out)


def test_strategy_is_independent_of_the_condition():
    """The same seeds at other conditions take the same strategies: the route bows to the side
    the seed picked, wherever the object starts."""
    diff = Difficulty(modes=2, mode_prob=0.5, mode_separation=0.08)
    seeds = np.array([3, 4, 5, 6])
    # Each demo's expert draws from its first attempt's stream, a hash of its seed alone.
    streams = np.array([_stream("stack", int(s), 0, 0) for s in seeds])
    sides = np.sign(demonstrators(diff, streams).route)
    assert len(set(sides)) == 2
    for u in ([0.1, 0.2], [0.8, 0.3]):
        p = to_world(np.array([u] * 4) + np.array([[0, 0], [0.05, 0], [0, 0.05], [0.05, 0.05]]))
        demos = collect("stack", p, 0.0, seeds, max_attempts=1, difficulty=diff)
        assert demos.success.all()
        bow = _bow(demos, "stack")
        assert (np.abs(bow) > 0.005).all()
        np.testing.assert_array_equal(np.sign(bow), sides)


def test_operator_noise_changes_the_demos_not_the_experts_success():
    p = to_world(np.random.default_rng(1).random((16, 2)))
    plain = collect("stack", p, 0.5, 2, max_attempts=1)
    team = collect(
        "stack", p, 0.5, 2, max_attempts=1, difficulty=Difficulty(operator_noise=0.01, operators=4)
    )
    assert team.success.mean() >= 0.9
    hover = slice(0, 30)
    gap = np.abs(team.obs[:, hover, _columns("tcp_pos")] - plain.obs[:, hover, _columns("tcp_pos")])
    assert gap.max() > 0.01  # centimetre-scale, not the millimetre sigma noise


def test_a_pause_holds_the_command_still_and_lengthens_the_demo():
    p = to_world(np.full((2, 2), 0.3))
    seeds = np.array([11, 12])
    plain = collect("stack", p, 0.0, seeds, max_attempts=1)
    paused = collect("stack", p, 0.0, seeds, max_attempts=1, difficulty=Difficulty(pause_prob=1.0))
    streams = np.array([_stream("stack", int(s), 0, 0) for s in seeds])
    steps = demonstrators(Difficulty(pause_prob=1.0), streams).pause
    assert (steps >= 5).all() and paused.success.all()
    assert (paused.lengths > plain.lengths).all()
    cmd = paused.obs[:, :, _columns("tcp_pos_cmd")]
    still = (np.abs(np.diff(cmd, axis=1)).max(axis=2) < 1e-6).sum(axis=1)
    assert (still >= steps - 1).all()


def test_perception_noise_reaches_the_demonstrations_observations():
    p = to_world(np.random.default_rng(2).random((4, 2)))
    clean = collect("stack", p, 0.0, 5, max_attempts=1)
    noisy = collect("stack", p, 0.0, 5, max_attempts=1, obs_noise=0.02, obs_jitter=0.01)
    seen = noisy.obs[:, 0, _columns("object_pos")][:, :2]
    assert (np.linalg.norm(seen - noisy.placed, axis=1) > 1e-3).all()
    np.testing.assert_allclose(
        clean.obs[:, 0, _columns("object_pos")][:, :2], clean.placed, atol=1e-3
    )
    # The expert reads the true state: the same actions, whatever it is shown.
    np.testing.assert_array_equal(noisy.actions, clean.actions)
    jitter = np.diff(noisy.obs[:, :5, _columns("object_pos")], axis=1)
    assert np.abs(jitter).max() > 1e-3


def test_perception_noise_reaches_the_evaluated_policy(monkeypatch):
    """Evaluation draws each episode's perception noise from the trial's spec, and the policy
    is shown it."""
    env = TabletopEnv("stack", 2)
    p = to_world(np.full((2, 2), 0.5))
    seen = []

    def policy(obs):
        seen.append(obs[:, _columns("object_pos")].clone() - env.object_pos)
        return torch.zeros(len(obs), 8, 7)

    rollout_policy(env, policy, p, 1, seeds=[1, 2], obs_noise=0.02, obs_jitter=0.0)
    offsets = torch.stack(seen)
    assert (offsets[0].norm(dim=1) > 1e-3).all()
    torch.testing.assert_close(offsets[0], offsets[-1], atol=2e-3, rtol=0)

    calls = []
    monkeypatch.setattr(
        sim_cohort, "rollout_policy",
        lambda env, policy, conds, apc, **kw: calls.append(kw) or np.zeros(len(conds), bool),
    )  # fmt: skip
    spec = TrialSpec(task="stack", method="anchor", N=4, K=1, difficulty={"obs_noise": 0.015})

    class _Ensemble:
        device = torch.device("cpu")
        cfg = recipe.policy_config(spec)

        def chunk_sampler(self):
            return None

    sim_cohort._evaluate([spec], _Ensemble(), [np.full((1, 2), 0.5)], 2, "cpu", None)
    (kw,) = calls
    assert (kw["obs_noise"] == 0.015).all() and len(set(kw["seeds"].tolist())) == 8


def test_the_gates_expert_sees_what_the_policy_sees():
    """Under perception noise the credibility gate's reference is an expert that reads the
    object as observed: it grasps where the noise says, so it fails where the privileged one
    does not, and without noise both are the same expert."""
    p = to_world(np.random.default_rng(3).random((12, 2)))
    kw = {"max_attempts": 1, "obs_noise": 0.02}
    privileged = collect("stack", p, 0.0, 9, **kw)
    perceiving = collect("stack", p, 0.0, 9, perceives=True, **kw)
    assert privileged.success.all() and perceiving.success.mean() < 0.9
    quiet = collect("stack", p[:2], 0.0, 9, max_attempts=1, perceives=True)
    np.testing.assert_array_equal(quiet.actions, privileged.actions[:2, : quiet.actions.shape[1]])

    spec = TrialSpec(task="stack", method="anchor", N=4, K=2, difficulty={"obs_noise": 0.02})
    plain = spec.model_copy(update={"difficulty": type(spec.difficulty)()})
    trials = sim_cohort.start_trials([spec, plain])
    sim_cohort.collect_stage1(trials, "cpu", None)
    ref = sim_cohort.expert_reference(trials, 8, "cpu", None)
    assert ref[1] == recipe.success_rate(trials[1].anchor_demos.attempts)
    assert ref[0] < 0.9


def test_each_demonstration_knob_is_declared_once_and_both_records_hold_it_alike():
    """sim.difficulty declares each knob with its bounds; the spec's settings are generated from
    it, so a value at an edge passes both records and one just past it fails both."""
    from pydantic import ValidationError

    from workers.settings import DifficultySettings

    hints = typing.get_type_hints(Difficulty)
    for f in dataclasses.fields(Difficulty):
        info = DifficultySettings.model_fields[f.name]
        assert (info.default, info.description) == (f.default, f.metadata["description"])
        step = 1 if hints[f.name] is int else 1e-6
        for edge, past in ((f.metadata["ge"], -step), (f.metadata["le"], step)):
            assert getattr(Difficulty(**{f.name: edge}), f.name) == edge
            assert getattr(DifficultySettings(**{f.name: edge}), f.name) == edge
            with pytest.raises(ValueError, match=f.name):
                Difficulty(**{f.name: edge + past})
            with pytest.raises(ValidationError, match=f.name):
                DifficultySettings(**{f.name: edge + past})
