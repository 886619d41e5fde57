"""The image encoder of a pixel policy: a small CNN with spatial-softmax keypoints (robomimic's
and Diffusion Policy's recipe, far smaller than their ResNet-18), stacked over ensemble members.

Activations are laid out (N, M * C, H, W), member m's channels the m-th block: every member's
convolution reads only its own block, its norms and keypoints too, the same property that makes
a stacked linear layer equal to M separate ones. Each camera's frame goes
through the same trunk (the cameras are rows of N); the keypoints of all cameras are projected
to the features the action head is conditioned on.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from policies.config import VisionSpec
from policies.model import StackedLinear, uniform_init_

GROUPS_OF = 1
"""Channels per GroupNorm group (robomimic replaces BatchNorm by GroupNorm: minibatch statistics
would tie a member's output to the rest of its batch); one channel a group is instance norm."""
LAYERS = ((5, 2), (3, 1), (3, 1))
"""(kernel, stride) of the trunk's convolutions: one downsampling, then two at that scale."""


class StackedConv2d(nn.Module):
    """M independent 2-D convolutions, 'same' padding, no bias: each
    is followed by a GroupNorm of one channel per group or by a spatial softmax, both blind to a
    per-channel constant, so a bias would get only rounding noise as its gradient, which Adam
    would blow up to full-size steps."""

    def __init__(self, members: int, c_in: int, c_out: int, kernel: int, stride: int = 1):
        super().__init__()
        self.stride, self.padding = stride, kernel // 2
        self.weight = nn.Parameter(torch.zeros(members, c_out, c_in, kernel, kernel))

    def forward(self, x: Tensor) -> Tensor:
        """x (N, M * c_in, H, W) -> (N, M * c_out, H', W'), one convolution per member: a
        grouped convolution's kernels change with the number of groups and round differently,
        which would make a trial's result depend on the size of its ensemble."""
        # Contiguous blocks: the kernel chosen, and its rounding, also depends on the strides.
        parts = x.unflatten(1, (self.weight.shape[0], -1)).unbind(1)
        convs = [
            F.conv2d(xm.contiguous(), w, None, self.stride, self.padding)
            for xm, w in zip(parts, self.weight, strict=True)
        ]
        return torch.cat(convs, dim=1)

    def init_member(self, m: int, generator: torch.Generator) -> None:
        uniform_init_(self.weight[m], self.weight[m, 0].numel(), generator)


class StackedGroupNorm(nn.Module):
    """GroupNorm of each member's channels with its own affine parameters."""

    def __init__(self, members: int, channels: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(members, channels))
        self.bias = nn.Parameter(torch.zeros(members, channels))

    def forward(self, x: Tensor) -> Tensor:
        """x (N, M * C, H, W) -> the same shape; groups never straddle two members."""
        groups = x.shape[1] // GROUPS_OF
        return F.group_norm(x, groups, self.weight.flatten(), self.bias.flatten())


def spatial_softmax(x: Tensor) -> Tensor:
    """x (N, C, H, W) -> (N, C, 2): each channel's softmax-weighted mean pixel position (x, y),
    in [-1, 1] across the image."""
    n, c, h, w = x.shape
    weights = x.flatten(2).softmax(dim=-1).view(n, c, h, w)
    ys = torch.linspace(-1.0, 1.0, h, device=x.device)
    xs = torch.linspace(-1.0, 1.0, w, device=x.device)
    return torch.stack([(weights.sum(2) * xs).sum(-1), (weights.sum(3) * ys).sum(-1)], dim=-1)


class VisionEncoder(nn.Module):
    """Frames (M, B, spec.pixels) of raw values 0..255 -> features (M, B, spec.features)."""

    def __init__(self, members: int, spec: VisionSpec) -> None:
        super().__init__()
        self.spec = spec
        widths = [3, *[spec.channels] * len(LAYERS)]
        self.convs = nn.ModuleList(
            StackedConv2d(members, c_in, c_out, k, s)
            for (k, s), c_in, c_out in zip(LAYERS, widths[:-1], widths[1:], strict=True)
        )
        self.norms = nn.ModuleList(StackedGroupNorm(members, spec.channels) for _ in LAYERS)
        self.keypoints = StackedConv2d(members, spec.channels, spec.keypoints, 1)
        self.project = StackedLinear(members, spec.cameras * spec.keypoints * 2, spec.features)

    @torch.no_grad()
    def init_member(self, m: int, generator: torch.Generator) -> None:
        """Member m's weights from `generator` (nn.Conv2d's and nn.Linear's default ranges)."""
        for conv in [*self.convs, self.keypoints]:
            conv.init_member(m, generator)
        fan_in = self.project.weight.shape[2]
        uniform_init_(self.project.weight[m], fan_in, generator)
        uniform_init_(self.project.bias[m], fan_in, generator)

    def crop(self, frames: Tensor, at: Tensor | None) -> Tensor:
        """frames (M, B, cameras, S, S, 3) -> (M, B, cameras, S - crop, S - crop, 3): the window
        whose top-left corner is `at` (M, B, cameras, 2) (row, column), or the centre one."""
        c = self.spec.crop
        side = self.spec.size - c
        if at is None:
            lo = c // 2
            return frames[:, :, :, lo : lo + side, lo : lo + side]
        span = torch.arange(side, device=frames.device)
        rows = (at[..., 0, None] + span)[..., :, None]  # (M, B, cameras, side, 1)
        cols = (at[..., 1, None] + span)[..., None, :]  # (M, B, cameras, 1, side)
        m, b, k = (torch.arange(n, device=frames.device) for n in frames.shape[:3])
        return frames[
            m[:, None, None, None, None], b[:, None, None, None], k[:, None, None], rows, cols
        ]

    def forward(self, pixels: Tensor, crop_at: Tensor | None = None) -> Tensor:
        """pixels (M, B, spec.pixels) raw 0..255 (any dtype), laid out (camera, row, column,
        channel); crop_at (M, B, cameras, 2) random crop corners in training, None: the centre
        crop -> features (M, B, spec.features)."""
        s = self.spec
        members, batch = pixels.shape[:2]
        frames = pixels.view(members, batch, s.cameras, s.size, s.size, 3)
        if s.crop:
            frames = self.crop(frames, crop_at)
        side = frames.shape[3]
        # Rows N = (batch, camera); channels M * 3 grouped by member, as the convolutions take.
        x = frames.permute(1, 2, 0, 5, 3, 4).reshape(batch * s.cameras, members * 3, side, side)
        x = x.float() / 127.5 - 1.0
        for conv, norm in zip(self.convs, self.norms, strict=True):
            x = F.silu(norm(conv(x)))
        points = spatial_softmax(self.keypoints(x))  # (batch * cameras, M * keypoints, 2)
        points = points.view(batch, s.cameras, members, s.keypoints * 2).permute(2, 0, 1, 3)
        return self.project(points.reshape(members, batch, -1), None)
