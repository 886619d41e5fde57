"""Teacher-forced deviation e(p) on probe demonstrations and local expansion around the mined
boundary (the mining rules are core.methods')."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from policies.data import chunk_windows
from policies.model import check_tensor
from policies.policy import Ensemble, FlowPolicy

ROWS_PER_CALL = 8192
"""Probe rows a state policy decodes per call."""
PIXEL_ROWS_PER_CALL = 256
"""Probe rows a pixel policy decodes per call: its encoder holds some hundred kB of
activations per row and member."""

Demo = tuple[Tensor, Tensor]
"""One probe demonstration: obs (T, D) and actions (T, A)."""


def _rows(ens: Ensemble, demos: Sequence[Demo], m: int) -> tuple[Tensor, Tensor, Tensor]:
    """Member m's demos as rows: obs (R, D), demonstrated chunks (R, H, A), demo index (R,)."""
    cfg, obs, chunks, demo_id = ens.cfg, [], [], []
    for j, (o, a) in enumerate(demos):
        o, a = torch.as_tensor(o, dtype=torch.float32), torch.as_tensor(a, dtype=torch.float32)
        check_tensor(o, f"probe_episodes[{m}][{j}] obs", (None, cfg.input_dim))
        check_tensor(a, f"probe_episodes[{m}][{j}] actions", (o.shape[0], cfg.action_dim))
        if o.shape[0] == 0:
            raise ValueError(f"probe_episodes[{m}][{j}]: a demo needs at least one step")
        obs.append(o)
        chunks.append(chunk_windows(a, cfg.horizon))
        demo_id.append(torch.full((o.shape[0],), j))
    if not demos:
        no_id = torch.zeros(0, dtype=torch.long)
        return torch.zeros(0, cfg.input_dim), torch.zeros(0, cfg.horizon, cfg.action_dim), no_id
    return torch.cat(obs), torch.cat(chunks), torch.cat(demo_id)


@torch.no_grad()
def deviation(
    policy: Ensemble | FlowPolicy,
    probe_episodes: Sequence[Sequence[Demo]],
    seed: int = 0,
    rows_per_call: int | None = None,
) -> list[Tensor]:
    """Teacher-forced deviation e(p) of every probe demo of every member: a list of (n_m,).

    For demo j of member m with steps t = 0..T-1: decode the chunk (H, A) from the demo's own
    obs[t] and compare it with the demonstrated chunk actions[t : t + H] (the last action
    repeated past the end). The error of one step is the mean absolute difference over the H
    chunk steps and the A action dims (the 7-D L1 error divided by 7, averaged over the chunk);
    e is its mean over the T steps, in raw action units.

    Noise: member m's R_m rows (its demos' steps, concatenated in order) start from
    torch.randn((R_m, H, A)) of a generator seeded with `seed`, times the policy's decode
    noise_scale (the same decoding evaluation uses), so e does not depend on which other members
    share the batch. Members decode together, `rows_per_call` rows at a time (None:
    ROWS_PER_CALL, or PIXEL_ROWS_PER_CALL for a pixel policy, whose encoder's activations per
    row are a thousand times a state row's), each call's rows moved to the device on their own.
    """
    ens = policy.ensemble if isinstance(policy, FlowPolicy) else policy
    if len(probe_episodes) != ens.size:
        raise ValueError(f"probe_episodes: {len(probe_episodes)} lists for {ens.size} members")
    cfg, dev = ens.cfg, ens.device
    rows = [_rows(ens, demos, m) for m, demos in enumerate(probe_episodes)]
    r_max = max(len(r[0]) for r in rows)
    if r_max == 0:
        return [torch.zeros(0) for _ in rows]
    if rows_per_call is None:
        rows_per_call = ROWS_PER_CALL if cfg.vision is None else PIXEL_ROWS_PER_CALL
    obs = torch.zeros(ens.size, r_max, cfg.input_dim)
    noise = torch.zeros(ens.size, r_max, cfg.horizon, cfg.action_dim, device=dev)
    for m, (o, _, _) in enumerate(rows):
        gen = torch.Generator(dev).manual_seed(seed)
        obs[m, : len(o)] = o
        draw = torch.randn((len(o), *noise.shape[2:]), generator=gen, device=dev)
        noise[m, : len(o)] = draw * cfg.noise_scale
    decoded = torch.cat(
        [
            ens.sample(obs[:, s : s + rows_per_call].to(dev), noise[:, s : s + rows_per_call]).cpu()
            for s in range(0, r_max, rows_per_call)
        ],
        dim=1,
    )
    out = []
    for m, (o, chunks, demo_id) in enumerate(rows):
        err = (decoded[m, : len(o)] - chunks).abs().mean(dim=(1, 2))  # (R_m,)
        n = len(probe_episodes[m])
        total = torch.zeros(n).index_add_(0, demo_id, err)
        out.append(total / torch.bincount(demo_id, minlength=n).clamp(min=1))
    return out


def expansion_sampler(
    centres: np.ndarray | Tensor,
    n_total: int,
    radius: float,
    low: Sequence[float] | np.ndarray,
    high: Sequence[float] | np.ndarray,
    seed: int,
) -> np.ndarray | Tensor:
    """n_total conditions (n_total, d), uniform in the ball of `radius` around each centre (k, d),
    centres taken round-robin (point i uses centre i % k), then clipped to the box [low, high].

    Clipping projects onto the box, which never moves a point away from a centre inside it, so
    every point stays within `radius` of its centre. Returns the input's type (ndarray or Tensor).
    """
    c = np.asarray(centres.cpu() if isinstance(centres, Tensor) else centres, dtype=np.float64)
    lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] == 0:
        raise ValueError(f"centres: expected a non-empty (k, d) array, got shape {c.shape}")
    d = c.shape[1]
    for field, bound in (("low", lo), ("high", hi)):
        if bound.shape != (d,):
            raise ValueError(f"{field}: expected shape ({d},), got {bound.shape}")
    if np.any(lo > hi):
        raise ValueError(f"high: must be >= low everywhere, got low={lo}, high={hi}")
    if not np.isfinite(c).all():
        raise ValueError("centres: contains NaN or inf")
    if not radius >= 0:
        raise ValueError(f"radius: must be >= 0, got {radius}")
    if n_total < 0:
        raise ValueError(f"n_total: must be >= 0, got {n_total}")
    rng = np.random.default_rng(seed)
    direction = rng.standard_normal((n_total, d))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    # Uniform in a d-ball: the radius' CDF is (r / radius)^d.
    r = radius * rng.random((n_total, 1)) ** (1.0 / d)
    pts = np.clip(c[np.arange(n_total) % c.shape[0]] + r * direction, lo, hi)
    return torch.as_tensor(pts, dtype=centres.dtype) if isinstance(centres, Tensor) else pts
