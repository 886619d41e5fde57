"""The `episode_s` a task should have (sim.tasks.Task): about 1.3 times the expert's slowest
successful demonstration at the default noise, measured where demonstrations are slowest, at
the corners of the workspace P.

    python -m bench.episode_s TASK [--demos 16] [--device cpu]

Every corner of P in (x, y) at yaw 0 (where d = 2 trials put the object) and at either end of
the yaw range (d = 3) gets --demos demonstrations at TrialSpec's default sigma, each with a seed
of its own, in an episode long enough that no success is cut short. Their lengths are counted
in control steps at the env's control rate.
"""

from __future__ import annotations

import argparse
import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from core.workspace import X_RANGE, Y_RANGE, YAW_RANGE
from sim.dataset import rollout_expert
from sim.env import TabletopEnv
from sim.tasks import TASKS, Task, get_task
from workers.spec import TrialSpec

MARGIN = 1.3
"""episode_s over the slowest successful demonstration: a policy as slow as it still fits."""
PROBE_S = 40.0
"""Episode length (s) of the measurement: longer than any shipped task's expert needs by 3x."""
SIGMA = TrialSpec.model_fields["sigma"].default
"""The expert noise a trial gets when its sweep sets none."""


def corners() -> np.ndarray:
    """(12, 3) conditions: the four (x, y) corners of P, each at yaw 0 and at the yaw range's
    ends."""
    yaws = (YAW_RANGE[0], 0.0, YAW_RANGE[1])
    return np.array(list(itertools.product(X_RANGE, Y_RANGE, yaws)))


@dataclass(frozen=True)
class Measurement:
    task: str
    demos: int
    failed: int
    """Demonstrations that did not succeed within PROBE_S."""
    slowest_steps: int
    """The slowest successful demonstration's length, in control steps."""
    control_hz: float

    @property
    def slowest_s(self) -> float:
        return self.slowest_steps / self.control_hz

    @property
    def episode_s(self) -> float:
        """MARGIN times the slowest, rounded up to a whole second."""
        return float(math.ceil(MARGIN * self.slowest_s))


def measure(task: str | Task, demos: int = 16, device: str = "cpu") -> Measurement:
    """The expert's demonstrations at every corner (`corners`), `demos` each at sigma SIGMA."""
    task = get_task(task) if isinstance(task, str) else task
    conditions = np.repeat(corners(), demos, axis=0)
    env = TabletopEnv(replace(task, episode_s=PROBE_S), len(conditions), device=device)
    seeds = np.arange(len(conditions))
    _, _, lengths, success, _, _ = rollout_expert(env, conditions, SIGMA, seeds)
    if not success.any():
        raise RuntimeError(
            f"task {task.name!r}: no demonstration succeeded in {PROBE_S} s; check its target "
            "and tolerances with sim.dataset.collect at sigma 0"
        )
    return Measurement(task.name, len(conditions), int((~success).sum()),
                       int(lengths[success].max()), env.control_hz)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("task", choices=TASKS)
    ap.add_argument("--demos", type=int, default=16, help="demonstrations per corner")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    m = measure(args.task, args.demos, args.device)
    print(
        f"{m.task}: slowest successful demonstration {m.slowest_s:.2f} s "
        f"({m.slowest_steps} steps at {m.control_hz:g} Hz) of {m.demos} at the corners of P, "
        f"sigma {SIGMA}"
    )
    if m.failed:
        print(f"{m.failed} of {m.demos} did not succeed in {PROBE_S:g} s (not counted)")
    print(f"episode_s={m.episode_s}")


if __name__ == "__main__":
    main()
