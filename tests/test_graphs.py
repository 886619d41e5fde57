"""What the CUDA graphs capture holds no host reads, checked on the CPU.

A capture records kernels only: reading a device value into Python (`.item()`, `bool(t)`), a
shape that depends on values (a boolean mask, `nonzero`) or a tensor built from Python data
(a host-to-device copy on CUDA) either fails the capture or is frozen into it. Every function
the project captures goes through `core.graphs.Replayed`, so these tests run each Replayed call
under a dispatch mode that flags those ops: a regression shows up here, on the CPU, not first on a GPU.
"""

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from core.graphs import Replayed
from core.workspace import to_world
from policies import ChunkDataset, PolicyConfig, TrainConfig, train_ensemble
from sim.dataset import rollout_expert
from sim.env import OBS_DIM, TabletopEnv
from sim.evaluate import rollout_policy
from sim.tasks import TASKS

# Value-dependent ops: each reads the device (a sync) or sizes its output from the data.
HOST_READS = {"_local_scalar_dense", "nonzero", "masked_select", "unique", "_unique2"}


class HostReads(TorchDispatchMode):
    """Records the ops a CUDA graph capture cannot hold (`flagged`, op names)."""

    def __init__(self) -> None:
        super().__init__()
        self.flagged: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        bool_mask = name.startswith("index") and any(
            isinstance(i, torch.Tensor) and i.dtype == torch.bool
            for a in args
            if isinstance(a, (list, tuple))
            for i in a
        )
        # lift_fresh: torch.tensor(<Python data>), a host-to-device copy on CUDA.
        if name in HOST_READS or name == "lift_fresh" or bool_mask:
            self.flagged.append(name)
        return func(*args, **(kwargs or {}))


@pytest.fixture
def replayed_calls(monkeypatch) -> list[tuple[str, list[str]]]:
    """(captured function, flagged ops) of every Replayed call while the test runs; on the CPU
    Replayed runs its function eagerly, as this does."""
    calls = []

    def guarded(self, *inputs):
        with HostReads() as mode:
            out = self.fn(*inputs)
        calls.append((getattr(self.fn, "__qualname__", repr(self.fn)), mode.flagged))
        return out

    monkeypatch.setattr(Replayed, "__call__", guarded)
    return calls


@pytest.mark.parametrize(
    "fn, flagged",
    [
        (lambda x: x * 2 + x.sum(), []),
        (lambda x: x * x.sum().item(), ["_local_scalar_dense"]),
        (lambda x: x if bool(x.all()) else -x, ["_local_scalar_dense"]),
        (lambda x: x[x > 0], ["index"]),
        (lambda x: x.nonzero(), ["nonzero"]),
        (lambda x: x + torch.tensor([1.0, 2.0, 3.0]), ["lift_fresh"]),
    ],
)
def test_the_check_flags_what_a_capture_cannot_hold(replayed_calls, fn, flagged):
    Replayed(fn, "cpu", graph=True)(torch.ones(3))
    assert replayed_calls == [(fn.__qualname__, flagged)]


@pytest.mark.parametrize("task", list(TASKS))
def test_the_graphed_rollouts_and_training_read_nothing_back_to_the_host(replayed_calls, task):
    """Collection's and evaluation's control steps, chunk decoding, and Stage-1 and Stage-2
    steps: each captured function ran, and none read the device or built a tensor from Python."""
    w = 4
    conditions = to_world(np.random.default_rng(0).random((w, 2)))
    env = TabletopEnv(task, w, sync_every=8)
    obs, actions, lengths, *_ = rollout_expert(env, conditions, np.full(w, 0.5), np.arange(w))
    cfg = PolicyConfig(obs_dim=OBS_DIM, hidden=32, depth=2, flow_steps=2)
    windows = ChunkDataset.from_episodes(
        [o[:n] for o, n in zip(obs, lengths, strict=True)],
        [a[:n] for a, n in zip(actions, lengths, strict=True)],
        horizon=cfg.horizon,
    )
    tc = TrainConfig(steps=5, warmup_steps=1, batch_size=8)
    ens = train_ensemble(cfg, tc, [windows], [0]).ensemble
    stage2 = TrainConfig(steps=5, warmup_steps=0, batch_size=8)
    train_ensemble(cfg, stage2, [windows], [0], init=ens, trainable="lora")
    decode = ens.chunk_sampler(graph=True)
    gen = torch.Generator().manual_seed(0)
    rollout_policy(env, lambda o: decode(o[None], generator=gen)[0], conditions, 8, 0, graph=True)
    ran = {name.split(".<locals>")[0] for name, _ in replayed_calls}
    assert {"ControlStep.__init__", "TabletopEnv.settle", "Ensemble.sample", "_Step._eager"} <= ran
    assert [(name, ops) for name, ops in replayed_calls if ops] == []
