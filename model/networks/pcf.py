"""PointConvFormer layer with viewpoint-invariant coordinates (spec 3.1; authors' PCFLayer).

A PCF layer maps features of N "dense" points to M "sparse" points, each of which aggregates K dense
neighbours: a WeightNet turns the neighbour's VI coordinates into 16 kernel weights, a guidance score
(one per head, from feature and position differences to a key) scales the neighbour's features, and the
weighted features are summed over K against the kernel weights (a PointConv), then projected. A max
over the neighbours' raw features is the shortcut.

Shapes below: B clouds, N dense points, M sparse points, K neighbours, C4 = out_channels / 4,
g = guidance_dim, w = weightnet_dim, h = heads.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.networks.gather import gather_flat, neighbour_reduce
from model.networks.norms import LinearBN
from model.networks.vi_coordinates import VI_CHANNELS, vi_coordinates_cf

GEO = 6  # geometry channels: xyz, normal


@dataclass(frozen=True)
class PCFConfig:
    """Sizes of one PCF layer that are not its channel counts (the authors' defaults).

    heads: guidance heads h; channel c of the C4 neighbour features is scaled by head (c mod h).
    guidance_dim: g, length of the feature part (and of the position part) of the guidance vector.
    weightnet_hidden: hidden widths of the WeightNet (12 -> 9 -> 16 -> w in the authors' layer).
    weightnet_dim: w, kernel weights per neighbour.
    """

    heads: int = 4
    guidance_dim: int = 32
    weightnet_hidden: tuple[int, ...] = (9, 16)
    weightnet_dim: int = 16


class WeightNet(nn.Module):
    """VI coordinates -> kernel weights: [... x 12] -> [... x w]; each layer Linear + BN + ReLU."""

    def __init__(self, in_channels: int, hidden: tuple[int, ...], out_channels: int) -> None:
        super().__init__()
        dims = (in_channels, *hidden, out_channels)
        self.layers = nn.ModuleList(LinearBN(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))

    def forward(self, x: Tensor) -> Tensor:  # noqa: D102
        for layer in self.layers:
            x = F.relu(layer(x), inplace=True)
        return x


class PCFLayer(nn.Module):
    """One PointConvFormer layer, dense (N points, in_channels) -> sparse (M points, out_channels).

    residual=True is the authors' M == N case (sparse = dense, neighbours from self_edges): the guidance
    key is the first (nearest other) neighbour's guidance vector. Otherwise the key is the max over K.
    """

    def __init__(self, in_channels: int, out_channels: int, cfg: PCFConfig, residual: bool) -> None:
        super().__init__()
        if out_channels % 4 or (out_channels // 4) % cfg.heads:
            raise ValueError(f"out_channels/4 ({out_channels}/4) must be a multiple of heads {cfg.heads}")
        c4, g = out_channels // 4, cfg.guidance_dim
        self.heads = cfg.heads
        self.guidance_dim = g
        self.weightnet_dim = cfg.weightnet_dim
        self.residual = residual
        self.position = LinearBN(VI_CHANNELS, g)  # pe = ReLU(BN(Linear 12 -> g))
        self.feature = LinearBN(in_channels, c4)  # fx = LeakyReLU0.1(BN(Linear Cin -> C4))
        self.guidance_feature = LinearBN(c4, g)  # gx = BN(Linear C4 -> g), no activation
        self.score_hidden = LinearBN(2 * g, 8)
        self.score = LinearBN(8, cfg.heads)
        self.weightnet = WeightNet(VI_CHANNELS, cfg.weightnet_hidden, cfg.weightnet_dim)
        self.project_hidden = LinearBN(c4 * cfg.weightnet_dim, out_channels // 2)
        self.project = LinearBN(out_channels // 2, out_channels)
        self.shortcut = LinearBN(in_channels, out_channels)
        heads = torch.arange(c4) % cfg.heads  # channel c -> head c mod h
        spread = (heads[None, :] == torch.arange(cfg.heads)[:, None]).float()  # [h x C4]
        self.register_buffer("head_of_channel", spread, persistent=False)

    def forward(
        self, dense_geo: Tensor, dense_feats: Tensor, sparse_geo: Tensor, nbr: Tensor | None
    ) -> Tensor:
        """Aggregate dense features at the sparse points.

        dense_geo [B x N x 6] (xyz, normal) and dense_feats [B x N x Cin] of the dense points;
        sparse_geo [B x M x 6] of the sparse points; nbr [B x M x K] int64 flat indices into the B*N dense
        points (gather.flat_index), or None for "every dense point is a neighbour" (then M = 1, K = N).
        Returns [B x M x Cout].

        Inside, per-pair tensors are matrices [P x C] with P = B*M*K rows in (cloud, centre, neighbour)
        order, viewed as [B*M x K x C] only where K is reduced: every Linear then is a 2-D GEMM with its
        bias fused (ONNX Gemm), which N-D MatMul + Add is not in ONNX Runtime.
        """
        g = self.guidance_dim
        m = int(sparse_geo.shape[1])  # static sizes, see gather.static_sizes
        k = int(dense_geo.shape[1]) if nbr is None else int(nbr.shape[-1])
        vi = self._vi(dense_geo, sparse_geo, nbr, k)  # [P x 12]
        pe = F.relu(self.position(vi), inplace=True)  # [P x g]
        fx = F.leaky_relu(self.feature(dense_feats.reshape(-1, int(dense_feats.shape[-1]))), 0.1)  # [BN x C4]
        gx = self.guidance_feature(fx)  # [BN x g]

        # Guidance score. The guidance vector is G = [gx[nbr], pe] (2g) and the first layer sees G - key.
        # That Linear splits over the two halves, and the gx half commutes with the gather, so it runs on
        # the N points (g -> 8) and only 8 channels are gathered; no [P x 2g] tensor is built.
        weight, bias = self.score_hidden.folded()  # [8 x 2g], [8]
        t = self._pairs(F.linear(gx, weight[:, :g]), nbr) + F.linear(pe, weight[:, g:])  # [P x 8]
        t = t.reshape(-1, k, 8)
        if self.residual:
            key = t[:, :1]  # the first (nearest other) neighbour's G, through the same Linear
        else:
            g_max = self._neighbour_max(gx, nbr, k)  # [BM x g]
            key = F.linear(torch.cat([g_max, pe.reshape(-1, k, g).amax(dim=1)], dim=-1), weight).unsqueeze(1)
        hidden = F.relu(self.score_hidden.normalize((t - key + bias).reshape(-1, 8)), inplace=True)
        score = torch.sigmoid(self.score(hidden))  # [P x h]

        # Channel c of the C4 neighbour features is scaled by head c mod h (the authors' interleave). The
        # [h x C4] 0/1 matrix spreads the scores over the channels: a tiny matmul and a same-shape product
        # are several times faster than a broadcast over a short axis (torch and ONNX Runtime alike).
        kernel = self.weightnet(vi)  # [P x w]
        f_nbr = self._pairs(fx, nbr) * (score @ self.head_of_channel)  # [P x C4]
        c4 = int(f_nbr.shape[-1])
        conv = torch.matmul(
            f_nbr.reshape(-1, k, c4).transpose(1, 2), kernel.reshape(-1, k, self.weightnet_dim)
        )
        out = self.project(
            F.relu(self.project_hidden(conv.reshape(-1, c4 * self.weightnet_dim)))
        )  # [BM x Cout]
        short = self.shortcut(self._neighbour_max(dense_feats, nbr, k))  # [BM x Cout]
        return F.leaky_relu(out + short, 0.1).reshape(-1, m, int(out.shape[-1]))

    @staticmethod
    def _vi(dense_geo: Tensor, sparse_geo: Tensor, nbr: Tensor | None, k: int) -> Tensor:
        """VI coordinates [P x 12], contiguous.

        The geometry is gathered channels first ([6 x P]), so that the elementwise ops of the VI transform
        run on contiguous tensors rather than on stride-6 views; one transposing copy at the end is cheaper
        than a Linear reading a transposed matrix (twice: position encoding and WeightNet).
        """
        centre = sparse_geo.reshape(-1, GEO).t().unsqueeze(-1)  # [6 x BM x 1]
        if nbr is None:
            neighbours = dense_geo.reshape(-1, GEO).t()  # all N points of each cloud (M = 1)
        else:
            neighbours = (
                dense_geo.reshape(-1, GEO).t().contiguous().index_select(1, nbr.reshape(-1))
            )  # [6 x P]
        vi = vi_coordinates_cf(centre, neighbours.reshape(GEO, -1, k))  # [12 x BM x K]
        return vi.reshape(VI_CHANNELS, -1).t().contiguous()

    @staticmethod
    def _neighbour_max(x: Tensor, nbr: Tensor | None, k: int) -> Tensor:
        """x [B x N x C] or [B*N x C] -> max over each neighbourhood [B*M x C] (K = k when nbr is None)."""
        c = int(x.shape[-1])
        if nbr is None:
            return x.reshape(-1, k, c).amax(dim=1)
        return neighbour_reduce(x, nbr, "max").reshape(-1, c)

    @staticmethod
    def _pairs(x: Tensor, nbr: Tensor | None) -> Tensor:
        """x [B*N x C] -> [P x C] at the neighbour table (or every point as one neighbourhood: x itself)."""
        return x if nbr is None else gather_flat(x, nbr)
