"""Pixel policies: encoder shapes, ensemble = one by one with images, crops, LoRA on the head with
the encoder frozen or adapted, deviation scoring and checkpoints of image policies."""

from dataclasses import replace

import pytest
import torch

from policies import (
    ChunkDataset,
    Ensemble,
    LoraSpec,
    PolicyConfig,
    TrainConfig,
    VisionSpec,
    deviation,
    load_checkpoint,
    save_checkpoint,
    train,
    train_ensemble,
)
from policies.vision import VisionEncoder, spatial_softmax

VISION = VisionSpec(cameras=2, size=16, channels=8, keypoints=4, features=8)
CFG = PolicyConfig(obs_dim=3, horizon=4, n_action_steps=2, hidden=32, depth=2, vision=VISION)
TC = TrainConfig(steps=40, lr=3e-3, warmup_steps=5, batch_size=8)


def _frames(steps: int, gen: torch.Generator, where: torch.Tensor) -> torch.Tensor:
    """(steps, pixels) frames of a bright square at pixel (row, column) `where` (steps, 2) on a
    noisy background, in each camera, raw 0..255 as float."""
    s = VISION.size
    img = torch.randint(0, 40, (steps, VISION.cameras, s, s, 3), generator=gen).float()
    for i, (r, c) in enumerate(where.tolist()):
        img[i, :, r : r + 3, c : c + 3] = 250.0
    return img.flatten(1)


def _dataset(episodes: int, seed: int) -> ChunkDataset:
    """Actions that depend on where the square is, which only the frames show."""
    gen = torch.Generator().manual_seed(seed)
    obs, act = [], []
    for _ in range(episodes):
        where = torch.randint(0, VISION.size - 3, (10, 2), generator=gen)
        state = torch.randn(10, CFG.obs_dim, generator=gen)
        obs.append(torch.cat([state, _frames(10, gen, where)], 1))
        r, c = (where / VISION.size - 0.5).unbind(1)
        act.append(torch.stack([r, c, r + c, r - c, r * c, r.abs(), c.abs()], 1))
    return ChunkDataset.from_episodes(obs, act, horizon=CFG.horizon)


def test_the_encoder_maps_frames_to_features_and_members_keep_their_own_channels():
    enc = VisionEncoder(3, VISION)
    gen = torch.Generator().manual_seed(0)
    for m in range(3):
        enc.init_member(m, gen)
    pixels = torch.randint(0, 256, (3, 5, VISION.pixels)).float()
    out = enc(pixels)
    assert out.shape == (3, 5, VISION.features)
    changed = pixels.clone()
    changed[1] = torch.randint(0, 256, changed[1].shape).float()
    again = enc(changed)
    torch.testing.assert_close(again[[0, 2]], out[[0, 2]])  # member 1's input moves member 1 only
    assert (again[1] - out[1]).abs().max() > 1e-4


def test_spatial_softmax_finds_a_bright_spot():
    x = torch.full((1, 1, 9, 9), -50.0)
    x[0, 0, 2, 6] = 50.0  # row 2, column 6
    ((px, py),) = spatial_softmax(x)[0]
    assert px == pytest.approx(2 * 6 / 8 - 1, abs=1e-3) and py == pytest.approx(
        2 * 2 / 8 - 1, abs=1e-3
    )


def test_crops_take_the_window_at_their_corner_and_the_centre_when_decoding():
    enc = VisionEncoder(1, replace(VISION, crop=4))
    frames = torch.arange(2 * 2 * 16 * 16 * 3).float().view(1, 2, 2, 16, 16, 3)
    at = torch.tensor([[[[0, 4], [3, 1]], [[4, 4], [2, 2]]]])  # (M, B, cameras, 2)
    out = enc.crop(frames, at)
    assert out.shape == (1, 2, 2, 12, 12, 3)
    torch.testing.assert_close(out[0, 0, 1], frames[0, 0, 1, 3:15, 1:13])
    torch.testing.assert_close(out[0, 1, 0], frames[0, 1, 0, 4:16, 4:16])
    torch.testing.assert_close(enc.crop(frames, None), frames[:, :, :, 2:14, 2:14])


