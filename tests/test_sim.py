"""sim/: model, both physics backends, IK, tasks, expert, datasets, evaluation, bad input."""

import mujoco
import numpy as np
import pytest
import torch

from core.layouts import LAYOUTS, fill_distance, layout
from core.regions import REGION_FRACTIONS, region_bounds, sample_region
from core.stats import wilson_interval
from core.workspace import extent, to_unit, to_world
from sim.dataset import Demos, collect, rollout_expert
from sim.env import ACTION_DIM, OBS_DIM, OBS_LAYOUT, ControlStep, TabletopEnv, make_model
from sim.evaluate import evaluate
from sim.expert import ScriptedExpert
from sim.tasks import TASKS, get_task

CENTRE = np.array([[0.55, 0.0]])


def _grid_conditions(n: int, d: int = 2, seed: int = 0) -> np.ndarray:
    return to_world(np.random.default_rng(seed).random((n, d)))


def test_model_compiles_and_tcp_matches_fact_sheet():
    mjm = make_model(get_task("stack"))
    d = mujoco.MjData(mjm)
    mujoco.mj_resetDataKeyframe(mjm, d, mjm.key("home").id)
    mujoco.mj_forward(mjm, d)
    np.testing.assert_allclose(d.site("tcp").xpos, [0.5545, 0.0, 0.5211], atol=0.01)
    assert mjm.opt.timestep == 0.005
    assert mjm.nu == 8 and mjm.neq == 1


@pytest.mark.parametrize("task", list(TASKS))
def test_every_task_resets_and_steps_in_mujoco_warp(task):
    env = TabletopEnv(task, 2, backend="warp")
    obs = env.reset(np.repeat(CENTRE, 2, axis=0))
    assert obs.shape == (2, OBS_DIM) and torch.isfinite(obs).all()
    result = env.step(torch.zeros(2, ACTION_DIM))
    assert result.obs.shape == (2, OBS_DIM)
    assert not result.success.any() and not result.done.any()
    np.testing.assert_allclose(env.object_pos[:, :2].numpy(), np.repeat(CENTRE, 2, 0), atol=1e-3)


def test_warp_matches_c_mujoco_for_one_world():
    """One world stepped k times in MuJoCo Warp and in C MuJoCo agrees."""
    mjm = make_model(get_task("stack"))
    env = TabletopEnv("stack", 1, backend="warp")
    env.reset(CENTRE)
    d = mujoco.MjData(mjm)
    d.qpos[:] = env.physics.qpos[0].numpy()
    d.ctrl[:] = env.physics.ctrl[0].numpy()
    d.ctrl[2] += 0.2
    env.physics.ctrl[0, 2] += 0.2
    for _ in range(5):
        env.physics.step()
        mujoco.mj_step(mjm, d, nstep=env.physics.substeps)
    np.testing.assert_allclose(env.physics.qpos[0].numpy(), d.qpos, atol=2e-3)


def test_backends_agree_on_a_recorded_expert_trajectory():
    trajs = {}
    for backend in ("warp", "mujoco"):
        env = TabletopEnv("stack", 1, backend=backend)
        env.reset(CENTRE)
        expert = ScriptedExpert(env, 0.0, 0)
        tcp = []
        for _ in range(30):
            env.step(expert.act())
            tcp.append(env.tcp_pos[0].numpy().copy())
        trajs[backend] = np.array(tcp)
    np.testing.assert_allclose(trajs["warp"], trajs["mujoco"], atol=5e-3)


def test_only_dropped_contacts_or_rows_count_as_overflow():
    """A solver that stops at its iteration cap is less converged, not wrong: no error. A world
    that ran out of contact or constraint room is: the error names the sizes to raise."""
    import mujoco_warp as mjw

    env = TabletopEnv("stack", 2, backend="warp")
    flags = env.physics.overflow_flags
    flags[0] = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
    env.check()
    flags[1] = int(mjw.OverflowType.NEFC)
    with pytest.raises(RuntimeError, match=r"in 1 world\(s\): raise NCONMAX/NJMAX"):
        env.check()


