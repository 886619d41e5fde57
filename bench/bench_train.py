"""Training throughput: one policy, and ensembles of M policies trained as one stacked model.

    python -m bench.bench_train            # M in {1, 8, 32, 64, 128}
    python -m bench.bench_train --quick    # M in {1, 8, 32}, fewer steps (a CPU smoke run)
    python -m bench.bench_train --image-size 64   # pixel policies: two 64x64 cameras each

Each ensemble row times `train_ensemble` with M members (own synthetic dataset and seed each).
The sequential column is the one-by-one baseline, `train` called per member: it is measured on
`--sequential-members` members and scaled to M (training time does not depend on the member's
data), which the JSON records. On CUDA the run is Stage 1's default optimizer run (STAGE1: 4,000
steps at batch 256; a trial sizes its steps by epochs), each step replayed as a CUDA graph in `--matmul` precision; at M = 64 (else the largest
M) it adds a row in the other precision and, with --eager, one launched kernel by kernel, all
in the same run. On a CPU every M runs in fp32 and, where the CPU has bf16 dot-product
instructions, in bf16 (train.matmul bf16; what `auto` picks there) beside it. Every row also gives the matmul rate training reaches (about 3x the forward
pass's matmul FLOP per sample) beside the batched-GEMM roofline: the rate torch's bmm reaches on
the ensemble's own weight shapes at the row's M and batch on the same machine.
Writes bench/results/train_cpu.json or train_gpu.json (train_pixels_* with --image-size).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict
from typing import get_args

import torch

from bench.common import device_info, write
from policies import (
    STAGE1,
    ChunkDataset,
    Ensemble,
    PolicyConfig,
    TrainConfig,
    VisionSpec,
    matmul_precision,
    train,
    train_ensemble,
    training,
)
from policies.model import MatmulPrecision, native_bf16, resolve

COMPARE_M = 64
"""The ensemble size of the goal (64 members >= 20x one by one), where the variants are timed."""


def _datasets(cfg: PolicyConfig, members: int, windows: int) -> list[ChunkDataset]:
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(windows, cfg.obs_dim, generator=gen)
    if cfg.vision:
        pixels = torch.randint(0, 256, (windows, cfg.vision.pixels), generator=gen)
        obs = torch.cat([obs, pixels.float()], dim=1)
    act = torch.randn(windows, cfg.horizon, cfg.action_dim, generator=gen)
    # Distinct sizes, as in a real cohort; the tensors are shared to keep memory small.
    return [ChunkDataset(obs[: windows - m % 7], act[: windows - m % 7]) for m in range(members)]


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()  # both training paths end by copying the losses to the CPU: a sync point on a GPU
    return time.perf_counter() - start


def _row(
    cfg, tc, members: int, windows: int, sequential: int, device: str, graph: bool, matmul: str
) -> dict:
    training.CUDA_GRAPH = graph
    datasets = _datasets(cfg, members, windows)
    seeds = list(range(members))
    with matmul_precision(matmul, device):
        ens_s = _timed(lambda: train_ensemble(cfg, tc, datasets, seeds, device=device))
        n_seq = min(members, sequential)
        one_s = sum(
            _timed(lambda m=m: train(cfg, tc, datasets[m], m, device=device)) for m in range(n_seq)
        )
    one_s /= n_seq
    samples = tc.steps * tc.batch_size
    roof = _roofline(cfg, members, tc.batch_size, device, matmul)
    rate = members * samples / ens_s
    return {
        "members": members,
        "cuda_graph": graph,
        "matmul": matmul,
        "ensemble_s": ens_s,
        "ensemble_samples_per_s": members * samples / ens_s,
        "sequential_s": one_s * members,
        "sequential_measured_members": n_seq,
        "sequential_samples_per_s": samples / one_s,
        "speedup": one_s * members / ens_s,
        # Training's matmul work per sample is about 3x the forward's (forward, and the
        # gradients of both the input and the weights).
        "train_gflop_per_s": rate * 3 * roof["forward_flop_per_sample"] / 1e9,
        "gemm_roofline_gflop_per_s": roof["gflop_per_s"],
        "fraction_of_roofline": rate
        * 3
        * roof["forward_flop_per_sample"]
        / 1e9
        / roof["gflop_per_s"],
    }


def _roofline(cfg: PolicyConfig, members: int, batch: int, device: str, matmul: str) -> dict:
    """The batched-GEMM rate torch reaches on the ensemble's own weight shapes: for every (M,
    out, in) weight, (M, batch, in) @ (M, in, out) timed alone, as the training step issues it
    (its FLOP-weighted rate, GFLOP/s), and the forward pass's matmul FLOP per sample."""
    weights = [p for p in Ensemble(cfg, members).parameters() if p.dim() == 3]
    flop = sum(2 * batch * w.shape[1] * w.shape[2] for w in weights) * members
    # A bf16 row's roofline is bmm in bf16, what its autocast issues.
    dtype = torch.bfloat16 if resolve(matmul, device) == "bf16" else torch.float32
    xs = [torch.randn(members, batch, w.shape[2], device=device, dtype=dtype) for w in weights]
    ws = [w.detach().to(device, dtype).transpose(1, 2).contiguous() for w in weights]
    with matmul_precision(matmul, device):
        for x, w in zip(xs, ws, strict=True):  # warm-up
            torch.bmm(x, w)
        reps = max(3, int(2e10 // flop)) if device == "cpu" else 200
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(reps):
            for x, w in zip(xs, ws, strict=True):
                torch.bmm(x, w)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        seconds = time.perf_counter() - start
    return {
        "gflop_per_s": reps * flop / seconds / 1e9,
        "forward_flop_per_sample": flop / (members * batch),
    }


def _parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="M in {1, 8, 32} and 20 steps")
    parser.add_argument("--members", type=str, default=None, help="comma-separated M list")
    parser.add_argument("--steps", type=int, default=None, help="optimizer steps per run")
    parser.add_argument("--sequential-members", type=int, default=3, help="one-by-one runs per row")
    parser.add_argument("--windows", type=int, default=2000, help="windows per member dataset")
    parser.add_argument("--obs-dim", type=int, default=32)
    parser.add_argument("--image-size", type=int, default=0, help="pixel policies: frame side S")
    parser.add_argument("--cameras", type=int, default=2, help="pixel policies: frames per step")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument(
        "--matmul",
        choices=get_args(MatmulPrecision),
        default="fp32",
        help="a GPU's first precision (a CPU runs fp32 and, where native, bf16)",
    )
    parser.add_argument("--eager", action="store_true", help="CUDA: add a kernel-by-kernel row")
    return parser.parse_args()


def run(args: argparse.Namespace) -> dict:
    """Times every row and returns the JSON report."""
    default_members = "1,8,32" if args.quick else "1,8,32,64,128"
    members = [int(m) for m in (args.members or default_members).split(",")]
    on_gpu = args.device.startswith("cuda")
    vision = VisionSpec(args.cameras, args.image_size) if args.image_size else None
    cfg = PolicyConfig(obs_dim=args.obs_dim, vision=vision)
    if args.steps or args.quick or not on_gpu:
        tc = TrainConfig(steps=args.steps or (20 if args.quick else 40), warmup_steps=0)
    else:
        tc = STAGE1
    # Warm-up run: library initialisation and allocator growth stay out of the timings.
    warm = TrainConfig(steps=3, warmup_steps=0)
    train_ensemble(cfg, warm, _datasets(cfg, 2, 64), [0, 1], device=args.device)
    # ANCHORSWEEP_CUDA_GRAPH=0 (gpu.sh sets it when check_graph fails) keeps every row eager.
    graph = on_gpu and training.CUDA_GRAPH
    if on_gpu:
        variants = [(graph, args.matmul), (graph, "fp32" if args.matmul == "tf32" else "tf32")]
        if args.eager and graph:
            variants.append((False, args.matmul))
    else:
        # Both CPU precisions at every M, side by side: bf16 only where the CPU computes it.
        variants = [(False, "fp32")] + ([(False, "bf16")] if native_bf16() else [])
    compare = COMPARE_M if COMPARE_M in members else max(members)
    rows = [
        _row(cfg, tc, m, args.windows, args.sequential_members, args.device, g, matmul)
        for i, (g, matmul) in enumerate(variants)
        for m in (members if i == 0 or not on_gpu else [compare])
    ]
    return {
        "threads": torch.get_num_threads(),
        "policy": asdict(cfg),
        "parameters": sum(p.numel() for p in Ensemble(cfg, 1).parameters()),
        "train": asdict(tc),
        "windows_per_member": args.windows,
        "sequential_note": "sequential_s = mean time of sequential_measured_members "
        "one-by-one train() runs, times M",
        "rows": rows,
    }


def _print(report: dict, device: str) -> None:
    tc, info = report["train"], device_info(device)
    print(
        f"{info['device_name']} ({device}, torch {torch.__version__}, commit {info['commit']}, "
        f"{report['threads']} threads), {report['parameters']} parameters, "
        f"batch {tc['batch_size']}, {tc['steps']} steps"
    )
    print(
        f"{'graph':>5} {'matmul':>6} {'M':>5} {'ensemble s':>11} {'samples/s':>11} {'sequential s':>13} {'seq samples/s':>14} {'speedup':>8} {'GFLOP/s':>8} {'GEMM roof':>9} {'of roof':>7}"
    )
    for r in report["rows"]:
        print(
            f"{'yes' if r['cuda_graph'] else 'no':>5} {r['matmul']:>6} {r['members']:>5} {r['ensemble_s']:>11.2f} {r['ensemble_samples_per_s']:>11.0f} "
            f"{r['sequential_s']:>13.2f} {r['sequential_samples_per_s']:>14.0f} {r['speedup']:>8.2f} "
            f"{r['train_gflop_per_s']:>8.1f} {r['gemm_roofline_gflop_per_s']:>9.1f} {r['fraction_of_roofline']:>7.0%}"
        )


def main() -> None:
    args = _parse()
    report = run(args)
    _print(report, args.device)
    name = "train_pixels" if args.image_size else "train"
    print(f"wrote {write(name, args.device, report)}")


if __name__ == "__main__":
    main()
