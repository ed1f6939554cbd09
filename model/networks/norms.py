"""Normalisations over point clouds: batch norm pooled over every point of the batch, group norm per cloud.

Tensors are channels-last ([B x N x C], [B x M x K x C]), as the per-point Linears want them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.networks.gather import exporting
from model.networks.mlp import init_linear


class PointBatchNorm(nn.BatchNorm1d):
    """BatchNorm over every leading position: x [... x C] -> [... x C].

    Statistics pool all points (and all neighbours) of all clouds of the batch, as the authors' BN1d over
    [B x C x M] and BN2d over [B x C x M x K] do. Training needs more than one position in total.
    """

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102 (shapes in the class docstring)
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


class LinearBN(nn.Module):
    """Linear followed by PointBatchNorm; x [... x Cin] -> [... x Cout].

    In eval mode the BN is folded into the Linear (one matmul, no separate normalisation pass over a
    [M x K x C] tensor, and the ONNX graph holds a plain MatMul + Add after constant folding).
    folded() and normalize() let a caller split the matmul (see PCFLayer's guidance score) and still get
    the same function: y = normalize(x @ weight.T + bias) with (weight, bias) = folded().
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels)
        self.bn = PointBatchNorm(out_channels)
        init_linear(self.linear)
        # Folded (weight, bias) of the last eval forward without autograd, with the tensors and versions
        # they were computed from: a small model spends more time folding than multiplying otherwise.
        self._fold_cache: tuple[tuple[tuple[Tensor, int], ...], Tensor, Tensor] | None = None

    def _folding(self) -> bool:
        return not self.training and self.bn.track_running_stats and self.bn.running_var is not None

    def _sources(self) -> tuple[Tensor, ...]:
        bn = self.bn
        assert bn.running_mean is not None and bn.running_var is not None
        return (self.linear.weight, self.linear.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var)

    def _fold(self) -> tuple[Tensor, Tensor]:
        weight, bias, gamma, beta, mean, var = self._sources()
        scale = gamma * torch.rsqrt(var + self.bn.eps)
        return weight * scale[:, None], (bias - mean) * scale + beta

    def folded(self) -> tuple[Tensor, Tensor]:
        """(weight [Cout x Cin], bias [Cout]): the Linear's, with the running-stat BN folded in eval mode."""
        if not self._folding():
            return self.linear.weight, self.linear.bias
        if torch.is_grad_enabled() or exporting():
            return self._fold()  # differentiable, or recorded as a graph of initialisers to fold
        key = tuple((t, t._version) for t in self._sources())
        cache = self._fold_cache
        if cache is None or any(
            a is not b or va != vb for (a, va), (b, vb) in zip(cache[0], key, strict=True)
        ):
            with torch.inference_mode(False):  # plain tensors, usable outside inference mode too
                cache = (key, *self._fold())
            self._fold_cache = cache
        return cache[1], cache[2]

    def normalize(self, y: Tensor) -> Tensor:
        """The BN applied after x @ weight.T + bias (identity when folded): [... x Cout] -> [... x Cout]."""
        return y if self._folding() else self.bn(y)

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        weight, bias = self.folded()
        return self.normalize(F.linear(x, weight, bias))


class CloudGroupNorm(nn.Module):
    """GroupNorm per cloud with a per-channel affine: x [B x N x C] -> [B x N x C].

    groups=1 is the authors' GroupNorm(1): one mean and variance over all C x N values of a cloud.
    groups=2 normalises the two channel halves separately, which is exactly two GroupNorm(1) layers side
    by side (used for the fused query/value projection of the context cluster).
    """

    def __init__(self, channels: int, groups: int = 1, eps: float = 1e-5) -> None:
        super().__init__()
        if channels % groups:
            raise ValueError(f"channels {channels} not divisible by groups {groups}")
        self.groups = groups
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        # Two passes in the channels-last layout (per-channel column sums, then the centred squares):
        # numerically as stable as torch's kernel and ~1.7x faster than F.group_norm on a transposed view
        # plus the copies back; every op is a plain ONNX op (no GroupNormalization version issues).
        c = int(x.shape[-1])
        g, cg = self.groups, c // self.groups
        if g == 1:
            mean = x.mean(dim=1, keepdim=True).mean(dim=-1, keepdim=True)  # [B x 1 x 1]
            centred = x - mean
            var = (centred * centred).mean(dim=1, keepdim=True).mean(dim=-1, keepdim=True)
            return torch.addcmul(self.bias, centred, torch.rsqrt(var + self.eps) * self.weight)
        mean = x.mean(dim=1).reshape(-1, g, 1, cg).mean(dim=-1, keepdim=True)  # [B x G x 1 x 1]
        centred = x - mean.repeat(1, 1, 1, cg).reshape(-1, 1, c)
        var = (centred * centred).mean(dim=1).reshape(-1, g, 1, cg).mean(dim=-1, keepdim=True)
        scale = torch.rsqrt(var + self.eps).repeat(1, 1, 1, cg).reshape(-1, 1, c) * self.weight
        return torch.addcmul(self.bias, centred, scale)
