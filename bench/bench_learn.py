"""Learning curves: success against Stage-1 epochs and budget N, for diverse and K = 6 anchor
data, per task and decoding, with the credibility gate's training-condition success beside it.

    python -m bench.bench_learn      # CPU-sized: stack, N = 50, epochs 25..200, 48 episodes
    python -m bench.bench_learn --tasks stack place push --N 50 100 150   # the GPU default
    python -m bench.bench_learn --policy diffusion --N 24 --data diverse   # another policy kind
    python -m bench.bench_learn --policy act --N 24 --data diverse --noise-scales 0   # one pass

The table ends with the recipe its curves give (`recipe_epochs`): the smallest Stage-1 length at
which every curve is within the credibility gate's tolerance of its plateau and passes the gate,
at that length and every longer one measured; the CPU bases' stage1_epochs is set by it
(bench/README.md: learning curves).

Every (N, data, epochs) of one task is a member of one stacked ensemble, each on its own
schedule (a cosine over its own length, so a short run is a finished run, not a truncated long
one), trained once through the worker's own stages and then evaluated under every
--noise-scales decoding (the same weights, decoded from noise of that std). Writes
bench/results/<--name, learn>_<cpu|gpu>.json and .png and prints the table.
"""

from __future__ import annotations

import argparse
import os
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from bench.common import RESULTS, write  # noqa: E402
from orchestrator.engine.bases import get_base  # noqa: E402
from policies import Ensemble, matmul_precision  # noqa: E402
from workers.cohort import pick_device  # noqa: E402
from workers.recipe import policy_config  # noqa: E402
from workers.settings import EvalSettings  # noqa: E402
from workers.sim_cohort import (  # noqa: E402
    collect_stage1,
    evaluate_trials,
    start_trials,
    train_stage1,
)
from workers.spec import TrialSpec  # noqa: E402

DATA = {"diverse": {"method": "diverse", "K": 0}, "K6": {"method": "anchor", "K": 6}}
"""The two Stage-1 datasets: every demo at its own condition, or six center_rect anchors."""


def _spec(task: str, N: int, data: str, epochs: float, args, seed: int) -> TrialSpec:
    fields = get_base("franka_stack")
    fields.update(task=task, N=N, seed=seed, layout="center_rect", **DATA[data])
    fields["train"] = {"stage1_epochs": epochs, "min_steps": args.min_steps}
    fields["policy"] = {"kind": args.policy}
    fields["eval"] = {"episodes_per_region": args.episodes}
    return TrialSpec(**fields)


def run_task(task: str, args, device: str) -> list[dict]:
    """One task's curves: one collection, one ensemble, one evaluation per decoding."""
    keys = [(N, data, e, seed) for N in args.N for data in args.data for e in args.epochs
            for seed in range(args.seeds)]  # fmt: skip
    specs = [_spec(task, N, data, e, args, seed) for N, data, e, seed in keys]
    trials = start_trials(specs)
    cfg = policy_config(specs[0])
    t0 = time.perf_counter()
    collect_stage1(trials, device, None)
    t1 = time.perf_counter()
    with matmul_precision(specs[0].train.matmul, device):
        train_stage1(trials, cfg, device)
    t2 = time.perf_counter()
    ens = Ensemble.stack([t.policy for t in trials])
    rows = []
    for scale in args.noise_scales:
        t3 = time.perf_counter()
        found = evaluate_trials(
            trials, args.episodes, device, None, policies=[ens.decoded(noise_scale=scale)]
        )
        eval_s = time.perf_counter() - t3
        for (N, data, e, seed), t, m in zip(keys, trials, found, strict=True):
            loss = t.curves["stage1_loss"]
            rows.append(
                {"task": task, "N": N, "data": data, "epochs": e, "seed": seed,
                 "noise_scale": scale, "windows": int(t.anchor_demos.lengths.sum()),
                 "final_loss": sum(loss[-10:]) / len(loss[-10:]),
                 "collect_s": t1 - t0, "train_s": t2 - t1, "eval_s": eval_s, **m}
            )  # fmt: skip
            print(
                f"{task:<6} {N:>4} {data:<8} {e:>6g} {scale:>5.2f} {m['S_1']:>6.3f} "
                f"{m['S_2']:>6.3f} {m['S_3']:>6.3f} {m['S_mean']:>7.3f} {m['S_train']:>7.3f} "
                f"{m['expert_train']:>7.3f} {'flag' if m['under_trained'] else '':>5}",
                flush=True,
            )
    return rows