def test_identical_worlds_give_identical_results():
    env = TabletopEnv("stack", 3, backend="warp")
    env.reset(np.repeat(CENTRE, 3, axis=0))
    expert = ScriptedExpert(env, 0.0, 0)
    for _ in range(10):
        env.step(expert.act())
    q = env.physics.qpos.numpy()
    assert np.array_equal(q[0], q[1]) and np.array_equal(q[1], q[2])


def test_ik_reaches_targets_across_the_workspace():
    targets = _grid_conditions(8)
    env = TabletopEnv("stack", 8)
    env.reset(np.repeat(CENTRE, 8, axis=0))
    goal = torch.as_tensor(np.c_[targets, np.full(8, 0.08)], dtype=torch.float32)
    for _ in range(80):
        delta = goal - env.tcp_pos_des
        step = delta * (0.0125 / delta.norm(dim=1, keepdim=True).clamp_min(1e-9)).clamp(max=1.0)
        env.step(torch.cat([step, torch.zeros(8, 4)], dim=1))
    assert (env.tcp_pos - goal).norm(dim=1).max() < 0.005


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("sigma, threshold", [(0.0, 0.98), (0.5, 0.90)])
def test_expert_success(task, sigma, threshold):
    demos = collect(task, _grid_conditions(48, seed=1), sigma, seed=3, max_attempts=1)
    assert demos.success.mean() >= threshold, demos.success.mean()


def test_failed_demos_are_recollected_and_counted():
    demos = collect("push", _grid_conditions(32, seed=1), 1.0, seed=3, max_attempts=3)
    first = collect("push", _grid_conditions(32, seed=1), 1.0, seed=3, max_attempts=1)
    assert (first.attempts == 1).all() and not first.success.all()
    assert demos.success.mean() > first.success.mean()
    assert demos.attempts.max() > 1 and (demos.attempts[~first.success] > 1).all()


def test_collection_is_deterministic_and_batch_independent(tmp_path):
    p = _grid_conditions(4)
    a = collect("stack", p, 0.5, seed=7)
    b = collect("stack", p, 0.5, seed=7)
    assert np.array_equal(a.obs, b.obs) and np.array_equal(a.placed, b.placed)
    c = collect("stack", p, 0.5, seed=8)
    assert not np.array_equal(a.actions, c.actions)
    # Episode 2 alone (same seed, same index among that seed's episodes) gives the same demo.
    seeds = np.array([7, 9, 7, 9])
    both = collect("stack", p, 0.5, seed=seeds)
    alone = collect("stack", p[[1, 3]], 0.5, seed=np.array([9, 9]))
    assert np.array_equal(both.subset([1, 3]).actions, alone.actions)
    a.save(tmp_path / "demos.npz")
    loaded = Demos.load(tmp_path / "demos.npz")
    for key in ("obs", "actions", "lengths", "conditions", "placed", "success", "attempts"):
        assert np.array_equal(getattr(loaded, key), getattr(a, key))
    assert loaded.meta == a.meta
    raw = np.load(tmp_path / "demos.npz")
    assert raw["obs"].shape == (4, a.obs.shape[1], OBS_DIM)


def test_reset_jitter_moves_repeated_conditions():
    demos = collect("stack", np.repeat(CENTRE, 4, axis=0), 1.0, seed=0)
    assert len(np.unique(demos.placed.round(6), axis=0)) == 4
    assert np.abs(demos.placed - CENTRE).max() < 0.03
    exact = collect("stack", np.repeat(CENTRE, 2, axis=0), 0.0, seed=0)
    assert np.array_equal(exact.placed, exact.conditions)


