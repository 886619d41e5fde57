"""CUDA graphs on this GPU: does replaying them compute what launching kernel by kernel does?

    python -m bench.check_graph      # CUDA only; bench/gpu.sh runs it first

Three checks, each run from the same start with graphs and without:
- sim: `stack` under the expert (IK in the loop) for 30 control steps in W = 64 worlds with
  both cameras at 32 x 32; the physics substeps and the frames' trace replay one captured Warp
  graph. Compares qpos and the frames.
- control: the same rollout for 60 control steps with the physics graph in both runs, the
  control step around it replayed as torch graphs (sim.env.ControlStep) or launched kernel by
  kernel, once under the expert and once under a chunked policy fed through the action
  tensor, as evaluation runs it. Compares qpos and the recorded actions; then a policy's chunks
  decoded through Ensemble.chunk_sampler, replayed or not, three calls from one generator. A
  capture that fails raises (core.graphs.Replayed), which fails the check.
- training: 60 Stage-1 steps of an ensemble of 4; each step replays one captured torch graph.
  Compares every loss and parameter.
Exits 1 (and says which) when a capture fails or the results differ, so the caller can fall back
to ANCHORSWEEP_CUDA_GRAPH=0; exits 3 when only the control check fails (fall back to
ANCHORSWEEP_CONTROL_GRAPH=0). Writes bench/results/graph_check_gpu.json.
"""

from __future__ import annotations

import sys
import traceback

import numpy as np
import torch

import sim.physics
from bench.common import write
from core.workspace import to_world
from policies import ChunkDataset, Ensemble, PolicyConfig, TrainConfig, train_ensemble, training
from sim.env import OBS_DIM, ControlStep, TabletopEnv
from sim.expert import ScriptedExpert

SIM_TOL = 1e-4
"""qpos tolerance (rad or m): graph replay runs the same kernels in the same order."""
FRAME_TOL = 0.005
"""Share of pixels a replayed rollout's frames may differ in beyond what a second eager run's
do: a qpos difference within SIM_TOL moves an edge by a pixel at most."""
TRAIN_RTOL = 1e-4


def _sim(graph: bool, worlds: int = 64, steps: int = 30) -> tuple[np.ndarray, np.ndarray, bool]:
    """qpos (W, nq), frames (W, 2, 32, 32, 3) and whether the physics graph was captured."""
    sim.physics.CUDA_GRAPH = graph
    env = TabletopEnv("stack", worlds, device="cuda", cameras=("front", "wrist"), image_size=32)
    env.reset(to_world(np.random.default_rng(0).random((worlds, 2))))
    expert = ScriptedExpert(env, 0.5, np.arange(worlds))
    for _ in range(steps):
        env.step(expert.act())
    frames = env.images().cpu().numpy()
    return env.physics.qpos.cpu().numpy(), frames, env.physics.graph_captured


def _control(graph: bool, policy: bool, worlds: int = 64, steps: int = 60) -> dict:
    """qpos (W, nq) and actions (steps, W, 7) of a rollout whose control step is replayed
    (graph) or launched kernel by kernel; the physics graph is on in both."""
    sim.physics.CUDA_GRAPH = True
    env = TabletopEnv("stack", worlds, device="cuda")
    env.reset(to_world(np.random.default_rng(0).random((worlds, 2))))
    if policy:
        # A chunked stand-in policy: 8 actions towards the object, refreshed every 8 steps.
        action = torch.zeros(worlds, 7, device="cuda")
        step = ControlStep(env, lambda: action, graph)
    else:
        step = ControlStep(env, ScriptedExpert(env, 0.5, np.arange(worlds)).act, graph)
    acts = []
    for t in range(steps):
        if policy:
            if t % 8 == 0:
                chunk = (env.object_pos - env.tcp_pos_des)[:, None].expand(-1, 8, -1) * 0.1
            action[:, :3] = chunk[:, t % 8]
        a, _ = step()
        acts.append(a.clone())
    return {
        "qpos": env.physics.qpos.cpu().numpy(), "actions": torch.stack(acts).cpu().numpy(),
        "captured": step.captured,
    }  # fmt: skip


def _data(cfg: PolicyConfig, members: int = 4) -> list[ChunkDataset]:
    gen = torch.Generator().manual_seed(0)
    return [
        ChunkDataset(
            torch.randn(300, OBS_DIM, generator=gen),
            torch.randn(300, cfg.horizon, cfg.action_dim, generator=gen),
        )
        for _ in range(members)
    ]


