"""Expert success per task, sigma and difficulty over conditions drawn uniformly across P (first
attempt only, no recollection): >= 98 % at sigma = 0 and >= 90 % at the default sigma, and the
operator-noise difficulties leave it >= 95 % (sim.expert's Difficulty; perception noise does
not reach the expert, which reads the true state)."""

from __future__ import annotations

import argparse

import numpy as np

from bench.common import write
from core.stats import wilson_interval
from core.workspace import to_world
from sim.dataset import collect
from sim.expert import Difficulty
from sim.tasks import TASKS
from workers.cohort import pick_device

DIFFICULTIES = {
    "plain": Difficulty(),
    "operators_1cm": Difficulty(operator_noise=0.01, operators=4),
    "operators_2cm": Difficulty(operator_noise=0.02, operators=4),
    "two_modes": Difficulty(modes=2, mode_separation=0.08),
    "pauses": Difficulty(pause_prob=0.5),
    "human_team": Difficulty(
        modes=2, mode_separation=0.08, operator_noise=0.01, operators=4, pause_prob=0.3
    ),
}
"""Named difficulties the table covers, each at --difficulty-sigma."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--conditions", type=int, default=256)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    ap.add_argument("--difficulties", nargs="+", default=list(DIFFICULTIES), choices=DIFFICULTIES)
    ap.add_argument("--difficulty-sigma", type=float, default=0.5)
    args = ap.parse_args()
    device = pick_device()
    p = to_world(np.random.default_rng(0).random((args.conditions, 2)))
    cases = [(s, "plain") for s in args.sigmas]
    cases += [(args.difficulty_sigma, d) for d in args.difficulties if d != "plain"]
    rows = []
    print(f"{'task':<6} {'sigma':>5} {'difficulty':<14} {'success':>8} {'95% CI':>16}")
    for task in TASKS:
        for sigma, name in cases:
            ok = collect(
                task, p, sigma, seed=0, device=device, max_attempts=1,
                difficulty=DIFFICULTIES[name],
            ).success  # fmt: skip
            lo, hi = wilson_interval(int(ok.sum()), len(ok))
            rows.append(
                {"task": task, "sigma": sigma, "difficulty": name, "n": len(ok),
                 "success": float(ok.mean()), "ci": [lo, hi]}
            )  # fmt: skip
            ci = f"[{lo:.3f}, {hi:.3f}]"
            print(f"{task:<6} {sigma:>5.2f} {name:<14} {ok.mean():>8.3f} {ci:>16}")
    print(f"wrote {write('expert', device, {'rows': rows})}")


if __name__ == "__main__":
    main()
