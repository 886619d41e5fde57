"""The mechanisms that can make anchors pay (docs/mechanisms.md), each a trial-spec field: the
success-critical offsets, the reset jitter, the scoring and acceptance tolerances, practice,
the fixed-step recipe and the condition-local retrieval policy."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from core.layouts import layout
from core.workspace import to_world
from policies import Ensemble
from policies.kinds import POLICY_KINDS
from policies.knn import (
    BANDWIDTHS,
    RetrievalPolicy,
    build_memory,
    fit_bandwidth,
    kernel_weights,
    loo_errors,
)
from sim.dataset import _seed as _stream
from sim.dataset import collect, jitter, practice_counts, rollout_expert
from sim.difficulty import Difficulty
from sim.env import TabletopEnv
from sim.evaluate import rollout_policy
from sim.expert import ScriptedExpert, demonstrators
from sim.tasks import get_task
from workers import recipe, sim_cohort
from workers.keys import cohort_key
from workers.retrieval import fit_retrieval, retrieval_layout
from workers.spec import TrialSpec

CONDITIONS = to_world(np.random.default_rng(0).random((6, 2)))
TARGET = np.array(get_task("stack").target)


def _offsets(diff: Difficulty, seed: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The (m, 2) grasp and place offsets the expert drew for a first-attempt collection."""
    demo = demonstrators(diff, np.array([_stream("stack", seed, j, 0) for j in range(m)]))
    return demo.grasp, demo.place


def test_new_fields_enter_the_trial_id_only_when_set():
    plain = TrialSpec(task="stack", method="anchor", N=20, K=4)
    assert plain.trial_id == "37d8e6f8a849"  # the id pinned in test_difficulty
    # A group set before its new fields existed keeps its id.
    # A knn trial's id as first issued, before the policy group grew fourier_scale.
    knn = TrialSpec(
        N=24, K=2, method="anchor", layout="spread", policy={"kind": "knn", "bandwidth": 0.06},
        difficulty={"grasp_offset": 0.012}, eval={"success_radius": 0.01, "episodes_per_region": 32},
    )  # fmt: skip
    assert knn.trial_id == "f4f2933047f8"
    old = TrialSpec(task="stack", method="anchor", N=20, K=4, difficulty={"operator_noise": 0.01})
    assert old.trial_id == "d5dc8590d0ff"  # its id before the offsets and practice existed
    for update in (
        {"difficulty": {"grasp_offset": 0.01}},
        {"difficulty": {"reset_jitter": 0.0}},
        {"eval": {"success_radius": 0.01}},
        {"train": {"stage1_steps": 500}},
        {"policy": {"kind": "knn"}},
        {"difficulty": {"calibration_yaw": 0.05}},
    ):
        spec = TrialSpec(task="stack", method="anchor", N=20, K=4, **update)
        assert spec.trial_id != plain.trial_id
        ((group, fields),) = update.items()
        ((key, value),) = fields.items()
        assert spec.flat_params()[f"{group}.{key}"] == value


@pytest.mark.parametrize(
    ("update", "message"),
    [
        ({"policy": {"bandwidth": 0.05}}, "has no bandwidth"),
        ({"policy": {"kind": "knn", "bandwidth": -1.0}}, "bandwidth"),
        ({"policy": {"kind": "knn", "bandwidth": float("nan")}}, "bandwidth"),
        ({"policy": {"kind": "knn"}, "observation": {"mode": "rgb"}}, "reads the state"),
        ({"policy": {"kind": "knn"}, "pretrain": {"demos": 10}}, "trains nothing"),
        ({"train": {"stage1_steps": 0}}, "stage1_steps"),
        ({"eval": {"success_radius": 0.0}}, "success_radius"),
    ],
)
def test_what_a_policy_kind_cannot_do_is_refused_naming_the_field(update, message):
    fields = {"task": "stack", "method": "anchor", "N": 20, "K": 4, **update}
    with pytest.raises(ValueError, match=message):
        TrialSpec(**fields)


