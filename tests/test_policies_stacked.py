"""What every network stacked through policies.stacked keeps, checked for each built-in one
(diffusion's U-Net, act's transformer with its CVAE): a checkpoint round trip bit for bit, a
training step and a decode that touch no host memory (what a captured CUDA graph needs), and
pixels that reach the network through the image encoder."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from policies import (
    ChunkDataset,
    ModuleEnsemble,
    VisionSpec,
    load_checkpoint,
    save_checkpoint,
    train,
    train_ensemble,
)
from tests.test_policies_act import CVAE, TC
from tests.test_policies_diffusion import CFG as UNET_CFG
from tests.test_policies_train import _dataset as toy_dataset

NETWORKS = {"diffusion": UNET_CFG, "act": CVAE}


@pytest.fixture(autouse=True)
def _seeded():
    """Fake inputs come from torch's global RNG: seed it so every run sees the same ones."""
    torch.manual_seed(0)


@pytest.mark.parametrize("name", NETWORKS)
def test_checkpoints_round_trip_bit_for_bit(tmp_path, name):
    cfg = NETWORKS[name]
    datasets = [toy_dataset(2, s, horizon=cfg.horizon) for s in range(2)]
    ens = train_ensemble(cfg, replace(TC, steps=5, warmup_steps=0), datasets, [0, 1])
    for obj in (ens.ensemble, ens.ensemble.member(1)):
        save_checkpoint(tmp_path / "p.safetensors", obj)
        back = load_checkpoint(tmp_path / "p.safetensors")
        assert type(back) is type(obj)
        inner = back.ensemble if hasattr(back, "ensemble") else back
        assert isinstance(inner, ModuleEnsemble) and inner.cfg == cfg
        for (k, v), v2 in zip(obj.state_dict().items(), back.state_dict().values(), strict=True):
            assert torch.equal(v, v2), k
    obs = torch.randn(2, 3, 5)
    assert torch.equal(
        load_checkpoint(tmp_path / "p.safetensors").predict_action_chunk(obs[1], seed=0),
        ens.ensemble.member(1).predict_action_chunk(obs[1], seed=0),
    )


@pytest.mark.parametrize("name", NETWORKS)
def test_a_step_and_a_decode_create_no_host_tensors(name):
    """On the meta device, as on CUDA, an op mixing in a host tensor fails: the loss, its
    gradients and the decoding run there, so a captured CUDA graph of them reads no host
    memory (the optimizer and averaging are the flow policy's, captured on GPUs already)."""
    meta = torch.device("meta")
    ens = ModuleEnsemble(NETWORKS[name], 2).to(meta)
    t = ens.draw_time((2, 4), None, meta)
    assert t.device == meta
    loss = ens.normalised_loss(
        torch.zeros(2, 4, 5, device=meta), torch.zeros(2, 4, 8, 7, device=meta), t,
        torch.zeros(2, 4, 8, 7, device=meta),
    )  # fmt: skip
    grads = torch.autograd.grad(loss.sum(), list(ens.parameters()))
    assert loss.shape == (2, 4, 8) and all(g.device == meta for g in grads)
    out = ens.sample(torch.zeros(2, 3, 5, device=meta), torch.zeros(2, 3, 8, 7, device=meta))
    assert out.shape == (2, 3, 8, 7) and out.device == meta
    with pytest.raises(RuntimeError, match="device"):
        torch.zeros(2, device=meta) + torch.ones(2)  # what the check above would have caught


@pytest.mark.parametrize("name", NETWORKS)
def test_pixels_condition_the_network_through_the_image_encoder(name):
    vision = VisionSpec(cameras=1, size=16, channels=4, keypoints=4, features=8)
    cfg = replace(NETWORKS[name], vision=vision)
    gen = torch.Generator().manual_seed(0)
    frames = [torch.randint(0, 256, (12, vision.pixels), generator=gen).float() for _ in range(2)]
    state = [torch.randn(12, 5, generator=gen) for _ in range(2)]
    ds = ChunkDataset.from_episodes(
        [torch.cat([s, f], dim=1) for s, f in zip(state, frames, strict=True)],
        [torch.randn(12, 7, generator=gen) for _ in range(2)], horizon=8,
    )  # fmt: skip
    res = train(cfg, replace(TC, steps=3, warmup_steps=0), ds, seed=0)
    obs = ds.obs[:4]
    chunks = res.policy.predict_action_chunk(obs, seed=1)
    assert chunks.shape == (4, 8, 7)
    other = obs.clone()
    other[:, 5:] = 255 - other[:, 5:]
    assert not torch.equal(res.policy.predict_action_chunk(other, seed=1), chunks)
