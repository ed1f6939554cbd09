"""PointReducer (spec 3.1, authors' context_cluster.PointReducer): downsample with one PCF, refine with more.

One PCF maps level s (dense) to level s+1 through edges[s]; `residual_blocks` PCFs then work within
level s+1 through self_edges[s] (Cout -> Cout). No normalisation between them.
"""

from __future__ import annotations

from torch import Tensor, nn

from model.networks.pcf import PCFConfig, PCFLayer


class PointReducer(nn.Module):
    """Level s features (Cin) -> level s+1 features (Cout)."""

    def __init__(self, in_channels: int, out_channels: int, cfg: PCFConfig, residual_blocks: int) -> None:
        super().__init__()
        self.down = PCFLayer(in_channels, out_channels, cfg, residual=False)
        self.blocks = nn.ModuleList(
            PCFLayer(out_channels, out_channels, cfg, residual=True) for _ in range(residual_blocks)
        )

    def forward(
        self, dense_geo: Tensor, dense_feats: Tensor, sparse_geo: Tensor, edges: Tensor, self_edges: Tensor
    ) -> Tensor:
        """dense_geo [B x N x 6], dense_feats [B x N x Cin], sparse_geo [B x M x 6],
        edges [B x M x K] flat into the B*N dense points, self_edges [B x M x K'] flat into the B*M sparse
        points -> [B x M x Cout]."""
        x = self.down(dense_geo, dense_feats, sparse_geo, edges)
        for block in self.blocks:
            x = block(sparse_geo, x, sparse_geo, self_edges)
        return x