def test_an_infinite_bandwidth_reads_from_yaml_as_inf():
    spec = TrialSpec(N=20, K=4, method="anchor", policy={"kind": "knn", "bandwidth": math.inf})
    assert spec.policy.bandwidth == "inf"
    assert spec.flat_params()["policy.bandwidth"] == "inf"


def test_grasp_and_place_offsets_reach_the_placed_object_uncorrected():
    """Where the hand grips (across the jaw: along the closing axis the fingers centre the cube)
    and where it lets go is where the object ends up, offset for offset."""
    plain = collect("stack", CONDITIONS, 0.0, 5, max_attempts=1)
    base = plain.final[:, :2] - TARGET
    assert np.abs(base).max() < 0.004
    diff = Difficulty(place_offset=0.008)
    placed = collect("stack", CONDITIONS, 0.0, 5, difficulty=diff, max_attempts=1)
    _, place = _offsets(diff, 5, len(CONDITIONS))
    assert placed.success.all() and np.abs(place).max() > 0.006
    np.testing.assert_allclose(placed.final[:, :2] - TARGET - base, place, atol=0.003)
    diff = Difficulty(grasp_offset=0.008)
    gripped = collect("stack", CONDITIONS, 0.0, 5, difficulty=diff, max_attempts=1)
    grasp, _ = _offsets(diff, 5, len(CONDITIONS))
    assert np.abs(grasp[:, 1]).max() > 0.006
    np.testing.assert_allclose(
        gripped.final[:, 1] - TARGET[1] - base[:, 1], -grasp[:, 1], atol=0.003
    )


