"""make bench-render: rendered frames/s of `stack`'s `front` and `wrist` cameras (one frame: one
world's image of one camera, refit + ray trace + uint8 unpack; C MuJoCo's backend adds its Warp
kinematics mirror) per W and image side S for every physics backend on the present device, and
control steps/s of the physics with and without the cameras (the frames then ride in every step,
inside the captured graph on CUDA)."""

from __future__ import annotations

import argparse
import time

import torch

from bench.common import write
from sim.env import make_model
from sim.physics import make_physics
from sim.tasks import get_task
from workers.cohort import pick_device

CAMERAS = ("front", "wrist")
GRID = {"cpu": ((2, 8, 32), (16, 32, 64)), "cuda": ((64, 256, 1024), (64, 96))}
"""Default (W values, S values) per device kind."""
SUBSTEPS = 10
"""Physics steps per control step at the default 20 Hz."""


def per_call_s(fn, device: str, seconds: float, min_calls: int = 3) -> float:
    """Mean wall time of fn() over at least `seconds` and `min_calls` calls, after one warm-up
    call (which compiles kernels and, on CUDA, captures the step graph)."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else lambda: None
    fn()
    sync()
    n, t0 = 0, time.perf_counter()
    while n < min_calls or time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    sync()
    return (time.perf_counter() - t0) / n


def backends(device: str) -> tuple[str, ...]:
    return ("warp", "mujoco") if device == "cpu" else ("warp",)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--worlds", type=int, nargs="+", default=None)
    ap.add_argument("--sizes", type=int, nargs="+", default=None)
    ap.add_argument("--seconds", type=float, default=1.0, help="timing window per case")
    args = ap.parse_args()
    device = pick_device()
    worlds, sizes = GRID["cuda" if device.startswith("cuda") else "cpu"]
    worlds, sizes = args.worlds or worlds, args.sizes or sizes
    mjm = make_model(get_task("stack"))
    rows, t_start = [], time.perf_counter()
    print(
        f"{'backend':<7} {'W':>5} {'S':>4} {'frames/s':>10} {'steps/s':>9} {'no-cam steps/s':>14}"
    )
    for backend in backends(device):
        for w in worlds:
            bare = make_physics(mjm, w, SUBSTEPS, device, backend)
            plain = 1.0 / per_call_s(bare.step, device, args.seconds)
            del bare
            for s in sizes:
                phys = make_physics(mjm, w, SUBSTEPS, device, backend, CAMERAS, s)
                render = per_call_s(phys.render, device, args.seconds)
                step = per_call_s(phys.step, device, args.seconds)
                row = {"backend": backend, "W": w, "S": s, "cameras": list(CAMERAS),
                       "frames_per_s": w * len(CAMERAS) / render, "render_s": render,
                       "steps_per_s": 1.0 / step, "steps_per_s_no_cameras": plain}  # fmt: skip
                rows.append(row)
                print(
                    f"{backend:<7} {w:>5} {s:>4} {row['frames_per_s']:>10.0f} "
                    f"{row['steps_per_s']:>9.1f} {plain:>14.1f}"
                )
                del phys
    payload = {"substeps": SUBSTEPS, "rows": rows, "wall_s": time.perf_counter() - t_start}
    print(f"wrote {write('render', device, payload)}")


if __name__ == "__main__":
    main()
