"""FrameGroupNorm: GroupNorm with one group over a frame laid out points-first ([B x N x C])."""

from __future__ import annotations

import torch
from torch import nn


class FrameGroupNorm(nn.Module):
    """GroupNorm(1, C) for [B x N x C] tensors: one mean and (biased) variance over all N*C values of a
    frame, then a per-channel affine (the authors' ``model_utils.GroupNorm``, spec 3.2).

    Written out rather than transposing into nn.GroupNorm's [B x C x N] layout: the ONNX graph is a few
    reductions instead of transposes around an InstanceNormalization reshape.
    """

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [B x N x C] -> [B x N x C], normalised over (N, C) per frame."""
        mean = x.mean(dim=(1, 2), keepdim=True)
        var = (x - mean).pow(2).mean(dim=(1, 2), keepdim=True)
        return (x - mean) * torch.rsqrt(var + self.eps) * self.weight + self.bias
