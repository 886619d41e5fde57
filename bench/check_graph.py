"""CUDA graphs on this GPU: does replaying them compute what launching kernel by kernel does?

    python -m bench.check_graph      # CUDA only; bench/gpu.sh runs it first

Three kinds of check, each run from the same start with graphs and without:
- sim, one per task: the task under the expert (IK in the loop) for 30 control steps in W = 64
  worlds with both cameras at 32 x 32; the physics substeps and the frames' trace replay one
  captured Warp graph. Compares qpos and the frames.
- control: the same rollout (`stack`) for 60 control steps with the physics graph in both
  runs, the control step around it replayed as torch graphs (sim.env.ControlStep) or launched
  kernel by kernel, once under the expert and once under a chunked policy fed through the
  action tensor, as evaluation runs it. Compares qpos and the recorded actions; then chunks
  decoded through Ensemble.chunk_sampler, replayed or not, three calls from one generator, for
  each network the sweeps train (POLICIES), with and without LoRA adapters. A capture that
  fails raises (core.graphs.Replayed), which fails the check. The retrieval policy (knn) has
  no graph of its own: its rollouts are the control step's.
- training, one per row of STAGES: 60 steps of an ensemble of 4 (Stage 1 of each network;
  Stage 2 as LoRA, as LoRA with the image encoder, as a full fine-tune); each step replays one
  captured torch graph. Compares every loss and parameter, against a second kernel-by-kernel
  run as the sim check does.
Decoding and training run under `policies.matmul_precision` at the trials' default precision
(train.matmul, which sets cuDNN's convolutions too); a network with convolutions runs them again
in TF32 (fields *_tf32), which tells an algorithm choice of TF32's from a difference of the
graph's own.
Exits 1 (and says which) when a capture fails or the results differ, so the caller can fall back
to ANCHORSWEEP_CUDA_GRAPH=0; exits 3 when only the control check fails (fall back to
ANCHORSWEEP_CONTROL_GRAPH=0). Writes bench/results/graph_check_gpu.json.
"""

from __future__ import annotations

import sys
import traceback

import numpy as np
import torch
from torch import nn

import sim.physics
from bench.common import write
from core.workspace import to_world
from policies import (
    ChunkDataset,
    Ensemble,
    FourierSpec,
    LoraSpec,
    PolicyConfig,
    TrainConfig,
    VisionSpec,
    ensemble_class,
    matmul_precision,
    train_ensemble,
    training,
)
from policies.kinds import policy_kind
from sim.env import OBS_DIM, ControlStep, TabletopEnv
from sim.expert import ScriptedExpert
from sim.tasks import TASKS
from workers.settings import TrainSettings

SIM_TOL = 1e-4
"""qpos tolerance (rad or m): graph replay runs the same kernels in the same order."""
FRAME_TOL = 0.005
"""Share of pixels a replayed rollout's frames may differ in beyond what a second eager run's
do: a qpos difference within SIM_TOL moves an edge by a pixel at most."""
TRAIN_RTOL = 1e-4
PRECISION = TrainSettings().matmul
"""What every decoding and training row runs under: the trials' default train.matmul."""


def _sim(
    task: str, graph: bool, worlds: int = 64, steps: int = 30
) -> tuple[np.ndarray, np.ndarray, bool]:
    """qpos (W, nq), frames (W, 2, 32, 32, 3) and whether the physics graph was captured."""
    sim.physics.CUDA_GRAPH = graph
    env = TabletopEnv(task, worlds, device="cuda", cameras=("front", "wrist"), image_size=32)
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


