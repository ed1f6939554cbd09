"""Context-cluster block with FPS centres (spec 3.2; authors' clusters.Cluster and ClusterBlock).

Points of one level are grouped around the centres of the next pyramid level: each centre's query and
value are the means over its kNN (E[m], the centre itself excluded), each point joins the centre it is
most similar to (hard arg-max, per head), a centre aggregates its members' values, and sends the result
back to them. Shapes: B clouds, N points, M centres, K neighbours per centre, H heads, D head_dim.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.networks.gather import neighbour_reduce
from model.networks.mlp import Mlp, init_linear
from model.networks.norms import CloudGroupNorm
from model.networks.unit_vectors import l2_normalize


def hard_assignment(logits: Tensor) -> tuple[Tensor, Tensor]:
    """Each point keeps only its most similar centre: exactly one per point (the first on ties).

    logits [B x H x N x M] (points x centres; any increasing function of the similarity) ->
    (best [B x H x N] int64 centre of each point, top [B x H x N] its logit). Reducing over the last
    axis is ~2x faster on CPU than over the centre axis of the spec's [M x N] layout.
    """
    top, best = logits.max(dim=-1)
    return best, top


class ContextCluster(nn.Module):
    """The token mixer: x [B x N x d] -> [B x N x d]."""

    def __init__(self, dim: int, heads: int, head_dim: int) -> None:
        super().__init__()
        hidden = heads * head_dim
        self.heads, self.head_dim = heads, head_dim
        # q and v share one matmul; GroupNorm with 2 groups is exactly a GroupNorm(1) on q and one on v.
        self.qv = nn.Linear(dim, 2 * hidden)
        self.qv_norm = CloudGroupNorm(2 * hidden, groups=2)
        self.alpha = nn.Parameter(torch.ones(1))
        self.beta = nn.Parameter(torch.zeros(1))
        self.proj = nn.Linear(hidden, dim)
        init_linear(self.qv)
        init_linear(self.proj)

    def forward(self, x: Tensor, centres: Tensor) -> Tensor:
        """x [B x N x d]; centres [B x M x K] int64, each centre's neighbours as flat indices into the B*N
        points (gather.flat_index). Returns [B x N x d].
        """
        h, dh = self.heads, self.head_dim
        n, m = int(x.shape[1]), int(centres.shape[1])  # static: see gather.static_sizes
        qv = self.qv_norm(F.leaky_relu(self.qv(x), 0.2))  # [B x N x 2HD]
        qv_c = neighbour_reduce(qv, centres, "mean")  # centre query and value [B x M x 2HD]
        q, v = qv.reshape(-1, n, 2, h, dh).permute(2, 0, 3, 1, 4).unbind(0)  # [B x H x N x D] each
        q_c, v_c = qv_c.reshape(-1, m, 2, h, dh).permute(2, 0, 3, 1, 4).unbind(0)  # [B x H x M x D] each

        # S = sigmoid(beta + alpha cos) is increasing in alpha cos, so the arg-max centre is found on
        # alpha cos and the sigmoid is taken of the N winners only: S itself [M x N] is never built.
        # The layout is [points x centres] (S transposed) so the arg-max reduces the last axis.
        q_hat = l2_normalize(q) * self.alpha  # alpha scales N x D values instead of N x M
        logits = torch.matmul(q_hat, l2_normalize(q_c).transpose(2, 3))  # alpha cos [B x H x N x M]
        best, top = hard_assignment(logits)  # [B x H x N] each
        s_best = torch.sigmoid(self.beta + top).unsqueeze(-1)  # S-hat[m*(n), n] [B x H x N x 1]

        # S-hat has one non-zero per point, so S-hat @ v and S-hat @ 1 are scatter-adds of (s v, s) into
        # each point's centre: N x (D+1) additions instead of a dense [M x N] mask and matmul. Scattered
        # onto [v_c, 0], the sums are directly the numerator v_c + S-hat v and the count S-hat 1.
        members = torch.cat([v * s_best, s_best], dim=-1)  # [B x H x N x D+1]
        index = best.unsqueeze(-1).repeat(1, 1, 1, dh + 1)  # repeat, not expand: a constant ONNX Tile
        sums = F.pad(v_c, (0, 1)).scatter_add(2, index, members)  # [B x H x M x D+1]
        centre = sums[..., :dh] / (1.0 + sums[..., dh:])  # c_m [B x H x M x D]

        # Dispatch: out_n = S-hat[m*(n), n] * c[m*(n)], a gather rather than a dense [N x M] matmul.
        out = torch.gather(centre, 2, index[..., :dh]) * s_best  # [B x H x N x D]
        return self.proj(out.permute(0, 2, 1, 3).reshape(-1, n, h * dh))


class ClusterBlock(nn.Module):
    """x <- x + ls1 * Cluster(GN(x)); x <- x + ls2 * Mlp(GN(x)). x [B x N x d] -> [B x N x d]."""

    def __init__(self, dim: int, heads: int, head_dim: int, mlp_ratio: float, layer_scale: float) -> None:
        super().__init__()
        self.norm1 = CloudGroupNorm(dim)
        self.cluster = ContextCluster(dim, heads, head_dim)
        self.norm2 = CloudGroupNorm(dim)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.layer_scale1 = nn.Parameter(torch.full((dim,), layer_scale))
        self.layer_scale2 = nn.Parameter(torch.full((dim,), layer_scale))

    def forward(self, x: Tensor, centres: Tensor) -> Tensor:
        """x [B x N x d], centres [B x M x K] flat indices into the B*N points -> [B x N x d]."""
        x = x + self.layer_scale1 * self.cluster(self.norm1(x), centres)
        return x + self.layer_scale2 * self.mlp(self.norm2(x))


class ClusterStage(nn.Module):
    """`depth` ClusterBlocks sharing one centre table, then GroupNorm(1).

    x [B x N x d], centres [B x M x K] flat indices into the B*N points -> [B x N x d].
    The authors also keep a block's pre-mask similarity for their r2former reranker; CSCPR does not use it.
    """

    def __init__(
        self, dim: int, heads: int, head_dim: int, depth: int, mlp_ratio: float, layer_scale: float
    ) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            ClusterBlock(dim, heads, head_dim, mlp_ratio, layer_scale) for _ in range(depth)
        )
        self.norm = CloudGroupNorm(dim)

    def forward(self, x: Tensor, centres: Tensor) -> Tensor:  # noqa: D102
        for block in self.blocks:
            x = block(x, centres)
        return self.norm(x)
