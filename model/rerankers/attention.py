"""AttentionReranker: the "Attention" ablation (paper Table II): self- then cross-attention blocks in place
of SCC and CSCC. The paper gives no details beyond "a sequence of self-attention and cross-attention
blocks"; this is our definition:

    frame_features:  x_m = W_p mean_k tap[nbr[m, k]] + b_p     the tap projected to H*d and pooled to the
                     100 centres over their 20 neighbours (the same centres and map-store shape as SCC;
                     a linear map commutes with the mean, so it is applied after pooling, to 100 rows)
    score:           attn_self_layers pre-norm self-attention blocks on each frame (weights shared by
                     query and candidates), then attn_cross_layers bidirectional cross-attention blocks
                     (query <- candidate and candidate <- query, one set of weights, both sides updated
                     from the previous layer's values), then
                     r_s = sigmoid(MLP([mean_m query_m, mean_m candidate_m]))   2 H*d -> score_hidden -> 1

Each block: x <- x + W_o MHA(LN(x), LN(context)); x <- x + MLP(LN(x)) with H heads of d channels and an
MLP of int(H*d * attn_mlp_ratio) hidden units (GELU). The per-frame self-attention could run at ingestion
like SCC; it stays in ``score`` (recomputed for every candidate of every query) so the ablation pays for
its attention at rerank time, as in the paper's timing.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from model.networks.mlp import Mlp
from model.rerankers.base import Reranker, gather_centres, init_linear_weights
from model.rerankers.config import RerankerConfig


class AttentionBlock(nn.Module):
    """Pre-norm multi-head attention of x over a context (itself for self-attention) plus an MLP."""

    def __init__(self, dim: int, heads: int, mlp_hidden: int, cross: bool) -> None:
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(dim)
        # Self-attention reads its own normalised input; only cross-attention normalises a context.
        self.norm_context = nn.LayerNorm(dim) if cross else None
        self.to_q = nn.Linear(dim, dim)
        self.to_kv = nn.Linear(dim, 2 * dim)
        self.to_out = nn.Linear(dim, dim)
        self.norm_mlp = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, mlp_hidden, dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        """[B x L x H*d] -> [B x H x L x d]."""
        return x.unflatten(-1, (self.heads, -1)).transpose(1, 2)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        """x [B x L x D], context [B x S x D] (cross blocks only; self blocks take None) -> [B x L x D]."""
        h = self.norm(x)
        if self.norm_context is None:
            c = h
        else:
            if context is None:
                raise ValueError("a cross-attention block needs a context")
            c = self.norm_context(context)
        q = self._split(self.to_q(h))
        k, v = (self._split(t) for t in self.to_kv(c).chunk(2, dim=-1))
        att = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1]), dim=-1) @ v
        x = x + self.to_out(att.transpose(1, 2).flatten(-2))
        return x + self.mlp(self.norm_mlp(x))


class AttentionReranker(Reranker):
    """Self/cross-attention reranker (see the module docstring)."""

    def __init__(self, cfg: RerankerConfig) -> None:
        super().__init__(cfg)
        dim = cfg.centre_dim
        hidden = int(dim * cfg.attn_mlp_ratio)
        self.proj = nn.Linear(cfg.dense_dim, dim)
        self.self_blocks = nn.ModuleList(
            AttentionBlock(dim, cfg.heads, hidden, cross=False) for _ in range(cfg.attn_self_layers)
        )
        self.cross_blocks = nn.ModuleList(
            AttentionBlock(dim, cfg.heads, hidden, cross=True) for _ in range(cfg.attn_cross_layers)
        )
        self.head = Mlp(2 * dim, cfg.score_hidden, 1)
        init_linear_weights(self, cfg.init_std)

    def frame_features(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> torch.Tensor:
        """tap [B x P x C], centre_nbrs [B x M x K] int64 into P -> centres [B x M x H*d] (pre-attention)."""
        self._check_tap(tap, centre_nbrs)
        return self.proj(gather_centres(tap, centre_nbrs))

    def score(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """query [B x M x H*d], candidates [B x N x M x H*d] (frame_features) -> scores [B x N] in (0, 1)."""
        self._check_centres(query, candidates)
        b, n, m, dim = candidates.shape
        q, c = query, candidates.reshape(b * n, m, dim)
        for block in self.self_blocks:
            q, c = block(q), block(c)
        # The query's self-attention ran once; its N copies diverge in the cross blocks.
        q = q.unsqueeze(1).expand(b, n, q.shape[1], dim).reshape(b * n, q.shape[1], dim)
        for block in self.cross_blocks:
            q, c = block(q, c), block(c, q)
        pooled = torch.cat([q.mean(dim=1), c.mean(dim=1)], dim=-1)  # [B*N x 2 H*d]
        return torch.sigmoid(self.head(pooled)).view(b, n)