def test_partial_reset_touches_only_the_named_worlds():
    env = TabletopEnv("stack", 2)
    env.reset(np.repeat(CENTRE, 2, axis=0))
    expert = ScriptedExpert(env, 0.0, 0)
    for _ in range(5):
        env.step(expert.act())
    before = env.physics.qpos[0].clone()
    env.reset(np.array([[0.5, 0.1]]), world_ids=[1])
    assert torch.equal(env.physics.qpos[0], before)
    np.testing.assert_allclose(env.object_pos[1, :2].numpy(), [0.5, 0.1], atol=1e-6)
    assert env.steps[1] == 0 and env.steps[0] == 5


def _inside(u: np.ndarray, i: int) -> np.ndarray:
    lo, hi = region_bounds(i, u.shape[-1])
    return ((u >= lo) & (u <= hi)).all(axis=-1)


def test_regions_have_exact_areas_and_nest():
    for d in (1, 2, 3):
        for i, frac in zip((1, 2, 3), REGION_FRACTIONS):
            lo, hi = region_bounds(i, d)
            assert np.prod(hi - lo) == pytest.approx(frac, rel=1e-12)
        u = sample_region(1, 500, d, np.random.default_rng(0))
        assert _inside(u, 1).all() and _inside(u, 2).all() and _inside(u, 3).all()
    u = sample_region(3, 4000, 2, np.random.default_rng(0))
    assert 0.4 < _inside(u, 2).mean() / 1.0 < 0.7


@pytest.mark.parametrize("name", LAYOUTS)
@pytest.mark.parametrize("d", (1, 2, 3))
def test_layouts_give_k_distinct_points_inside_p(name, d):
    for K in (1, 2, 3, 6, 12):
        u = layout(name, K, d)
        assert u.shape == (K, d)
        assert len(np.unique(u.round(9), axis=0)) == K
        assert (u >= 0).all() and (u <= 1).all()
        p = to_world(u)
        lo, hi = extent(d)
        assert ((p >= lo) & (p <= hi)).all()
        np.testing.assert_allclose(to_unit(p), u, atol=1e-12)


@pytest.mark.parametrize("name", ("center_rect", "top_left"))
@pytest.mark.parametrize("d", (2, 3))
@pytest.mark.parametrize("K", (2, 3))
def test_few_grid_anchors_span_both_axes(name, K, d):
    """Two anchors sit on a diagonal and three on a triangle: no layout of K >= 2 leaves the
    policy a single x or a single y to learn from."""
    u = layout(name, K, d)
    assert len(np.unique(u[:, 0])) >= 2 and len(np.unique(u[:, 1])) >= 2
    # Symmetric about the box centre, as the larger grids are.
    lo, hi = u[:, :2].min(0), u[:, :2].max(0)
    np.testing.assert_allclose(u[:, :2].mean(0)[0], (lo + hi)[0] / 2)


def test_spread_minimises_fill_distance_better_than_corner_clusters():
    assert fill_distance(layout("spread", 6, 2)) < fill_distance(layout("center_rect", 6, 2))
    assert fill_distance(layout("spread", 6, 2)) < fill_distance(layout("top_left", 6, 2))
    single = np.array([[0.5, 0.5]])
    assert fill_distance(single) == pytest.approx(np.sqrt(0.5), abs=0.02)


def test_evaluate_reports_rate_and_wilson_interval():
    def still(obs):
        return torch.zeros(len(obs), 4, 7)

    res = evaluate(still, "stack", region=1, n_episodes=3, seed=0)
    assert res.success.shape == (3,) and res.rate == 0.0
    assert res.ci == pytest.approx(wilson_interval(0, 3))
    lo, hi = wilson_interval(5, 10)
    assert lo < 0.5 < hi and wilson_interval(10, 10)[1] == 1.0


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda env: env.reset(np.array([[0.9, 0.0], [0.5, 0.0]])), "conditions"),
        (lambda env: env.reset(np.zeros((2, 5))), "conditions"),
        (lambda env: env.reset(np.array([[1, 0], [1, 0]])), "conditions"),
        (lambda env: env.reset(np.array([[np.nan, 0.0], [0.5, 0.0]])), "conditions"),
        (lambda env: env.step(torch.full((2, 7), float("nan"))), "actions"),
        (lambda env: env.step(torch.zeros(2, 6)), "actions"),
        (lambda env: env.step(torch.zeros(2, 7, dtype=torch.int64)), "actions"),
    ],
)
def test_bad_env_input_names_the_field(call, field):
    env = TabletopEnv("stack", 2)
    env.reset(np.repeat(CENTRE, 2, axis=0))
    with pytest.raises(ValueError, match=field):
        call(env)


