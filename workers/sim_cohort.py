"""The simulated trial, run as a cohort on one device (docs/architecture.md: one trial, batching).

All trials of a cohort share one batched collection per stage, one stacked ensemble per
training stage and one batched evaluation. Every random stream is derived from the trial's own
data id (TrialSpec.data_id: its id, or its state twin's for a pixel trial), so a trial's
demonstrations and metrics do not depend on which trials share its cohort.
`naive=True` runs the same steps for one trial with one world at a time (the baseline).
"""

from __future__ import annotations

import hashlib
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from core import graphs
from core.methods import choose_boundary
from core.regions import REGION_KEYS
from core.stats import wilson_interval
from core.workspace import to_unit, to_world
from policies import (
    Ensemble,
    FlowPolicy,
    LoraSpec,
    PolicyConfig,
    deviation,
    expansion_sampler,
    matmul_precision,
    save_checkpoint,
    train_ensemble,
)
from policies.kinds import policy_kind
from policies.knn import RetrievalPolicy
from sim.dataset import Demos
from sim.env import OBS_DIM, TabletopEnv
from sim.evaluate import region_conditions, rollout_policy
from sim.tasks import get_task
from workers.allocate import Allocation, allocate
from workers.keys import base_key, cohort_key, needs_base
from workers.observation import (
    cameras,
    input_columns,
)
from workers.pretrain import load_or_train_base
from workers.recipe import (
    all_episodes,
    collect_demos,
    dataset,
    episodes,
    perception,
    policy_config,
    seed,
    stage_config,
    success_rate,
)
from workers.retrieval import fit_retrieval
from workers.spec import TrialResult, TrialSpec

CPU_EPISODES, GPU_EPISODES = 16, 200
"""Evaluation episodes per region when the spec leaves it open."""
CURVE_POINTS = 200
"""Training curves are thinned to this many points for tracking."""


def _interval_metrics(key: str, s: np.ndarray) -> dict[str, float]:
    lo, hi = wilson_interval(int(s.sum()), len(s))
    return {key: float(s.mean()), f"{key}_lo": lo, f"{key}_hi": hi}