def test_offsets_leave_every_other_draw_as_it_was():
    seeds = np.arange(50)
    a = demonstrators(Difficulty(operator_noise=0.01, modes=2), seeds)
    b = demonstrators(Difficulty(operator_noise=0.01, modes=2, grasp_offset=0.01), seeds)
    for name in ("route", "hover", "place_hover", "cruise", "speed", "pause", "operator"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not a.grasp.any() and b.grasp.std() > 0.005


def test_reset_jitter_is_its_own_field():
    nominal = np.repeat(CONDITIONS[:1], 400, axis=0)
    seeds = np.arange(400)
    own = jitter(nominal, np.full(400, 0.5), seeds)
    assert own.std(axis=0) == pytest.approx([0.0025, 0.0025], rel=0.15)
    np.testing.assert_array_equal(
        own, jitter(nominal, np.full(400, 0.5), seeds, np.full(400, np.nan))
    )
    set_ = jitter(nominal, np.full(400, 0.5), seeds, np.full(400, 0.008))
    assert set_.std(axis=0) == pytest.approx([0.008, 0.008], rel=0.15)
    np.testing.assert_array_equal(jitter(nominal, np.ones(400), seeds, np.zeros(400)), nominal)


def test_practice_counts_earlier_demos_of_the_same_operator_at_the_same_condition():
    p = np.array([[0.5, 0.0], [0.5, 0.0], [0.6, 0.1], [0.5, 0.002], [0.5, 0.0], [0.5, 0.0]])
    seeds = np.array([1, 1, 1, 1, 1, 2])
    who = np.array([0, 0, 0, 0, 1, 0])
    # rows 0, 1, 3 are one condition by operator 0; row 4 is another operator; row 5 another seed
    np.testing.assert_array_equal(practice_counts(p, seeds, who), [0, 1, 0, 2, 0, 0])


def test_practice_tightens_later_repeats_and_leaves_first_attempts_alone():
    repeats = np.repeat(CONDITIONS[:1], 4, axis=0)
    off = Difficulty(place_offset=0.01)
    practised = Difficulty(place_offset=0.01, practice=1.0)
    a = collect("stack", repeats, 0.0, 3, difficulty=off, max_attempts=1)
    b = collect("stack", repeats, 0.0, 3, difficulty=practised, max_attempts=1)
    _, place = _offsets(off, 3, 4)
    base = collect("stack", repeats, 0.0, 3, max_attempts=1).final[:, :2] - TARGET
    # The r-th repeat lets go (1 + r) times closer to its own drawn offset.
    np.testing.assert_allclose(
        b.final[:, :2] - TARGET - base, place / (1 + np.arange(4))[:, None], atol=0.003
    )
    for x, y in zip(a.episodes()[0], b.episodes()[0], strict=True):
        np.testing.assert_array_equal(x, y)  # the first attempt is untouched
    # Distinct conditions are all first attempts: practice changes nothing.
    c = collect("stack", CONDITIONS, 0.5, 3, difficulty=Difficulty(practice=2.0))
    d = collect("stack", CONDITIONS, 0.5, 3)
    np.testing.assert_array_equal(c.obs, d.obs)


def test_fixed_steps_override_epochs_whatever_the_data():
    spec = TrialSpec(N=20, K=4, method="aca", train={"stage1_steps": 321, "stage2_steps": 77})
    for windows in (10, 10_000):
        assert recipe.stage_config(spec, 1, windows).steps == 321
        assert recipe.stage_config(spec, 2, windows).steps == 77
    by_epochs = TrialSpec(N=20, K=4, method="aca")
    assert (
        recipe.stage_config(by_epochs, 1, 10_000).steps
        != recipe.stage_config(by_epochs, 1, 100_000).steps
    )


def test_the_expert_reference_is_scored_at_the_scoring_tolerance():
    demos = collect("stack", CONDITIONS, 0.5, 9, difficulty=Difficulty(place_offset=0.01))
    loose = TrialSpec(N=6, K=6, method="anchor")
    tight = TrialSpec(N=6, K=6, method="anchor", eval={"success_radius": 0.006})
    near = np.linalg.norm(demos.final[:, :2] - TARGET, axis=1) < 0.006
    assert 0 < near.sum() < len(near)
    assert sim_cohort._scored_rate(demos, loose) == len(demos) / demos.attempts.sum()
    assert sim_cohort._scored_rate(demos, tight) == near.sum() / demos.attempts.sum()


def _knn(spec: TrialSpec, demos):
    cfg = recipe.policy_config(spec)
    episodes = [(torch.from_numpy(o), torch.from_numpy(a)) for o, a in demos.episodes()]
    return fit_retrieval(spec, cfg, episodes), episodes


def test_every_policy_kind_has_the_fitting_the_sim_worker_asks():
    # A kind whose record names a module is a stacked network; every other has its own entry,
    # and no entry outlives its kind.
    assert set(sim_cohort.FITTINGS) == {n for n, k in POLICY_KINDS.items() if k.module is None}
    modules = [n for n, k in POLICY_KINDS.items() if k.module]
    assert modules and all(sim_cohort.fitting(n) is sim_cohort.NETWORK for n in modules)


def test_knn_with_bandwidth_zero_replays_a_demo_at_its_own_condition():
    spec = TrialSpec(N=6, K=0, method="diverse", policy={"kind": "knn", "bandwidth": 0.0})
    demos = collect("stack", CONDITIONS, 0.5, 11)
    (policy, b), episodes = _knn(spec, demos)
    assert b == 0.0
    obs, actions = episodes[2]
    chunk = policy.decode(obs[None, :1], retrieval_layout(spec).condition(obs[:1])[None])[0, 0]
    np.testing.assert_allclose(chunk.numpy(), actions[:16].numpy(), atol=1e-5)
    env = TabletopEnv("stack", len(demos))
    ok = rollout_policy(env, policy_of_all(policy, len(demos)), demos.placed, 8)
    assert ok.all()
    np.testing.assert_allclose(env.object_pos.numpy()[:, :2], demos.final[:, :2], atol=0.002)


def policy_of_all(policy: RetrievalPolicy, w: int):
    decode = policy.chunk_sampler()
    return lambda obs: decode(obs[None])[0]


def test_kernel_weights_span_nearest_to_all():
    dist = torch.tensor([[0.3, 0.1, 0.2, math.inf]])
    np.testing.assert_array_equal(kernel_weights(dist, 0.0).numpy(), [[0, 1, 0, 0]])
    np.testing.assert_allclose(kernel_weights(dist, math.inf).numpy(), [[1 / 3] * 3 + [0]])
    w = kernel_weights(dist, 0.1).numpy()[0]
    assert w[1] > w[2] > w[0] > 0 and w[3] == 0 and w.sum() == pytest.approx(1)


def test_leave_one_out_pools_repeats_whose_only_difference_is_noise():
    """Six repeats of one condition differ only by their place offsets: leaving one out, the
    mean of the others predicts it best, so the choice pools them all; with demonstrations at
    distant conditions, pooling all borrows other conditions' paths and a finite kernel wins."""
    spec = TrialSpec(N=6, K=1, method="anchor", policy={"kind": "knn"})
    layout = retrieval_layout(spec)
    repeats = collect(
        "stack",
        np.repeat(CONDITIONS[:1], 6, axis=0),
        0.5,
        4,
        difficulty=Difficulty(place_offset=0.01),
    )
    (_, b), _ = _knn(spec, repeats)
    assert b >= 0.05
    corners = to_world(
        np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [0.02, 0.0], [1.0, 0.98]])
    )
    spread = collect("stack", corners, 0.1, 4)
    (_, b_spread), episodes = _knn(spec, spread)
    memory = build_memory(episodes, layout, 16)
    errors = loo_errors(memory, layout, episodes)
    assert b_spread == fit_bandwidth(memory, layout, episodes) == BANDWIDTHS[int(errors.argmin())]
    assert math.isfinite(b_spread) and errors.min() < 0.8 * errors[-1]