def test_deferred_reads_report_a_nan_action_at_the_next_sync_point():
    """With sync_every = 4 (as on CUDA) a NaN action is latched on the device and raised at the
    first read, the 4th step, or by the end-of-rollout check; the error clears once raised."""
    env = TabletopEnv("stack", 2, backend="warp", sync_every=4)
    env.reset(np.repeat(CENTRE, 2, axis=0))
    done = torch.ones(2, dtype=torch.bool)
    env.step(torch.full((2, 7), float("nan")))
    assert not any(env.finished(done, t) for t in range(3))
    with pytest.raises(ValueError, match="actions: contains NaN"):
        env.finished(done, 3)
    assert env.finished(done, 7)
    env.step(torch.full((2, 7), float("inf")))
    with pytest.raises(ValueError, match="actions: contains NaN or inf"):
        env.check()
    with pytest.raises(ValueError, match="sync_every"):
        TabletopEnv("stack", 1, sync_every=0)


def test_reading_the_device_less_often_changes_no_demonstration():
    """Every world succeeds early; reading every 8 steps steps them on past the last success
    (more env steps), yet the recorded demonstrations are the same."""
    placed = _grid_conditions(3, seed=4)
    envs = [TabletopEnv("stack", 3, sync_every=n) for n in (1, 8)]
    runs = [rollout_expert(env, placed, np.full(3, 0.5), np.arange(3)) for env in envs]
    assert runs[0][3].all() and int(envs[1].steps[0]) > int(envs[0].steps[0])
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


def _state(*objs) -> dict[str, torch.Tensor]:
    return {
        f"{type(o).__name__}.{k}": v
        for o in objs
        for k, v in vars(o).items()
        if isinstance(v, torch.Tensor)
    }


@pytest.mark.parametrize("task", list(TASKS))
def test_the_control_step_keeps_its_state_in_place(task):
    """A CUDA graph replays the addresses it captured, so a control step must update the env's
    and the expert's state in place: every state tensor keeps its storage over a rollout while
    its values move (the expert's phases advance), and the step equals env.step."""
    placed = _grid_conditions(4, seed=1)
    envs = [TabletopEnv(task, 4, sync_every=8) for _ in range(2)]
    experts = []
    for env in envs:
        env.reset(placed)
        experts.append(ScriptedExpert(env, 0.5, np.arange(4)))
    state = _state(envs[0], experts[0])
    before = {k: (v.data_ptr(), v.clone()) for k, v in state.items()}
    step = ControlStep(envs[0], experts[0].act)
    for _ in range(40):
        a, r = step()
        ref = envs[1].step(experts[1].act())
        torch.testing.assert_close(r.obs, ref.obs, rtol=0, atol=0)
    assert not step.captured
    after = _state(envs[0], experts[0])
    assert after.keys() == state.keys()
    assert all(after[k].data_ptr() == ptr for k, (ptr, _) in before.items())
    moved = {k for k, (_, v) in before.items() if not torch.equal(after[k], v)}
    assert {"ScriptedExpert.phase", "ScriptedExpert.t", "TabletopEnv.q_cmd"} <= moved
    assert int(experts[0].t) == 40