def _decode(graph: bool, calls: int = 3) -> np.ndarray:
    """Chunks (calls, M, B, H, A) of a fresh 4-member ensemble decoded through chunk_sampler."""
    cfg = PolicyConfig(obs_dim=OBS_DIM)
    ens = Ensemble.initialise(cfg, [0, 1, 2, 3], _data(cfg)).to("cuda")
    decode, gen = ens.chunk_sampler(graph), torch.Generator("cuda").manual_seed(0)
    obs = torch.randn(4, 64, OBS_DIM, device="cuda", generator=gen)
    return np.stack([decode(obs, generator=gen).cpu().numpy() for _ in range(calls)])


def _train(graph: bool) -> tuple[np.ndarray, list[np.ndarray]]:
    training.CUDA_GRAPH = graph
    cfg = PolicyConfig(obs_dim=OBS_DIM)
    res = train_ensemble(
        cfg, TrainConfig(steps=60, warmup_steps=10), _data(cfg), [0, 1, 2, 3], device="cuda"
    )
    return torch.stack(res.losses).numpy(), [
        p.detach().cpu().numpy() for p in res.ensemble.parameters()
    ]


def _check(name: str, fn) -> dict:
    try:
        return {"name": name, **fn()}
    except Exception as exc:  # noqa: BLE001 - the report says what failed and how
        traceback.print_exc()
        return {"name": name, "ok": False, "error": f"{type(exc).__name__}: {exc}"}


def _against_eager(eager: np.ndarray, again: np.ndarray, replay: np.ndarray):
    """(max |replay - eager|, max |again - eager|, whether replay agrees). Contact solving may
    sum in a different order run to run: the graph may differ from an eager run by up to ten
    times what a second eager run does (or by SIM_TOL, whichever is larger)."""
    repeat = float(np.abs(again - eager).max())
    diff = float(np.abs(replay - eager).max())
    return diff, repeat, diff <= max(SIM_TOL, 10 * repeat)


def _pixels_apart(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels whose rgb differ by more than 8 levels in some channel."""
    return float((np.abs(a.astype(int) - b.astype(int)).max(-1) > 8).mean())


def check_sim() -> dict:
    (eager, f_eager, _), (again, f_again, _) = _sim(False), _sim(False)
    replay, f_replay, captured = _sim(True)
    diff, repeat, agrees = _against_eager(eager, again, replay)
    frames, frames_repeat = _pixels_apart(f_replay, f_eager), _pixels_apart(f_again, f_eager)
    ok = captured and agrees and frames <= frames_repeat + FRAME_TOL
    return {
        "ok": ok, "captured": captured, "max_abs_qpos_diff": diff, "eager_repeat_diff": repeat,
        "frame_pixels_apart": frames, "frame_pixels_apart_eager_repeat": frames_repeat,
    }  # fmt: skip


def check_control() -> dict:
    out = {"ok": True}
    for name, policy in (("expert", False), ("policy", True)):
        eager, again, replay = (
            _control(False, policy),
            _control(False, policy),
            _control(True, policy),
        )
        for key in ("qpos", "actions"):
            diff, repeat, agrees = _against_eager(eager[key], again[key], replay[key])
            out.update({f"{name}_{key}_diff": diff, f"{name}_{key}_eager_repeat_diff": repeat})
            out["ok"] &= replay["captured"] and agrees
        out[f"{name}_captured"] = replay["captured"]
    eager, replay = _decode(False), _decode(True)
    out["decode_rel_diff"] = float(np.abs(replay - eager).max() / np.abs(eager).max())
    out["ok"] &= out["decode_rel_diff"] < TRAIN_RTOL
    return out


def check_train() -> dict:
    loss_e, params_e = _train(False)
    loss_g, params_g = _train(True)
    loss_rel = float(np.abs(loss_g - loss_e).max() / np.abs(loss_e).max())
    param_rel = max(
        float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-12)) for a, b in zip(params_e, params_g)
    )
    ok = loss_rel < TRAIN_RTOL and param_rel < TRAIN_RTOL
    return {"ok": ok, "max_rel_loss_diff": loss_rel, "max_rel_param_diff": param_rel}


def main() -> int:
    if not torch.cuda.is_available():
        print("check_graph: no CUDA device here; CUDA graphs exist only on a GPU")
        return 2
    rows = [
        _check("sim", check_sim),
        _check("control", check_control),
        _check("train", check_train),
    ]
    for r in rows:
        print(r)
    write("graph_check", "cuda", {"checks": rows})
    failed = {r["name"] for r in rows if not r["ok"]}
    return 0 if not failed else 3 if failed == {"control"} else 1


if __name__ == "__main__":
    sys.exit(main())
