"""UncorrelatedCSCC: the "Ours/Correlation" ablation (paper Table II, "without the correlation matrix").

CSCC with the correlation removed (spec 4, last line: "plain mean over all pairs"). Per head:

    h_ij = l_c([l_q(Q_i), l_d(D_j)])                   every one of the M_q x M_d pairs, unweighted
    g    = mean_{i,j} h_ij                              (no top-k, no alpha2/beta2, no 1 + sum C normalisers)
    concat heads -> l_f -> sigmoid

l_q, l_d, l_c, l_f are CSCC's. Computed in the split form (l_c's first layer per centre, its second
layer after the mean: g = W2 mean_ij GELU(A_i + B_j + b1) + b2), which is the literal form
rearranged; there is no closed form for the GELU, so this costs M_q * M_d * 128 GELUs per head and
candidate (~10 M per pair) and as many floats of activations.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from model.networks.mlp import Mlp
from model.rerankers.base import init_linear_weights
from model.rerankers.config import RerankerConfig


class UncorrelatedCSCC(nn.Module):
    """CSCC without the correlation matrix (see the module docstring)."""

    def __init__(self, cfg: RerankerConfig) -> None:
        super().__init__()
        self.heads, self.head_dim = cfg.heads, cfg.head_dim
        d = cfg.head_dim
        self.l_q = Mlp(d, cfg.cscc_hidden, d)
        self.l_d = Mlp(d, cfg.cscc_hidden, d)
        self.l_c = Mlp(2 * d, cfg.cscc_hidden, d)
        self.l_f = Mlp(cfg.centre_dim, cfg.score_hidden, 1)
        init_linear_weights(self, cfg.init_std)

    def split_heads(self, x: torch.Tensor) -> torch.Tensor:
        """[... x M x H*d] -> [... x H x M x d]."""
        return x.unflatten(-1, (self.heads, self.head_dim)).transpose(-3, -2)

    def features(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """query [B x M_q x H*d], candidates [B x N x M_d x H*d] -> g [B x N x H*d]."""
        d = self.head_dim
        fc1, fc2 = self.l_c.fc1, self.l_c.fc2
        a = F.linear(self.l_q(self.split_heads(query)), fc1.weight[:, :d], fc1.bias)  # [B x H x M_q x hid]
        bc = F.linear(self.l_d(self.split_heads(candidates)), fc1.weight[:, d:])  # [B x N x H x M_d x hid]
        pre = a.unsqueeze(1).unsqueeze(-2) + bc.unsqueeze(-3)  # [B x N x H x M_q x M_d x hid]
        g = F.linear(F.gelu(pre).mean(dim=(-3, -2)), fc2.weight, fc2.bias)  # [B x N x H x d]
        return g.flatten(-2)

    def forward(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """query [B x M_q x H*d], candidates [B x N x M_d x H*d] -> scores [B x N] in (0, 1)."""
        return torch.sigmoid(self.l_f(self.features(query, candidates))).squeeze(-1)