def _evaluate(
    specs, ensemble: Ensemble, train_conditions, n: int, device: str, max_worlds
) -> list[dict]:
    """S@1..S@3 and S_train of every member in one batch of len(specs) * 4 * n episodes:
    n per region, and n cycling through the trial's own training conditions (unit, (n_i, d))."""
    d = specs[0].d
    conds = np.concatenate(
        [
            c
            for s, train in zip(specs, train_conditions, strict=True)
            for c in (
                *(region_conditions(r, n, d, seed(s.data_id, "eval", r)) for r in (1, 2, 3)),
                to_world(train[np.arange(n) % len(train)]),
            )
        ]
    )
    m, per = len(specs), 4 * n
    # Perception noise is drawn per evaluation episode, from the trial's id and the episode.
    ids = [s.data_id for s in specs]  # a content hash: once per trial, not once per episode
    seeds = np.array([seed(i, "eval-perception", j) for i in ids for j in range(per)])
    noise = perception(specs, [per] * m)
    size = min(len(conds), max_worlds or len(conds))
    seen = specs[0].observation
    env = TabletopEnv(
        specs[0].task, size, device=device, success_radius=specs[0].eval.success_radius,
        calibration_yaw=specs[0].difficulty.calibration_yaw, **cameras(seen),
    )  # fmt: skip
    cfg = ensemble.cfg
    columns = input_columns(seen, OBS_DIM, cfg.vision.pixels if cfg.vision else 0).to(env.device)
    success = np.zeros(len(conds), bool)
    # Worlds are grouped trial by trial: a full batch reshapes to (M, per, D), so each member
    # decodes only its own worlds; the naive path has one trial, whatever its batch size.
    assert size == len(conds) or m == 1
    # Every batch has `size` worlds, so one decoder (and on CUDA one captured graph) serves all.
    decode = ensemble.chunk_sampler()
    for start in range(0, len(conds), size):
        gen = torch.Generator(device=ensemble.device).manual_seed(
            seed("policy-noise", start // size)
        )
        rows = np.arange(start, start + size) % len(conds)

        def policy(obs, gen=gen):
            inputs = obs[:, columns].to(ensemble.device).reshape(m, -1, cfg.input_dim)
            chunks = decode(inputs, generator=gen)
            return chunks.reshape(len(obs), *chunks.shape[2:]).to(obs.device)

        ok = rollout_policy(
            env, policy, conds[rows], specs[0].eval.actions_per_chunk, seeds=seeds[rows],
            temporal_ensemble=specs[0].eval.temporal_ensemble,
            **{key: std[rows] for key, std in noise.items()},
        )  # fmt: skip
        success[rows] = ok
    out = []
    for i, train in enumerate(train_conditions):
        mine = success[i * per : (i + 1) * per].reshape(4, n)
        metrics = {}
        for r, key in enumerate(REGION_KEYS):
            metrics.update(_interval_metrics(key, mine[r]))
        lo, hi = wilson_interval(int(mine[:3].sum()), 3 * n)
        metrics.update(
            S_mean=float(np.mean([metrics[k] for k in REGION_KEYS])), S_mean_lo=lo, S_mean_hi=hi
        )
        metrics.update(_interval_metrics("S_train", mine[3]))
        # The field's failures against distance from the data: the pilot fit's input
        # (analysis.locality), over the episodes S_mean counts.
        field_points = to_unit(conds[i * per : i * per + 3 * n])
        metrics.update(locality(field_points, 1.0 - mine[:3].ravel(), train, "field"))
        out.append(metrics)
    return out


def _gate(metrics: dict[str, float], expert: float, tolerance: float) -> dict[str, float]:
    """The credibility gate: a policy that trails the expert on its own training conditions by
    more than `tolerance` is under-trained, whatever its held-out success says."""
    flag = metrics["S_train"] < expert - tolerance
    return {"expert_train": expert, "under_trained": float(flag)}


def _thin(curve: torch.Tensor) -> list[float]:
    idx = np.unique(np.linspace(0, len(curve) - 1, min(CURVE_POINTS, len(curve))).astype(int))
    return [float(curve[i]) for i in idx]


@dataclass
class Trial:
    """One trial as it moves through the stages: each stage fills its fields in."""

    spec: TrialSpec
    alloc: Allocation
    anchor_demos: Demos | None = None
    policy: FlowPolicy | RetrievalPolicy | None = None
    """The Stage-1 policy, then the final one."""
    probes: Demos | None = None
    picked: np.ndarray | None = None
    """Indices of the mined boundary probes."""
    boundary_demos: Demos | None = None
    locality: dict[str, float] = field(default_factory=dict)
    """Teacher-forced error against distance to the training conditions (`locality`)."""
    fitted: dict[str, float] = field(default_factory=dict)
    """What the policy's fit chose (knn: the bandwidth it uses), logged with the metrics."""
    curves: dict[str, list[float]] = field(default_factory=dict)
    artifacts: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def training_conditions(self) -> np.ndarray:
        """(n, d) the distinct nominal Stage-1 conditions, unit coordinates."""
        return np.unique(self.alloc.anchor_conditions, axis=0)


def start_trials(specs: Sequence[TrialSpec]) -> list[Trial]:
    """Allocates every trial; anchors and repeats become its first artifacts."""
    trials = []
    for s in specs:
        alloc = allocate(s, np.random.default_rng(seed(s.data_id, "allocate")))
        # Artifacts are in unit coordinates, like the surrogate's, so one map drawer serves both.
        trials.append(
            Trial(s, alloc, artifacts={"anchors": alloc.anchors, "repeats": alloc.repeats})
        )
    return trials


def collect_stage1(trials: Sequence[Trial], device: str, max_worlds: int | None) -> None:
    specs = [t.spec for t in trials]
    found = collect_demos(
        specs, [t.alloc.anchor_conditions for t in trials], "anchor", device, max_worlds
    )
    for t, demos in zip(trials, found, strict=True):
        t.anchor_demos = demos


def train_stage1(trials: Sequence[Trial], cfg: PolicyConfig, device: str) -> None:
    """Every trial's Stage-1 policy on its anchor demonstrations, by its policy kind (one kind
    per cohort: the kind is part of the cohort key)."""
    _fitting(trials).stage1(trials, cfg, device)


def fit_retrieval_stage1(trials: Sequence[Trial], cfg: PolicyConfig, device: str) -> None:
    """Every trial's retrieval policy over its own anchor demonstrations (nothing trains)."""
    for t in trials:
        episodes = all_episodes([t.anchor_demos], t.spec.observation)
        t.policy, b = fit_retrieval(t.spec, cfg, episodes, device)
        t.fitted["knn_bandwidth"] = b


def train_flow_stage1(trials: Sequence[Trial], cfg: PolicyConfig, device: str) -> None:
    """Every trial's flow-matching policy on its anchor demonstrations, as one ensemble: from scratch,
    or, when the spec has a pretrained base (workers.pretrain), every weight fine-tuned from it,
    its normalisers kept. pretrain is part of the cohort key: all of a cohort's trials or none
    have a base, though trials of other noise or difficulty have other bases."""
    data = [dataset([t.anchor_demos], cfg.horizon, t.spec.observation) for t in trials]
    tcs = [stage_config(t.spec, 1, len(ds)) for t, ds in zip(trials, data, strict=True)]
    seeds = [seed(t.spec.data_id, "stage1") for t in trials]
    init = None
    if needs_base(trials[0].spec):
        specs = {base_key(t.spec): t.spec for t in trials}
        bases = {key: load_or_train_base(s, device)[0] for key, s in specs.items()}
        init = Ensemble.stack([bases[base_key(t.spec)] for t in trials])
    res = train_ensemble(cfg, tcs, data, seeds, init=init, trainable="all", device=device)
    for m, t in enumerate(trials):
        t.policy = res.ensemble.member(m)
        t.curves["stage1_loss"] = _thin(res.losses[m])


def collect_probes(trials: Sequence[Trial], device: str, max_worlds: int | None) -> None:
    specs = [t.spec for t in trials]
    found = collect_demos(
        specs, [t.alloc.probe_conditions for t in trials], "probe", device, max_worlds
    )
    for t, demos in zip(trials, found, strict=True):
        t.probes = demos


def mine_boundary(trials: Sequence[Trial]) -> None:
    """Teacher-forced e(p) of every probe under the trial's Stage-1 policy, then its k mined
    boundary probes and the expansion conditions drawn around them."""
    found = _deviations(trials, [t.probes for t in trials])
    for t, e in zip(trials, found, strict=True):
        s, e = t.spec, e.cpu().numpy()
        # The trial's mining stream, under the name the random rule's draws come from (another
        # name would change every randomly mined trial's results).
        mining = np.random.default_rng(seed(s.data_id, "random-k"))
        t.picked = choose_boundary(s.method_record.mining, e, t.alloc.probe_conditions, s.k, mining)
        centres = t.alloc.probe_conditions[t.picked]
        expansion = (
            expansion_sampler(centres, s.N_bd, s.radius, np.zeros(s.d), np.ones(s.d), seed(s.data_id, "expand"))
            if s.N_bd else np.zeros((0, s.d))
        )  # fmt: skip
        t.artifacts.update(
            probe_points=t.alloc.probe_conditions, deviation=e, boundary=centres,
            expansion_points=expansion,
        )  # fmt: skip
        t.locality = locality(t.alloc.probe_conditions, e, t.training_conditions)


def locality(
    points: np.ndarray, e: np.ndarray, train: np.ndarray, name: str = "locality"
) -> dict[str, float]:
    """How an error grows away from the data: the least-squares line
    e(p) = {name}_e0 + {name}_slope * dist(p), dist the distance (unit coordinates) from point p
    (points (M, d), e (M,)) to the nearest distinct training condition (train (n, d)). `locality`:
    the Stage-1 policy's teacher-forced error at the probes; `field`: the final policy's
    failures (1 - success) over the evaluation episodes."""
    dist = np.linalg.norm(points[:, None, :] - train[None, :, :], axis=-1).min(axis=1)
    # dist_ss, the slope's weight in the pilot's pooled slope (analysis.locality).
    out = {
        f"{name}_dist_mean": float(dist.mean()), f"{name}_e_mean": float(np.mean(e)),
        f"{name}_dist_ss": float(((dist - dist.mean()) ** 2).sum()),
    }  # fmt: skip
    if len(e) < 2 or np.ptp(dist) == 0:
        return {**out, f"{name}_e0": float(np.mean(e))}  # no spread of distances: no slope
    slope, e0 = np.polyfit(dist, e, 1)
    return {**out, f"{name}_e0": float(e0), f"{name}_slope": float(slope)}


def _deviations(trials: Sequence[Trial], demos: Sequence[Demos]) -> list[torch.Tensor]:
    """Teacher-forced e(p) of each trial's `demos` under its current policy (policies.scoring's
    definition, the same for both policy kinds): one (n_i,) tensor per trial."""
    eps = [episodes(d, t.spec.observation) for t, d in zip(trials, demos, strict=True)]
    return _fitting(trials).deviation(_stack(trials), eps)


def memorisation(
    trials: Sequence[Trial], device: str, max_worlds: int | None
) -> list[dict[str, float]]:
    """How much more closely each final policy follows its own demonstrations than new ones
    (eval.heldout_demos of them, at uniform conditions): teacher-forced e on as many of its
    Stage-1 demonstrations (e_train) and on the held-out ones (e_heldout), and the index
    1 - e_train / e_heldout (0: no closer to its own data; 1: reproduces it exactly). A local
    learner memorises (each demonstration's own offsets come back); a global one averages them.
    Empty for trials that ask for none."""
    out: list[dict[str, float]] = [{} for _ in trials]
    asked = [i for i, t in enumerate(trials) if t.spec.eval.heldout_demos]
    if not asked:
        return out
    group = [trials[i] for i in asked]
    conds = [
        np.random.default_rng(seed(t.spec.data_id, "heldout")).random((t.spec.eval.heldout_demos, t.spec.d))
        for t in group
    ]  # fmt: skip
    heldout = collect_demos([t.spec for t in group], conds, "heldout", device, max_worlds)
    own = [
        t.anchor_demos.subset(np.arange(min(len(c), len(t.anchor_demos))))
        for t, c in zip(group, conds, strict=True)
    ]
    for i, e_own, e_new in zip(
        asked, _deviations(group, own), _deviations(group, heldout), strict=True
    ):
        e_train, e_heldout = float(e_own.mean()), float(e_new.mean())
        out[i] = {
            "e_train": e_train, "e_heldout": e_heldout,
            "memorisation": 1.0 - e_train / e_heldout if e_heldout > 0 else float("nan"),
        }  # fmt: skip
    return out


def collect_boundary(trials: Sequence[Trial], device: str, max_worlds: int | None) -> None:
    specs = [t.spec for t in trials]
    points = [t.artifacts["expansion_points"] for t in trials]
    for t, demos in zip(
        trials, collect_demos(specs, points, "boundary", device, max_worlds), strict=True
    ):
        t.boundary_demos = demos


def _stage2_demos(t: Trial) -> list[Demos | None]:
    """The mined probes and their expansion demos, and with replay the anchor demonstrations:
    a residual fitted to the boundary alone moves the whole policy (a low-rank update of every
    layer is global), and without the anchors in its data nothing holds it there."""
    boundary = [t.probes.subset(t.picked), t.boundary_demos]
    return [t.anchor_demos, *boundary] if t.spec.train.stage2_replay else boundary


def train_stage2(trials: Sequence[Trial], cfg: PolicyConfig, device: str) -> None:
    """Stage 2 on the mined probes and their expansion demos, by the cohort's policy kind."""
    _fitting(trials).stage2(trials, cfg, device)


def fit_retrieval_stage2(trials: Sequence[Trial], cfg: PolicyConfig, device: str) -> None:
    """A retrieval policy's memory becomes the anchor, mined and expansion demonstrations
    (replay or not: a memory without the anchors would forget them)."""
    for t in trials:
        demos = [t.anchor_demos, t.probes.subset(t.picked), t.boundary_demos]
        t.policy, b = fit_retrieval(t.spec, cfg, all_episodes(demos, t.spec.observation), device)
        t.fitted["knn_bandwidth_stage2"] = b


def train_flow_stage2(trials: Sequence[Trial], cfg: PolicyConfig, device: str) -> None:
    """LoRA residuals on the frozen Stage-1 policies, or full fine-tunes, one ensemble per kind
    of Stage 2, on `_stage2_demos`."""
    seen = trials[0].spec.observation
    adapted = seen.pixels and seen.stage2_encoder == "adapted"
    for stage2, trainable in (("lora", "lora+encoder" if adapted else "lora"), ("full", "all")):
        group = [t for t in trials if t.spec.method_record.stage2 == stage2]
        if not group:
            continue
        data = [dataset(_stage2_demos(t), cfg.horizon, seen) for t in group]
        tcs = [stage_config(t.spec, 2, len(ds)) for t, ds in zip(group, data, strict=True)]
        first = group[0].spec.lora
        res = train_ensemble(
            cfg, tcs, data, [seed(t.spec.data_id, "stage2") for t in group],
            init=Ensemble.stack([t.policy for t in group]), trainable=trainable,
            lora=LoraSpec(first.rank, first.alpha) if stage2 == "lora" else None,
            device=device,
        )  # fmt: skip
        for m, t in enumerate(group):
            t.policy = res.ensemble.member(m)
            t.curves["stage2_loss"] = _thin(res.losses[m])


def evaluate_trials(
    trials: Sequence[Trial], n: int, device: str, max_worlds: int | None,
    policies: Sequence[Ensemble] | None = None,
) -> list[dict[str, float]]:  # fmt: skip
    """S@1..S@3, S_train and the credibility gate of every trial, n episodes each; policies
    whose members share a LoRA spec are evaluated as one ensemble. `policies` (one ensemble per
    LoRA spec, in first-appearance order) replaces the trials' own, e.g. decoded otherwise."""
    out: list[dict[str, float]] = [{} for _ in trials]
    experts = expert_reference(trials, n, device, max_worlds)
    by_lora: dict = {}
    for i, t in enumerate(trials):
        by_lora.setdefault(t.policy.lora, []).append(i)
    for j, idx in enumerate(by_lora.values()):
        group = [trials[i] for i in idx]
        ens = policies[j] if policies else _stack(group)
        found = _evaluate(
            [t.spec for t in group], ens, [t.training_conditions for t in group], n, device,
            max_worlds,
        )  # fmt: skip
        for i, t, metrics in zip(idx, group, found, strict=True):
            out[i] = {**metrics, **_gate(metrics, experts[i], t.spec.eval.gate_tolerance)}
    return out


def _stack(trials: Sequence[Trial]) -> Ensemble | RetrievalPolicy:
    """One batched policy of the trials' policies (of one kind: a cohort holds one)."""
    return _fitting(trials).stack([t.policy for t in trials])


@dataclass(frozen=True)
class Fitting:
    """How a cohort's trials fit and score a policy kind (policies.kinds): one record per kind,
    asked by every site that differs by kind."""

    stage1: Callable[[Sequence[Trial], PolicyConfig, str], None]
    stage2: Callable[[Sequence[Trial], PolicyConfig, str], None]
    stack: Callable[[Sequence], Ensemble | RetrievalPolicy]
    """One batched policy of several trials' policies."""
    deviation: Callable[[Ensemble | RetrievalPolicy, list], list[torch.Tensor]]
    """Teacher-forced e(p) of every member's episodes (policies.scoring's definition)."""


NETWORK = Fitting(
    train_flow_stage1, train_flow_stage2, Ensemble.stack,
    lambda ens, eps: deviation(ens, eps, seed=0),
)  # fmt: skip
"""A stacked network's fitting (policies.Ensemble and its subclasses): the network is the
config's (policies.networks.ensemble_class), so the flow MLP and every stacked module (the
diffusion U-Net, ACT's transformer) train, stack and score alike; a module's Stage 2 is the
full fine-tune (its kind takes no LoRA methods)."""

FITTINGS: dict[str, Fitting] = {
    "flow": NETWORK,
    "knn": Fitting(
        fit_retrieval_stage1, fit_retrieval_stage2, RetrievalPolicy.stack,
        RetrievalPolicy.deviation,
    ),
}  # fmt: skip
"""The fitting of every policy kind whose record names no module, by its name in
policies.kinds.POLICY_KINDS; a kind that names one is a stacked network (NETWORK)."""


def fitting(kind: str) -> Fitting:
    """How a cohort of policy kind `kind` fits and scores its policies."""
    return NETWORK if policy_kind(kind).module else FITTINGS[kind]


def _fitting(trials: Sequence[Trial]) -> Fitting:
    return fitting(trials[0].spec.policy.kind)


def _perceived(spec: TrialSpec) -> bool:
    return bool(spec.difficulty.obs_noise or spec.difficulty.obs_jitter)


def expert_reference(
    trials: Sequence[Trial], n: int, device: str, max_worlds: int | None
) -> list[float]:
    """The expert's success per attempt on each trial's training conditions, the credibility
    gate's reference, at the tolerance episodes are scored at. Without perception noise, that of
    the anchor demonstrations (`_scored_rate`). With it, the
    privileged expert would set a bar no policy that sees the noise can reach, so it is the
    first-attempt success of an expert that reads the object as observed, over the n episodes
    that S_train cycles through, each with its own perception noise."""
    out = [_scored_rate(t.anchor_demos, t.spec) for t in trials]
    seen = [i for i, t in enumerate(trials) if _perceived(t.spec)]
    if seen:
        conds = [trials[i].training_conditions for i in seen]
        found = collect_demos(
            [trials[i].spec for i in seen], [c[np.arange(n) % len(c)] for c in conds],
            "expert-reference", device, max_worlds, frames=False, max_attempts=1, perceives=True,
            success_radius=trials[seen[0]].spec.eval.success_radius,
        )  # fmt: skip
        for i, demos in zip(seen, found, strict=True):
            out[i] = float(demos.success.mean())
    return out


def episodes_per_region(spec: TrialSpec, device: str) -> int:
    return spec.eval.episodes_per_region or (
        GPU_EPISODES if device.startswith("cuda") else CPU_EPISODES
    )


def _scored_rate(demos: Demos, spec: TrialSpec) -> float:
    """The expert's success per attempt at the scoring tolerance (eval.success_radius): the
    accepted demonstrations whose object ended that close to the target, over the collections
    they took. A scoring tolerance wider than the acceptance one counts a rejected attempt as a
    failure even where it would have scored, so it is a lower bound there."""
    if spec.eval.success_radius is None:
        return success_rate(demos.attempts)
    target = np.asarray(get_task(spec.task).target)
    near = np.linalg.norm(demos.final[:, :2] - target, axis=1) < spec.eval.success_radius
    return float((near & demos.success).sum() / demos.attempts.sum())


def trial_demos(t: Trial) -> list[tuple[str, Demos]]:
    """The trial's demonstrations by stage (anchor, probe, boundary), as collected: its whole
    budget N, the probes that were not mined included."""
    parts = (("anchor", t.anchor_demos), ("probe", t.probes), ("boundary", t.boundary_demos))
    return [(stage, d) for stage, d in parts if d is not None]


DIGEST_CHARS = 16
"""Hex characters of a demonstrations digest (MLflow stores a dataset's digest in 36)."""


def describe_demos(stages: Sequence[tuple[str, Demos]]) -> dict:
    """digest: a hash of every episode's observations, actions and frames up to its length and
    of each demonstration's conditions and outcome, so padding never changes it (the same spec
    and seed give the same digest wherever the trial's cohort put it); profile: what the
    dashboard shows of the data."""
    h = hashlib.sha256()
    for stage, d in stages:
        h.update(stage.encode())
        for whole in (d.lengths, d.conditions, d.placed, d.success, d.attempts):
            h.update(np.ascontiguousarray(whole).tobytes())
        for i, n in enumerate(d.lengths):
            h.update(d.obs[i, :n].tobytes() + d.actions[i, :n].tobytes())
            if d.images is not None:
                h.update(d.images[i, :n].tobytes())
    first = stages[0][1]
    profile = {
        "demonstrations": sum(len(d) for _, d in stages),
        **{stage: len(d) for stage, d in stages},
        "steps": int(sum(d.lengths.sum() for _, d in stages)),
        "attempts": int(sum(d.attempts.sum() for _, d in stages)),
        "cameras": list(first.meta.get("cameras", [])) if first.images is not None else [],
    }
    return {"digest": h.hexdigest()[:DIGEST_CHARS], "profile": profile}


def policy_bytes(policy: FlowPolicy | RetrievalPolicy) -> bytes:
    """A network policy's checkpoint (policies.save_checkpoint); b"" for retrieval, whose
    memory is its demonstrations."""
    if not isinstance(policy, FlowPolicy):
        return b""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "policy.safetensors"
        save_checkpoint(path, policy)
        return path.read_bytes()


def _demo_stats(t: Trial) -> dict[str, float]:
    attempts = np.concatenate([d.attempts for _, d in trial_demos(t)])
    return {"demo_attempts": float(attempts.sum()), "expert_success": success_rate(attempts)}


PHASE_LISTENERS: list[Callable[[str, float, float], None]] = []
"""Called as listener(phase, start, end) after each phase visit, times from time.time()
(bench.profile_cohort lines GPU samples up with phases this way)."""


class _Phases:
    """Wall seconds per phase, summed over the phase's visits."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        start, t0 = time.time(), time.perf_counter()
        yield
        self.seconds[f"{name}_s"] += time.perf_counter() - t0
        for listener in PHASE_LISTENERS:
            listener(name, start, time.time())


def _run_group(specs: list[TrialSpec], device: str, naive: bool) -> list[TrialResult]:
    """collect -> Stage 1 -> (probes -> e(p) -> boundary -> Stage 2) -> evaluate."""
    phase = _Phases()
    max_worlds = 1 if naive else None
    cfg = policy_config(specs[0])
    trials = start_trials(specs)
    with phase("collect"):
        collect_stage1(trials, device, max_worlds)
    with phase("stage1"):
        train_stage1(trials, cfg, device)
    two = [t for t in trials if t.spec.has_stage2]
    if two:
        with phase("collect"):
            collect_probes(two, device, max_worlds)
        with phase("deviation"):
            mine_boundary(two)
        with phase("collect"):
            collect_boundary(two, device, max_worlds)
        with phase("stage2"):
            train_stage2(two, cfg, device)
    n = episodes_per_region(specs[0], device)
    with phase("eval"):
        metrics = evaluate_trials(trials, n, device, max_worlds)
        for m, extra in zip(metrics, memorisation(trials, device, max_worlds), strict=True):
            m.update(extra)
    return [
        TrialResult(
            spec=t.spec,
            metrics={**m, **_demo_stats(t), **t.locality, **t.fitted},
            device=device,
            episodes_per_region=n,
            curves=t.curves,
            timings={**phase.seconds, "cohort_size": float(len(specs))},
            artifacts=t.artifacts,
            demos=describe_demos(trial_demos(t)),
            checkpoint=policy_bytes(t.policy),
        )  # fmt: skip
        for t, m in zip(trials, metrics, strict=True)
    ]


def run_sim_cohort(
    specs: list[TrialSpec], device: str = "cpu", naive: bool = False
) -> list[TrialResult]:
    """Runs every sim trial (grouped by task and shared settings) and returns results in order."""
    torch.manual_seed(0)
    if device == "cpu":
        # One Ray task per CPU: more torch threads than that only contend for the same cores.
        torch.set_num_threads(1)
    groups: dict = defaultdict(list)
    for i, s in enumerate(specs):
        groups[cohort_key(s) if not naive else i].append(i)
    results: list[TrialResult | None] = [None] * len(specs)
    replayed = ("on" if graphs.CUDA_GRAPH else "off") if device.startswith("cuda") else ""
    for idx in groups.values():
        with matmul_precision(specs[idx[0]].train.matmul, device) as precision:
            group = _run_group([specs[i] for i in idx], device, naive)
        for i, r in zip(idx, group):
            results[i] = replace(r, matmul=precision, graphs=replayed)
    return results