@pytest.mark.parametrize("crop", [0, 2], ids=["no-crop", "crop"])
def test_image_ensemble_members_match_training_one_by_one(crop):
    cfg = replace(CFG, vision=replace(VISION, crop=crop))
    datasets = [_dataset(2, 0), _dataset(3, 1)]
    tcs = [replace(TC, steps=30), TC]
    ens = train_ensemble(cfg, tcs, datasets, seeds=[0, 5])
    for m in range(2):
        alone = train(cfg, tcs[m], datasets[m], seed=[0, 5][m]).policy.ensemble
        for (name, p), q in zip(ens.ensemble.state_dict().items(), alone.state_dict().values()):
            torch.testing.assert_close(p[m : m + 1], q, rtol=1e-4, atol=1e-5, msg=name)
    w = ens.ensemble.encoder.convs[0].weight
    assert (w[0] - w[1]).abs().max() > 1e-3  # different seeds: the comparison could fail


def test_an_image_policy_learns_from_the_frames_and_is_deterministic():
    data = _dataset(6, 0)
    tc = replace(TC, steps=300, batch_size=32)
    first = train(CFG, tc, data, seed=3)
    short = replace(tc, steps=10)
    once, again = (train(CFG, short, data, seed=3).policy.state_dict() for _ in range(2))
    assert all(torch.equal(once[k], again[k]) for k in once)
    assert sum(first.losses[-20:]) < 0.8 * sum(first.losses[:20])
    # Only the frames say where the square is (the state is noise), and what it decodes follows
    # the square: its first action against the square's row and column.
    chunk = first.policy.predict_action_chunk(data.obs[:60], seed=0)
    for i in range(2):
        pair = torch.stack([chunk[:, 0, i], data.actions[:60, 0, i]])
        assert torch.corrcoef(pair)[0, 1] > 0.9


@pytest.mark.parametrize("trainable", ["lora", "lora+encoder"])
def test_lora_on_the_head_with_the_encoder_frozen_or_adapted(trainable):
    theta0 = train(CFG, TC, _dataset(2, 0), seed=0).policy.ensemble
    res = train_ensemble(
        CFG, replace(TC, steps=20), [_dataset(2, 9)], [1], init=theta0, trainable=trainable,
        lora=LoraSpec(rank=4),
    )  # fmt: skip
    after = res.ensemble.state_dict()
    encoder = [k for k in after if k.startswith("encoder.")]
    changed = {k for k in encoder if not torch.equal(after[k], theta0.state_dict()[k])}
    assert changed == (set(encoder) if trainable == "lora+encoder" else set())
    head = [k for k in after if k.startswith("layers.") and ".adapter." not in k]
    assert all(torch.equal(after[k], theta0.state_dict()[k]) for k in head)
    assert any(".adapter.B" in k and after[k].abs().max() > 0 for k in after)


def test_deviation_and_checkpoints_work_on_image_policies(tmp_path):
    ens = train_ensemble(CFG, TC, [_dataset(2, 0), _dataset(2, 1)], [0, 1]).ensemble
    probe = _dataset(1, 4)
    demo = (probe.obs, probe.actions[:, 0])
    e = deviation(ens, [[demo], [demo, demo]], seed=0)
    assert [x.shape for x in e] == [(1,), (2,)] and e[1][0] == e[1][1]
    path = tmp_path / "pixels.safetensors"
    save_checkpoint(path, ens)
    back = load_checkpoint(path)
    assert back.cfg == CFG
    torch.testing.assert_close(
        back.predict_action_chunk(probe.obs[None].expand(2, -1, -1), seed=0),
        ens.predict_action_chunk(probe.obs[None].expand(2, -1, -1), seed=0),
    )


def test_pixel_inputs_are_checked():
    with pytest.raises(ValueError, match="size"):
        VisionSpec(size=4)
    with pytest.raises(ValueError, match="crop"):
        VisionSpec(size=16, crop=8)
    policy = train(CFG, replace(TC, steps=1, warmup_steps=0), _dataset(1, 0)).policy
    with pytest.raises(ValueError, match="obs"):
        policy.predict_action_chunk(torch.zeros(2, CFG.obs_dim))  # the frames are missing
    with pytest.raises(ValueError, match="lora"):
        Ensemble(CFG, 1).set_trainable("lora+encoder")
    with pytest.raises(ValueError, match="obs_dim"):
        train(CFG, TC, ChunkDataset.from_episodes([torch.zeros(4, 3)], [torch.zeros(4, 7)], 4))
