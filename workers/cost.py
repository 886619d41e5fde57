"""How much work one trial is, phase by phase, in the units the engine's cost model prices:
control steps simulated while collecting and while evaluating, and optimizer steps trained.
Torch-free: the driver cuts cohorts with it before any worker starts."""

from __future__ import annotations

from policies.config import steps_for_epochs
from policies.kinds import policy_kind
from sim.tasks import get_task
from workers.spec import TrialSpec

CONTROL_HZ = 20.0
"""Control steps per simulated second (sim.env's default)."""
DEMO_SHARE = 1 / 1.3
"""A demonstration's length as a share of its episode: episodes last about 1.3x the expert's
slowest successful demonstration (sim.tasks), so a window count from it is a fair estimate."""
PHASES = ("collect", "train", "eval")


def episodes_per_region(spec: TrialSpec, device: str) -> int:
    """The spec's evaluation episodes per region, or the device's default (200 on a GPU, 16 on
    a CPU, as workers.sim_cohort takes it)."""
    if spec.eval.episodes_per_region is not None:
        return spec.eval.episodes_per_region
    return 200 if device.startswith("cuda") else 16


def cost_class(spec: TrialSpec) -> str:
    """Trials whose units cost alike: the policy kind (Fourier features and temporal ensembling
    apart: it decodes every control step of evaluation) and what it sees."""
    kind = spec.policy.kind + ("+fourier" if spec.policy.fourier_scale else "")
    kind += "+temporal" if spec.eval.temporal_ensemble is not None else ""
    return f"{kind}/{spec.observation.mode}"


def trial_work(spec: TrialSpec, device: str) -> dict[str, float]:
    """{'collect': control steps of its demonstrations, 'train': optimizer steps of its stages
    (0 for a policy that does not train), 'eval': control steps of its evaluation episodes (3
    regions and its training conditions)}; episodes counted at full length, demonstrations at
    DEMO_SHARE of it."""
    if spec.kind != "sim":  # the analytic surrogate: milliseconds, whatever its size
        return dict.fromkeys(PHASES, 0.0)
    steps = get_task(spec.task).episode_s * CONTROL_HZ
    demos = spec.N + spec.eval.heldout_demos
    train = 0.0
    if policy_kind(spec.policy.kind).trains:
        t = spec.train
        stages = [(spec.N_A, t.stage1_epochs, t.stage1_steps)]
        if spec.N > spec.N_A:  # Stage 2: the boundary's demonstrations, and replayed anchors
            n = spec.N if t.stage2_replay else spec.N - spec.N_A
            stages.append((n, t.stage2_epochs, t.stage2_steps))
        for n, epochs, fixed in stages:
            windows = max(1, round(n * steps * DEMO_SHARE))
            train += fixed or steps_for_epochs(epochs, windows, t.batch_size, t.min_steps)
    return {
        "collect": demos * steps * DEMO_SHARE,
        "train": train,
        "eval": 4 * episodes_per_region(spec, device) * steps,
    }


def logs_model(spec: TrialSpec) -> bool:
    """Whether the trial logs a trained policy beside its artifacts (a sim trial of a kind that
    trains: its checkpoint is most of what it writes to disk)."""
    return spec.kind == "sim" and policy_kind(spec.policy.kind).trains