def test_a_knn_memory_moves_whole_and_its_policy_decodes_where_it_is():
    """On a GPU the rollouts and the probes' scoring decode beside the memory, with no host
    copy per chunk: every tensor of the memory moves, and decoding makes none of its own on the
    host. The meta device (shapes, no data, on any machine) refuses to mix with host tensors as
    CUDA does."""
    spec = TrialSpec(N=6, K=0, method="diverse", policy={"kind": "knn", "bandwidth": 0.06})
    (policy, _), episodes = _knn(spec, collect("stack", CONDITIONS, 0.5, 11))
    moved = policy.memories[0].to("meta")
    assert {getattr(moved, f.name).device.type for f in dataclasses.fields(moved)} == {"meta"}
    meta = RetrievalPolicy(policy.cfg, policy.layout, [moved], [0.06])
    assert meta.device.type == "meta" and policy.device.type == "cpu"
    obs, actions = (x.to("meta") for x in episodes[0])
    (e,) = meta.deviation([[(obs, actions)]])  # latched conditions, retrieval, re-anchoring
    assert e.shape == (1,) and e.device.type == "meta"
    chunks = meta._decode_rows(0, obs, meta.latched(obs))
    assert chunks.shape == (len(obs), policy.cfg.horizon, actions.shape[1])


def test_knn_deviation_is_zero_on_its_own_demo_with_bandwidth_zero_and_grows_away():
    spec = TrialSpec(N=6, K=0, method="diverse", policy={"kind": "knn", "bandwidth": 0.0})
    demos = collect("stack", CONDITIONS, 0.5, 11)
    (policy, _), episodes = _knn(spec, demos)
    own = policy.deviation([episodes[:3]])[0]
    far = collect("stack", to_world(np.array([[0.0, 0.0], [1.0, 1.0]])), 0.5, 12)
    away = policy.deviation(
        [[(torch.from_numpy(o), torch.from_numpy(a)) for o, a in far.episodes()]]
    )
    assert own.shape == (3,) and own.max() < 2e-4 < away[0].min()