def test_bad_registry_input_names_the_field():
    with pytest.raises(ValueError, match="task: unknown task 'fly'; use one of stack"):
        TabletopEnv("fly", 1)
    with pytest.raises(ValueError, match="layout: unknown layout 'ring'"):
        layout("ring", 3, 2)
    with pytest.raises(ValueError, match="K: a layout needs K >= 1"):
        layout("spread", 0, 2)
    with pytest.raises(ValueError, match="sigma"):
        collect("stack", CENTRE, -1.0, seed=0)
    with pytest.raises(ValueError, match="backend"):
        TabletopEnv("stack", 1, backend="bullet")


@pytest.mark.parametrize("task", list(TASKS))
def test_expert_handles_yaw_conditions(task):
    """d = 3: the object starts turned; the expert turns the jaw to it (or the push to its face)."""
    p = _grid_conditions(32, d=3, seed=2)
    demos = collect(task, p, 0.0, seed=0, max_attempts=1)
    assert demos.success.mean() >= 0.95
    assert demos.conditions.shape == (32, 3)


def _reported_object(obs: torch.Tensor) -> torch.Tensor:
    names = [name for name, _ in OBS_LAYOUT]
    start = sum(size for _, size in OBS_LAYOUT[: names.index("object_pos")])
    return obs[:, start : start + 3]


def test_perception_noise_moves_only_the_reported_object_pose():
    """A per-episode offset and a per-step jitter, each world's from its own seed: the same
    seed gives the same noise in any batch; the true pose and the rest of the observation stay."""
    env = TabletopEnv("stack", 3)
    quiet = env.reset(np.repeat(CENTRE, 3, axis=0))
    obs = env.reset(np.repeat(CENTRE, 3, axis=0), obs_noise=0.01, seeds=[4, 5, 4])
    reported, true = _reported_object(obs), env.object_pos
    offset = (reported - true).norm(dim=1)
    assert (offset > 1e-4).all() and (offset < 0.06).all()
    assert not torch.equal(reported[0], reported[1]) and torch.equal(reported[0], reported[2])
    rest = torch.ones(obs.shape[1], dtype=torch.bool)
    rest[_reported_object(torch.arange(obs.shape[1])[None])[0]] = False
    assert torch.equal(obs[:, rest], quiet[:, rest])
    np.testing.assert_allclose(true[:, :2].numpy(), np.repeat(CENTRE, 3, axis=0), atol=1e-6)
    alone = TabletopEnv("stack", 1)
    single = alone.reset(CENTRE, obs_noise=0.01, seeds=[5])
    assert torch.equal(_reported_object(single)[0], reported[1])
    # Jitter: the reported pose moves from step to step while the object rests.
    env.reset(np.repeat(CENTRE, 3, axis=0), obs_jitter=0.01, seeds=[1, 2, 3])
    first = _reported_object(env.observe()).clone()
    env.step(np.zeros((3, 7), np.float32))
    second = _reported_object(env.step(np.zeros((3, 7), np.float32)).obs)
    assert ((second - first).norm(dim=1) > 1e-3).all()
    assert (env.object_pos - true).norm(dim=1).max() < 2e-3


def test_finished_worlds_are_not_stepped_and_the_others_step_as_before():
    """MujocoPhysics.step(finished): a world whose outcome is latched keeps its state, and every
    other world steps exactly as it would in a full step."""
    envs = [TabletopEnv("stack", 3, backend="mujoco") for _ in range(2)]
    for env in envs:
        env.reset(np.repeat(CENTRE, 3, axis=0))
        env.physics.ctrl[:, 2] += 0.2
    frozen = envs[1].physics.qpos[1].clone()
    envs[0].physics.step()
    envs[1].physics.step(torch.tensor([False, True, False]))
    assert torch.equal(envs[1].physics.qpos[1], frozen)
    assert not torch.equal(envs[0].physics.qpos[1], frozen)
    for i in (0, 2):
        assert torch.equal(envs[1].physics.qpos[i], envs[0].physics.qpos[i])