def recipe_epochs(rows: list[dict], tolerance: float = EvalSettings().gate_tolerance) -> float:
    """The smallest measured Stage-1 epochs at which every curve (task, N, data, decoding) has
    S_mean within `tolerance` of its plateau (its best S_mean) and is not under-trained, there
    and at every longer length measured: past it, more training buys nothing the gate could
    tell from noise. The longest length measured when no shorter one qualifies."""
    curves: dict[tuple, list[dict]] = {}
    for r in rows:
        curves.setdefault((r["task"], r["N"], r["data"], r["noise_scale"]), []).append(r)
    needed = 0.0
    for curve in curves.values():
        curve.sort(key=lambda r: r["epochs"])
        plateau = max(r["S_mean"] for r in curve)
        good = [r["S_mean"] >= plateau - tolerance and not r["under_trained"] for r in curve]
        # The first length from which every longer one is good too.
        first = next(i for i in range(len(curve)) if all(good[i:]) or i == len(curve) - 1)
        needed = max(needed, curve[first]["epochs"])
    return needed


def plot(rows: list[dict], path) -> None:
    """S_mean (solid) and S_train (dashed) against epochs; a panel per (task, N), a colour per
    (data, decoding)."""
    panels = sorted({(r["task"], r["N"]) for r in rows})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.6), squeeze=False)
    for ax, (task, N) in zip(axes[0], panels, strict=True):
        mine = [r for r in rows if (r["task"], r["N"]) == (task, N)]
        for data, scale in sorted({(r["data"], r["noise_scale"]) for r in mine}):
            line = sorted((r for r in mine if (r["data"], r["noise_scale"]) == (data, scale)),
                          key=lambda r: r["epochs"])  # fmt: skip
            x = [r["epochs"] for r in line]
            (h,) = ax.plot(
                x, [r["S_mean"] for r in line], marker="o", label=f"{data}, noise {scale:g}"
            )
            ax.plot(x, [r["S_train"] for r in line], ls="--", color=h.get_color())
        ax.set(xscale="log", ylim=(0, 1.02), xlabel="Stage-1 epochs", title=f"{task}, N = {N}")
        # The lengths measured as plain integers, not powers of ten.
        ticks = sorted({r["epochs"] for r in mine})
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.minorticks_off()
        ax.set_ylabel("S_mean (solid), S_train (dashed)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    device = pick_device()
    gpu = device.startswith("cuda")
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--tasks", nargs="+", default=["stack", "place", "push"] if gpu else ["stack"])
    ap.add_argument("--N", type=int, nargs="+", default=[50, 100, 150] if gpu else [50])
    ap.add_argument("--data", nargs="+", choices=sorted(DATA), default=["diverse", "K6"])
    ap.add_argument("--epochs", type=float, nargs="+",
                    default=[25, 50, 100, 200, 400, 800] if gpu else [25, 50, 100, 200])  # fmt: skip
    ap.add_argument("--noise-scales", type=float, nargs="+", default=[0.0, 0.3, 1.0])
    ap.add_argument("--episodes", type=int, default=200 if gpu else 48, help="per region")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--policy", default="flow", help="a policy kind that trains (policies.kinds)")
    ap.add_argument("--name", default="learn", help="results file stem: <name>_<cpu|gpu>.json")
    ap.add_argument(
        "--min-steps",
        type=int,
        default=50,
        help="the stages' step floor (low, so short runs stay short)",
    )
    args = ap.parse_args()
    if not gpu:
        # One process on the whole machine: every core trains (a sweep gives each Ray task one).
        torch.set_num_threads(os.cpu_count() or 1)
    print(f"{'task':<6} {'N':>4} {'data':<8} {'epochs':>6} {'noise':>5} {'S@1':>6} {'S@2':>6} "
          f"{'S@3':>6} {'S_mean':>7} {'S_train':>7} {'expert':>7} {'gate':>5}")  # fmt: skip
    rows = [r for task in args.tasks for r in run_task(task, args, device)]
    kind = "gpu" if gpu else "cpu"
    plot(rows, RESULTS / f"{args.name}_{kind}.png")
    # Per decoding: a sweep evaluates under one (decode.noise_scale, 0 by default).
    recipe = {
        scale: recipe_epochs([r for r in rows if r["noise_scale"] == scale])
        for scale in args.noise_scales
    }
    for scale, epochs in recipe.items():
        print(f"recipe at noise {scale:g}: stage1_epochs {epochs:g} (every curve within the "
              "gate's tolerance of its plateau and credible from there on)")  # fmt: skip
    out = {"args": vars(args), "rows": rows, "recipe_epochs": recipe}
    print(f"wrote {write(args.name, device, out)}")


if __name__ == "__main__":
    main()