def test_a_knn_trial_runs_through_the_worker_with_its_bandwidth_logged():
    common = {"N": 8, "eval": {"episodes_per_region": 2}}
    specs = [
        TrialSpec(K=2, method="anchor", policy={"kind": "knn", "bandwidth": 0.06}, **common),
        TrialSpec(K=3, method="anchor", policy={"kind": "knn"}, **common),
        TrialSpec(K=2, method="aca", policy={"kind": "knn", "bandwidth": 0.06}, **common),
    ]
    results = sim_cohort.run_sim_cohort(specs)
    assert results[0].metrics["knn_bandwidth"] == 0.06
    assert results[1].metrics["knn_bandwidth"] >= 0
    aca = results[2]
    assert aca.metrics["knn_bandwidth_stage2"] == 0.06 and "locality_e0" in aca.metrics
    assert aca.artifacts["deviation"].shape == (specs[2].N_probe,)
    again = sim_cohort.run_sim_cohort(specs[:1])[0]
    assert again.metrics == results[0].metrics
    for r in results:
        assert 0 <= r.metrics["S_mean"] <= 1 and "S_train" in r.metrics
        assert "stage1_loss" not in r.curves
        # The field metrics count the episodes S_mean counts (n per region alike).
        assert r.metrics["field_e_mean"] == pytest.approx(1 - r.metrics["S_mean"])
        assert r.metrics["field_dist_mean"] > 0 and r.metrics["field_dist_ss"] > 0


def test_the_field_locality_is_the_failures_line_against_distance_from_the_data():
    train = np.array([[0.0, 0.0], [1.0, 1.0]])
    points = np.array([[0.0, 0.1], [0.0, 0.2], [0.0, 0.4], [1.0, 0.6]])
    e = np.array([0.0, 0.0, 1.0, 1.0])  # fails from 0.4 away on
    m = sim_cohort.locality(points, e, train, "field")
    dist = np.array([0.1, 0.2, 0.4, 0.4])
    slope, e0 = np.polyfit(dist, e, 1)
    assert slope > 0 and m["field_slope"] == pytest.approx(slope)
    assert m["field_e0"] == pytest.approx(e0)
    assert m["field_dist_mean"] == pytest.approx(dist.mean())
    assert m["field_dist_ss"] == pytest.approx(((dist - dist.mean()) ** 2).sum())
    flat = sim_cohort.locality(points[:1].repeat(3, 0), e[:3], train, "field")
    assert "field_slope" not in flat and flat["field_e0"] == pytest.approx(1 / 3)


def test_fourier_features_read_the_objects_unit_position_at_the_stated_frequencies():
    spec = TrialSpec(N=8, K=2, method="anchor", policy={"fourier_scale": 3.0})
    cfg = recipe.policy_config(spec)
    assert cfg.cond_dim == cfg.obs_dim + 64
    demos = collect("stack", CONDITIONS[:2], 0.5, 2)
    ds = recipe.dataset([demos], cfg.horizon, spec.observation)
    ens = Ensemble.initialise(cfg, [0, 1], [ds, ds])
    obs = ds.obs[None, :5].expand(2, -1, -1)
    cond = ens.condition(ens.obs_norm.normalize(obs))
    u = (obs[..., [17, 18]] - torch.tensor([0.45, -0.15])) / torch.tensor([0.2, 0.3])
    z = 2 * math.pi * u @ ens.fourier_freqs
    torch.testing.assert_close(cond[..., cfg.obs_dim : cfg.obs_dim + 32], torch.sin(z))
    assert ens.fourier_freqs.std() == pytest.approx(3.0, rel=0.3)
    # A fixed function of the config: another ensemble, or a stacked one, has the same features.
    again = Ensemble.stack([ens.member(1), ens.member(0)])
    torch.testing.assert_close(again.fourier_freqs, ens.fourier_freqs)
    with pytest.raises(ValueError, match="fourier_scale"):
        TrialSpec(N=8, K=2, method="anchor", policy={"kind": "knn", "fourier_scale": 1.0})
    with pytest.raises(ValueError, match="fourier_scale"):
        TrialSpec(
            N=8, K=2, method="anchor", policy={"fourier_scale": 1.0}, observation={"mode": "rgb"}
        )


def test_the_memorisation_index_tells_a_lookup_table_from_a_global_average():
    common = {
        "N": 8,
        "K": 0,
        "method": "diverse",
        "eval": {"episodes_per_region": 1, "heldout_demos": 6},
    }
    table, average = sim_cohort.run_sim_cohort(
        [
            TrialSpec(policy={"kind": "knn", "bandwidth": 0.0}, **common),
            TrialSpec(policy={"kind": "knn", "bandwidth": "inf"}, **common),
        ]
    )
    assert table.metrics["memorisation"] > 0.5 > abs(average.metrics["memorisation"])
    for r in (table, average):
        m = r.metrics
        assert m["memorisation"] == pytest.approx(1 - m["e_train"] / m["e_heldout"])


