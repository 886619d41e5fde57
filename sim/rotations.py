"""Batched rotation helpers in torch (rotation matrices act on column vectors)."""

from __future__ import annotations

import torch


def yaw_quat(yaw: torch.Tensor) -> torch.Tensor:
    """(W,) yaw -> (W, 4) MuJoCo quaternion (w, x, y, z) about world z."""
    h = 0.5 * yaw
    zero = torch.zeros_like(h)
    return torch.stack([torch.cos(h), zero, zero, torch.sin(h)], dim=-1)


def rot_z(yaw: torch.Tensor) -> torch.Tensor:
    """(W,) -> (W, 3, 3) rotation about world z."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).reshape(*yaw.shape, 3, 3)


def quat_to_mat(q: torch.Tensor) -> torch.Tensor:
    """(W, 4) unit quaternion (w, x, y, z) -> (W, 3, 3)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


def mat_to_rot6d(r: torch.Tensor) -> torch.Tensor:
    """(W, 3, 3) -> (W, 6): the first two columns, a continuous orientation encoding."""
    return torch.cat([r[..., :, 0], r[..., :, 1]], dim=-1)


def log_map(r: torch.Tensor) -> torch.Tensor:
    """(W, 3, 3) rotation -> (W, 3) axis-angle vector (angle < pi)."""
    cos = ((r.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1 + 1e-7, 1 - 1e-7)
    angle = torch.acos(cos)
    axis = torch.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]],
        dim=-1,
    )
    # angle / (2 sin angle) -> 1/2 as angle -> 0; the series keeps small rotations exact.
    scale = torch.where(angle < 1e-4, 0.5 + angle**2 / 12, angle / (2 * torch.sin(angle)))
    return axis * scale[..., None]


def exp_map(v: torch.Tensor) -> torch.Tensor:
    """(W, 3) axis-angle -> (W, 3, 3) (Rodrigues)."""
    angle = v.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    k = v / angle
    kx, ky, kz = k.unbind(-1)
    zero = torch.zeros_like(kx)
    kmat = torch.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], dim=-1).reshape(
        *v.shape[:-1], 3, 3
    )
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand_as(kmat)
    s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    return eye + s * kmat + (1 - c) * kmat @ kmat
