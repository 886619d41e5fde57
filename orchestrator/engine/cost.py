"""What a cohort costs in seconds: the work of its trials (workers.cost) priced per unit, by
rates measured on each kind of device and recalibrated from the trials a store already holds.

A cohort collects and evaluates every member's episodes in one batch and trains its members in
lockstep for its longest member's steps, so

    seconds = OVERHEAD + sum_trials (collect * r_collect + eval * r_eval)
              + max_steps * (STEP_FLOOR + sum_trials r_train)

with the rates r per cost class (policy kind and observation mode, workers.cost.cost_class):
linear in the work, which overstates a large GPU cohort (batching is sublinear there) and so
errs on the side of cohorts that end early.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping, Sequence

from workers.cost import PHASES, cost_class, trial_work
from workers.spec import TrialSpec

TARGET_S = {"cuda": 90.0, "cpu": 900.0}
"""Default cohort target (seconds) per device type: a GPU cohort ends inside two minutes with a
margin (a job of a few minutes keeps its work, a stopped driver loses at most that much);
on a CPU the target is loose, so the 4-trial capacity still decides, as before the model."""
OVERHEAD = {"cuda": 5.0, "cpu": 2.0}
"""Seconds a cohort spends whatever its size (model build, graph captures, transfers)."""
STEP_FLOOR = {"cuda": 1e-3, "cpu": 0.0}
"""Seconds of one training step whatever the ensemble's size: on a GPU, a captured step's
replay; on a CPU every member's step is its own work."""
RATES: dict[str, dict[str, dict[str, float]]] = {
    # One H100 at 55c628f (bench/results/h100_55c628f: the anchor-count sweep's 59-trial
    # cohorts, the mechanism map's knn cohorts, the pixel sweep's state trials). knn decoded on
    # the host then (8x the flow policy's evaluation); it decodes on the GPU since, so this rate
    # overstates it and its cohorts end early until a sweep's own trials recalibrate it.
    "cuda": {
        "flow/state": {"collect": 1e-5, "train": 8e-5, "eval": 2.4e-6},
        "knn/state": {"collect": 3.6e-5, "train": 0.0, "eval": 1.9e-5},
    },
    # The 2-core CPU (bench/results/cpu_edd77cd/mechanisms_cpu, cpu_cc5f303/pixels_cpu).
    "cpu": {
        "flow/state": {"collect": 1.8e-3, "train": 1.6e-2, "eval": 2.7e-4},
        "knn/state": {"collect": 1.4e-3, "train": 0.0, "eval": 2.4e-4},
        # The diffusion U-Net at its default size: a batch-256 step measured at 0.30 s on one
        # core (0.21 s a member in an ensemble of 3), the flow MLP's about 0.02 s; evaluation
        # 1.5x the flow policy's (bench/results/learn_diffusion_cpu.json beside
        # learn_flow_cpu.json). Collection is the simulator's, as for flow.
        "diffusion/state": {"collect": 1.8e-3, "train": 0.3, "eval": 4.2e-4},
        # ACT's transformer at its default size: a batch-256 step about 10x the flow MLP's on
        # one core (0.09 s against 0.010 alone, 0.12 s a member against 0.010 in an ensemble
        # of 3), so 10x flow's rate. A chunk decodes in one pass, no slower than the flow's ten
        # Euler steps (0.03 s against 0.04 s for 3 x 64 worlds): evaluation is the simulator's.
        "act/state": {"collect": 1.8e-3, "train": 0.16, "eval": 2.7e-4},
    },
}
"""Seconds per unit of work (workers.cost.trial_work) per device type, cost class and phase."""
PIXEL_FACTOR = {"collect": 3.0, "train": 26.0, "eval": 4.0}
"""An rgb class's rates against its state twin's where neither is measured: rendering and the
CNN, as the CPU pixel table measured them (cpu_cc5f303)."""
MIN_SAMPLES = 3
"""Finished trials of a class and phase before their median rate replaces the default."""


def device_type(device: str) -> str:
    return "cuda" if device.startswith("cuda") else "cpu"


TEMPORAL_EVAL_FACTOR = 8.0
"""A temporal-ensembling class's evaluation rate against its open-loop twin's where it is not
measured: it decodes every control step instead of every eighth (eval.actions_per_chunk's
default), so at most 8x when decoding is all an evaluation step costs; an upper bound, so its
first cohorts end early until its own trials recalibrate it."""


def default_rate(device: str, cls: str, phase: str) -> float:
    """The measured rate of a class, else its state twin's scaled by PIXEL_FACTOR (and by
    TEMPORAL_EVAL_FACTOR for evaluation under temporal ensembling), else the flow policy's (with
    a Fourier policy priced as the plain one)."""
    table = RATES[device_type(device)]
    kind, mode = cls.split("/")
    if cls in table:
        return table[cls][phase]
    base = table.get(f"{kind.split('+')[0]}/state", table["flow/state"])
    temporal = TEMPORAL_EVAL_FACTOR if "+temporal" in kind and phase == "eval" else 1.0
    return base[phase] * (PIXEL_FACTOR[phase] if mode != "state" else 1.0) * temporal


def calibrate(
    finished: Iterable[tuple[TrialSpec, Mapping[str, float]]], device: str
) -> dict[tuple[str, str], float]:
    """(class, phase) -> seconds per unit, the median over finished trials of each one's share
    of its cohort's phase time (time.<phase>_s / time.cohort_size) per unit of its own work."""
    samples: dict[tuple[str, str], list[float]] = {}
    for spec, metrics in finished:
        m = metrics.get("time.cohort_size")
        if not m:
            continue
        work = trial_work(spec, device)
        seconds = {
            "collect": metrics.get("time.collect_s", 0.0),
            "train": metrics.get("time.stage1_s", 0.0) + metrics.get("time.stage2_s", 0.0),
            "eval": metrics.get("time.eval_s", 0.0),
        }
        for phase in PHASES:
            if work[phase] > 0 and seconds[phase] > 0:
                key = (cost_class(spec), phase)
                samples.setdefault(key, []).append(seconds[phase] / (m * work[phase]))
    return {k: statistics.median(v) for k, v in samples.items() if len(v) >= MIN_SAMPLES}


class CostModel:
    """Estimated seconds of a cohort on one device; rates from `calibrate` override the
    defaults class by class."""

    def __init__(self, device: str, rates: Mapping[tuple[str, str], float] | None = None):
        self.device, self.rates = device, dict(rates or {})
        self._work: dict[str, dict[str, float]] = {}

    def rate(self, cls: str, phase: str) -> float:
        return self.rates.get((cls, phase), default_rate(self.device, cls, phase))

    def work(self, spec: TrialSpec) -> dict[str, float]:
        if spec.trial_id not in self._work:
            self._work[spec.trial_id] = trial_work(spec, self.device)
        return self._work[spec.trial_id]

    def seconds(self, cohort: Sequence[TrialSpec]) -> float:
        dev = device_type(self.device)
        total, steps, per_step = OVERHEAD[dev], 0.0, STEP_FLOOR[dev]
        for spec in cohort:
            w, cls = self.work(spec), cost_class(spec)
            total += w["collect"] * self.rate(cls, "collect") + w["eval"] * self.rate(cls, "eval")
            steps = max(steps, w["train"])
            per_step += self.rate(cls, "train")
        return total + steps * per_step