@pytest.mark.parametrize("name", ["center_rect", "center_circle", "top_left", "spread", "sobol"])
def test_every_layout_varies_yaw_in_d3(name):
    for K in (2, 3, 4, 6, 12):
        yaw = layout(name, K, 3)[:, 2]
        assert len(np.unique(yaw.round(6))) >= min(K, 2) and np.ptp(yaw) > 0.2, (name, K)
    assert layout(name, 1, 3).shape == (1, 3)
    if name in ("center_circle", "top_left"):  # their (x, y) box does not depend on d
        # The yaw assignment touches the third axis only.
        np.testing.assert_array_equal(layout(name, 4, 3)[:, :2], layout(name, 4, 2))


def test_the_grasp_wrap_moves_the_quarter_turn_jump_into_the_workspace():
    yaws = np.array([-0.3, -0.05, 0.05, 0.3])
    env = TabletopEnv("stack", 4)
    env.reset(np.column_stack([np.full(4, 0.55), np.zeros(4), yaws]))
    plain = ScriptedExpert(env, 0.0, 0).grip_yaw.numpy()
    np.testing.assert_allclose(plain, yaws, atol=1e-6)  # no jump inside the yaw range
    wrapped = ScriptedExpert(env, 0.0, 0, Difficulty(wrap_yaw=0.0)).grip_yaw.numpy()
    np.testing.assert_allclose(
        wrapped, [-0.3, -0.05, 0.05 - math.pi / 2, 0.3 - math.pi / 2], atol=1e-6
    )
    demos = collect(
        "stack", np.column_stack([np.full(4, 0.55), np.zeros(4), yaws]), 0.0, 1,
        difficulty=Difficulty(wrap_yaw=0.0), max_attempts=1,
    )  # fmt: skip
    assert demos.success.all()


def test_the_push_expert_acts_on_the_state_alone():
    """Its phase is a function of what a policy observes: at every step of a push, a fresh
    expert that has seen none of the episode acts exactly as the one that has."""
    env = TabletopEnv("push", 3)
    env.reset(to_world(np.array([[0.2, 0.2], [0.8, 0.5], [0.5, 0.9]])))
    running = ScriptedExpert(env, 0.0, 0)
    phases = set()
    for t in range(env.max_steps):
        a = running.act()
        phases |= set(running.phase.tolist())
        if t % 10 == 0:
            torch.testing.assert_close(ScriptedExpert(env, 0.0, 0).act(), a)
        env.step(a)
    assert {0, 1, 2, 3} <= phases and bool(env.success.all())


def test_a_miscalibrated_arm_reports_and_moves_in_its_own_frame():
    yaw = 0.1
    env = TabletopEnv("stack", 2, calibration_yaw=yaw)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    obs = env.observe().numpy()
    tcp = env.tcp_pos.numpy()
    np.testing.assert_allclose(obs[:, 8:10], tcp[:, :2] @ rot, atol=1e-6)  # R^T p, row-wise
    before = env.tcp_pos_des.clone()
    env.step(torch.tensor([[0.01, 0.0, 0.0, 0, 0, 0, 0]] * 2))
    moved = (env.tcp_pos_des - before).numpy()[:, :2]
    np.testing.assert_allclose(moved, np.tile(rot @ [0.01, 0.0], (2, 1)), atol=1e-6)
    with pytest.raises(ValueError, match="calibration_yaw"):
        TabletopEnv("stack", 1, calibration_yaw=0.5)


def test_trials_on_differently_calibrated_robots_never_share_a_cohort():
    a = TrialSpec(N=12, K=2, difficulty={"calibration_yaw": 0.05, "grasp_offset": 0.01})
    same_robot = TrialSpec(N=24, K=4, difficulty={"calibration_yaw": 0.05})
    other = TrialSpec(N=12, K=2, difficulty={"calibration_yaw": 0.1, "grasp_offset": 0.01})
    assert cohort_key(a) == cohort_key(same_robot) != cohort_key(other)


