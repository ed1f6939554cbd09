"""CentreMeanPool: the "Ours/SCC" ablation's stand-in for SCC (paper Table II, "without SCC").

    c_m = MLP(mean_k tap[nbr[m, k]])      MLP: C -> int(C * mlp_ratio) -> H*d (Linear, GELU, Linear)

Each centre sees only its own 20 neighbours: no q/v branches, no frame-wide similarity, no
aggregation of the frame's other points, which is exactly what SCC adds. The MLP mirrors SCC's output
MLP (same hidden width) so the ablation changes the clustering, not the capacity after it.
"""

from __future__ import annotations

import torch
from torch import nn

from model.networks.mlp import Mlp
from model.rerankers.base import gather_centres, init_linear_weights
from model.rerankers.config import RerankerConfig


class CentreMeanPool(nn.Module):
    """Mean of each centre's tap neighbours, then an MLP to the centre width."""

    def __init__(self, cfg: RerankerConfig) -> None:
        super().__init__()
        self.mlp = Mlp(cfg.dense_dim, cfg.mlp_hidden, cfg.centre_dim)
        init_linear_weights(self, cfg.init_std)

    def forward(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> torch.Tensor:
        """tap [B x P x C], centre_nbrs [B x M x K] int64 into P -> centres [B x M x H*d]."""
        return self.mlp(gather_centres(tap, centre_nbrs))