VISION = VisionSpec(cameras=2, size=32, channels=16, keypoints=8, features=16, crop=2)
POLICIES = {
    "flow": PolicyConfig(obs_dim=OBS_DIM),
    "flow+fourier": PolicyConfig(
        obs_dim=OBS_DIM, fourier=FourierSpec(dims=(0, 1), low=(-1, -1), high=(1, 1), scale=4.0)
    ),
    "rgb": PolicyConfig(obs_dim=OBS_DIM, vision=VISION),
    "diffusion": PolicyConfig(obs_dim=OBS_DIM, network=policy_kind("diffusion").network()),
    "act": PolicyConfig(obs_dim=OBS_DIM, network=policy_kind("act").network(cvae=True)),
}
"""The networks the sweeps train: the state MLP, made local with Fourier features, the pixel
policy (a CNN over two cameras with random crops feeding the same head), Diffusion Policy's
U-Net (policies.diffusion) and ACT's transformer (policies.act), with its CVAE so that the
latent's draw and posterior are in the captured step (without it, the same network less
them)."""
STAGES = {
    "flow": ("flow", "all", False), "flow+fourier": ("flow+fourier", "all", False),
    "rgb": ("rgb", "all", False), "stage2_lora": ("flow", "lora", True),
    "stage2_fullft": ("flow", "all", True), "rgb_stage2_lora+encoder": ("rgb", "lora+encoder", True),
    "diffusion": ("diffusion", "all", False), "diffusion_stage2_fullft": ("diffusion", "all", True),
    "act": ("act", "all", False), "act_stage2_fullft": ("act", "all", True),
}  # fmt: skip
"""Training checks: (network, what trains, whether it adapts a Stage-1 ensemble as Stage 2
does; the pretrained base and the ACA methods' fine-tunes train through these same steps)."""


def _data(cfg: PolicyConfig, members: int = 4) -> list[ChunkDataset]:
    gen = torch.Generator().manual_seed(0)
    frames = cfg.input_dim - cfg.obs_dim
    return [
        ChunkDataset(
            torch.cat(
                [
                    torch.randn(300, cfg.obs_dim, generator=gen),
                    torch.randint(0, 256, (300, frames), generator=gen).float(),
                ],
                dim=1,
            ),
            torch.randn(300, cfg.horizon, cfg.action_dim, generator=gen),
        )
        for _ in range(members)
    ]


def _ensemble(cfg: PolicyConfig, lora: bool = False) -> Ensemble:
    ens = ensemble_class(cfg).initialise(cfg, [0, 1, 2, 3], _data(cfg)).to("cuda")
    return ens.with_lora(LoraSpec(rank=4), [0, 1, 2, 3]) if lora else ens


def _decode(graph: bool, cfg: PolicyConfig, lora: bool, calls: int = 3) -> np.ndarray:
    """Chunks (calls, M, B, H, A) of a fresh 4-member ensemble decoded through chunk_sampler."""
    ens = _ensemble(cfg, lora)
    decode, gen = ens.chunk_sampler(graph), torch.Generator("cuda").manual_seed(0)
    state = torch.randn(4, 64, cfg.obs_dim, device="cuda", generator=gen)
    frames = torch.randint(0, 256, (4, 64, cfg.input_dim - cfg.obs_dim), device="cuda")
    obs = torch.cat([state, frames.float()], dim=-1)
    return np.stack([decode(obs, generator=gen).cpu().numpy() for _ in range(calls)])


def _train(graph: bool, cfg: PolicyConfig, trainable: str, stage2: bool):
    """Losses (M, steps) and every parameter after 60 steps, from the same start."""
    training.CUDA_GRAPH = graph
    init = None
    if stage2:  # a Stage-1 ensemble to adapt, the same for both runs
        training.CUDA_GRAPH = False
        init = train_ensemble(
            cfg, TrainConfig(steps=5, warmup_steps=0), _data(cfg), [0, 1, 2, 3], device="cuda"
        )
        init = init.ensemble
        training.CUDA_GRAPH = graph
    res = train_ensemble(
        cfg, TrainConfig(steps=60, warmup_steps=10), _data(cfg), [0, 1, 2, 3], init=init,
        trainable=trainable, lora=LoraSpec(rank=4) if trainable != "all" else None,
        device="cuda",
    )  # fmt: skip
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