def test_the_expert_corrects_the_calibration_and_a_copied_path_misses_by_yaw_times_distance():
    """The teleoperator corrects the arm's frame by sight, so its demonstrations land where the
    calibrated robot's do; a retrieval policy that re-anchors a demonstration 12 cm away replays
    its robot-frame correction, which is off by about the yaw times that distance (12 mm)."""
    here, away = to_world(np.array([[0.2, 0.5]])), to_world(np.array([[0.8, 0.5]]))
    spec = TrialSpec(N=1, K=1, method="anchor", policy={"kind": "knn", "bandwidth": 0.0})
    misses = {}
    for yaw in (0.0, 0.1):
        embodiment = {"calibration_yaw": yaw} if yaw else None
        demos = collect("stack", here, 0.0, 5, embodiment=embodiment)
        assert demos.success.all()
        (policy, _), _ = _knn(spec, demos)
        env = TabletopEnv("stack", 1, calibration_yaw=yaw)
        rollout_policy(env, policy_of_all(policy, 1), away, 8)
        misses[yaw] = np.linalg.norm(env.object_pos.numpy()[0, :2] - demos.final[0, :2])
    assert misses[0.0] < 0.003 and 0.007 < misses[0.1] < 0.02, misses


def test_the_wall_blocks_the_straight_route_and_the_expert_bows_to_a_side_drawn_per_demo():
    conditions = to_world(np.random.default_rng(5).random((12, 2)))
    wall = get_task("stack_wall")
    sides = demonstrators(Difficulty(), np.arange(12)).side
    assert set(sides) == {-1.0, 1.0}  # even odds, per demonstration
    np.testing.assert_array_equal(sides, demonstrators(Difficulty(), np.arange(12)).side)
    *_, success, _, _ = rollout_expert(
        TabletopEnv(wall, 12), conditions, np.zeros(12), np.arange(12)
    )
    assert success.mean() >= 11 / 12
    straight = dataclasses.replace(wall, detour=0.0)
    *_, success, _, final = rollout_expert(
        TabletopEnv(straight, 12), conditions, np.zeros(12), np.arange(12)
    )
    assert not success.any()
    assert (final[:, 1] < 0.24).all()  # held up before the wall (y = 0.24)
    # A task without a detour keeps its routes: the side is drawn, and multiplies zero.
    assert get_task("stack").detour == 0.0


def test_averaging_repeats_that_passed_the_wall_on_opposite_sides_runs_into_it():
    """The obstacle mechanism: an anchor's repeats go round either side, and a learner that
    averages them (knn at a bandwidth above the reset jitter) takes the straight route between,
    while the nearest demonstration alone (bandwidth 0) goes round."""
    anchors = to_world(np.array([[0.3, 0.3], [0.7, 0.6]]))
    demos = collect("stack_wall", np.repeat(anchors, 4, axis=0), 0.5, 7)
    found = {}
    for b in (0.0, 0.06):
        spec = TrialSpec(task="stack_wall", N=8, K=2, policy={"kind": "knn", "bandwidth": b})
        (policy, _), episodes = _knn(spec, demos)
        # Where each demonstration carried the object past the wall's line (y = 0.24): each
        # anchor's repeats went round both sides of it (x = 0.52).
        x, y = retrieval_layout(spec).object_pos[:2]
        passed = [float(o[(o[:, y] > 0.24).nonzero()[0, 0], x]) for o, _ in episodes]
        sides = np.sign(np.array(passed) - 0.52).reshape(2, 4)
        assert (sides.min(axis=1) < 0).all() and (sides.max(axis=1) > 0).all()
        env = TabletopEnv("stack_wall", len(anchors))
        found[b] = rollout_policy(env, policy_of_all(policy, len(anchors)), anchors, 8)
    assert found[0.0].all() and not found[0.06].any()
