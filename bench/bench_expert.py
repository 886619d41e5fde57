"""Expert success per task and sigma over conditions drawn uniformly across P (first attempt
only, no recollection): the sim issue's >= 98 % (sigma = 0) and >= 90 % (default sigma) check."""

from __future__ import annotations

import argparse

import numpy as np

from bench.common import write
from core.stats import wilson_interval
from core.workspace import to_world
from sim.dataset import collect
from sim.tasks import TASK_NAMES
from workers.cohort import pick_device


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--conditions", type=int, default=256)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    args = ap.parse_args()
    device = pick_device()
    p = to_world(np.random.default_rng(0).random((args.conditions, 2)))
    rows = []
    print(f"{'task':<6} {'sigma':>5} {'success':>8} {'95% CI':>16}")
    for task in TASK_NAMES:
        for sigma in args.sigmas:
            ok = collect(task, p, sigma, seed=0, device=device, max_attempts=1).success
            lo, hi = wilson_interval(int(ok.sum()), len(ok))
            rows.append(
                {
                    "task": task,
                    "sigma": sigma,
                    "n": len(ok),
                    "success": float(ok.mean()),
                    "ci": [lo, hi],
                }
            )
            print(f"{task:<6} {sigma:>5.2f} {ok.mean():>8.3f} {f'[{lo:.3f}, {hi:.3f}]':>16}")
    print(f"wrote {write('expert', device, {'rows': rows})}")


if __name__ == "__main__":
    main()