def check_sim(task: str) -> dict:
    (eager, f_eager, _), (again, f_again, _) = _sim(task, False), _sim(task, False)
    replay, f_replay, captured = _sim(task, True)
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
    for name, cfg in POLICIES.items():
        # A stacked module takes no LoRA.
        for lora in (False, True) if cfg.network is None else (False,):
            key = f"decode_{name}{'_lora' if lora else ''}"
            with matmul_precision(PRECISION, "cuda"):
                eager, again, replay = (_decode(g, cfg, lora) for g in (False, False, True))
            out[f"{key}_rel_diff"] = _rel([eager], [replay])
            out[f"{key}_eager_repeat_rel_diff"] = repeat = _rel([eager], [again])
            out["ok"] &= out[f"{key}_rel_diff"] <= max(TRAIN_RTOL, 10 * repeat)
            if _convolutional(cfg):  # as check_train's *_tf32
                with matmul_precision("tf32", "cuda"):
                    eager, replay = _decode(False, cfg, lora), _decode(True, cfg, lora)
                out[f"{key}_tf32_rel_diff"] = _rel([eager], [replay])
    return out


def _rel(a: list[np.ndarray], b: list[np.ndarray]) -> float:
    """Largest difference of b from a, each array relative to its own largest entry."""
    return max(float(np.abs(x - y).max() / max(np.abs(x).max(), 1e-12)) for x, y in zip(a, b))


def _convolutional(cfg: PolicyConfig) -> bool:
    return any(isinstance(m, nn.modules.conv._ConvNd) for m in _ensemble(cfg).modules())


def check_train(network: str, trainable: str, stage2: bool) -> dict:
    """Graph replay against kernel-by-kernel launches, and a second kernel-by-kernel run
    against the first, at the trials' default precision: the graph may differ from eager by up
    to ten times what a second eager run does (or by TRAIN_RTOL, whichever is larger). For a
    network with convolutions, the same pair again in TF32, to tell an algorithm choice of
    TF32's from a difference of the graph's own."""
    cfg = POLICIES[network]

    def pair(precision: str) -> dict:
        with matmul_precision(precision, "cuda"):
            (loss_e, params_e), (loss_r, params_r), (loss_g, params_g) = (
                _train(graph, cfg, trainable, stage2) for graph in (False, False, True)
            )
        return {
            "loss": _rel([loss_e], [loss_g]), "loss_repeat": _rel([loss_e], [loss_r]),
            "param": _rel(params_e, params_g), "param_repeat": _rel(params_e, params_r),
        }  # fmt: skip

    d = pair(PRECISION)
    ok = all(d[k] <= max(TRAIN_RTOL, 10 * d[f"{k}_repeat"]) for k in ("loss", "param"))
    out = {
        "ok": ok, "precision": PRECISION, "max_rel_loss_diff": d["loss"],
        "max_rel_param_diff": d["param"], "eager_repeat_loss_diff": d["loss_repeat"],
        "eager_repeat_param_diff": d["param_repeat"],
    }  # fmt: skip
    if _convolutional(cfg):
        out["tf32"] = pair("tf32")
    return out


def main() -> int:
    if not torch.cuda.is_available():
        print("check_graph: no CUDA device here; CUDA graphs exist only on a GPU")
        return 2
    rows = [_check(f"sim_{task}", lambda task=task: check_sim(task)) for task in TASKS]
    rows.append(_check("control", check_control))
    rows += [
        _check(f"train_{name}", lambda stage=stage: check_train(*stage))
        for name, stage in STAGES.items()
    ]
    for r in rows:
        print(r)
    write("graph_check", "cuda", {"checks": rows})
    failed = {r["name"] for r in rows if not r["ok"]}
    return 0 if not failed else 3 if failed == {"control"} else 1


if __name__ == "__main__":
    sys.exit(main())
