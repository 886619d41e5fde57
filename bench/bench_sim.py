"""make bench-sim: physics world-steps/s and control steps/s of `stack` under the expert (with IK
in the loop) for several W on the present device, cold and warm kernel compile time, and
single-thread C MuJoCo stepping the same scene as the baseline, all in one run."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import warnings

import mujoco
import numpy as np
import torch

import sim.physics
from bench.common import write
from core.workspace import to_world
from sim.env import ControlStep, TabletopEnv, make_model
from sim.expert import ScriptedExpert
from sim.tasks import get_task
from workers.cohort import pick_device


def c_mujoco_baseline(seconds: float = 3.0) -> float:
    """Physics steps/s of one C MuJoCo world on one thread, holding the home control."""
    m = make_model(get_task("stack"))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        mujoco.mj_step(m, d, nstep=100)
        n += 100
    return n / (time.perf_counter() - t0)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _control_step(step: ControlStep, t: int) -> None:
    """One step of a collection rollout: expert, IK, physics, and the rollout's done test."""
    step.env.finished(step()[1].done, t)


def host_syncs(step: ControlStep, steps: int) -> float | None:
    """Synchronising torch calls per control step over `steps` steps, as torch's sync debug
    mode counts them (each stalls the host until the GPU drains); None off CUDA."""
    if step.env.device.type != "cuda":
        return None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            for t in range(steps):
                _control_step(step, t)
        finally:
            torch.cuda.set_sync_debug_mode(0)
    return sum("synchroniz" in str(w.message) for w in caught) / steps


def expert_loop(
    W: int,
    device: str,
    backend: str,
    control_steps: int,
    loop: str = "expert",
    graph: bool = True,
    sync_every: int | None = None,
    control_graph: bool | None = None,
) -> dict:
    """loop 'expert': expert + IK + physics + done test every control step, as in collection;
    'physics': the physics substeps alone with the control held, which shows what the control
    loop around them costs. graph: the physics' Warp graph; control_graph: the torch graphs of
    the control around it (ControlStep; None: as graph). sync_every: the env's (None: its
    default for the device)."""
    sim.physics.CUDA_GRAPH = graph
    t0 = time.perf_counter()
    env = TabletopEnv("stack", W, device=device, backend=backend, sync_every=sync_every)
    env.reset(to_world(np.random.default_rng(0).random((W, 2))))
    expert = ScriptedExpert(env, 0.5, np.arange(W))
    step = ControlStep(env, expert.act, graph if control_graph is None else control_graph)
    # The first two steps: kernel compile, then graph capture on CUDA.
    for t in range(2):
        _control_step(step, t)
    _sync(device)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    for t in range(2, 2 + control_steps):
        if loop == "expert":
            _control_step(step, t)
        else:
            env.physics.step()
    _sync(device)
    dt = time.perf_counter() - t0
    sub = env.physics.substeps
    syncs = host_syncs(step, env.sync_every) if loop == "expert" else None
    return {
        "W": W, "backend": backend, "loop": loop, "cuda_graph": env.physics.graph_captured,
        "control_graph": step.captured,
        "sync_every": env.sync_every,
        "setup_s": setup, "control_steps_per_s": W * control_steps / dt,
        "world_steps_per_s": W * control_steps * sub / dt, "host_syncs_per_step": syncs,
    }  # fmt: skip


def cold_compile_s(W: int, device: str) -> float:
    """Set-up time of a fresh process whose Warp kernel cache is empty (the user's is untouched)."""
    code = f"from bench.bench_sim import expert_loop; print(expert_loop({W}, {device!r}, 'warp', 1)['setup_s'])"
    with tempfile.TemporaryDirectory() as cache:
        out = subprocess.run(
            [sys.executable, "-c", code], env={**os.environ, "WARP_CACHE_PATH": cache},
            capture_output=True, text=True,
        )  # fmt: skip
    if out.returncode:
        raise RuntimeError(f"cold-compile run failed ({out.returncode}):\n{out.stderr[-4000:]}")
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--worlds", type=int, nargs="+", default=None)
    ap.add_argument("--control-steps", type=int, default=40)
    ap.add_argument(
        "--no-cold-compile", action="store_true", help="skip the cold-cache compile (a minute)"
    )
    args = ap.parse_args()
    device = pick_device()
    gpu = device.startswith("cuda")
    worlds = args.worlds or ([256, 1024, 4096, 8192] if gpu else [16, 64, 256])
    t0 = time.perf_counter()
    cold = None if args.no_cold_compile else cold_compile_s(worlds[0], device)
    warm = expert_loop(worlds[0], device, "warp", 1)["setup_s"]
    base = c_mujoco_baseline()
    steps = args.control_steps
    rows = [expert_loop(w, device, "warp", steps) for w in worlds]
    if gpu:
        # Before/after: the control step launched kernel by kernel around the physics graph, at
        # every W; then, at the largest W, no graphs at all, reading the device every step, and
        # the physics alone.
        rows += [expert_loop(w, device, "warp", steps, control_graph=False) for w in worlds]
        rows += [
            expert_loop(worlds[-1], device, "warp", steps, sync_every=1),
            expert_loop(worlds[-1], device, "warp", steps, graph=False),
            expert_loop(worlds[-1], device, "warp", steps, loop="physics"),
            expert_loop(worlds[-1], device, "warp", steps, loop="physics", graph=False),
        ]
    else:
        rows += [expert_loop(w, device, "mujoco", steps) for w in worlds]
    print(
        f"device {device}; C MuJoCo single thread: {base:,.0f} steps/s; Warp compile cold {'-' if cold is None else f'{cold:.1f}'} s, warm {warm:.1f} s"
    )
    print(
        f"{'backend':>8} {'loop':>8} {'graph':>5} {'ctl':>4} {'W':>6} {'world-steps/s':>15} {'control steps/s':>16} {'x C MuJoCo':>11} {'sync_every':>10} {'syncs/step':>10}"
    )
    for r in rows:
        r["x_c_mujoco"] = r["world_steps_per_s"] / base
        graph = "yes" if r["cuda_graph"] else "no"
        ctl = "yes" if r["control_graph"] else "no"
        syncs = "-" if r["host_syncs_per_step"] is None else f"{r['host_syncs_per_step']:.2f}"
        print(
            f"{r['backend']:>8} {r['loop']:>8} {graph:>5} {ctl:>4} {r['W']:>6} {r['world_steps_per_s']:>15,.0f} {r['control_steps_per_s']:>16,.0f} {r['x_c_mujoco']:>11.2f} {r['sync_every']:>10} {syncs:>10}"
        )
    path = write("sim", device, {"c_mujoco_steps_per_s": base, "compile_cold_s": cold, "compile_warm_s": warm,
                                 "rows": rows, "wall_s": time.perf_counter() - t0})  # fmt: skip
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
