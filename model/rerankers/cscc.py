"""CSCC (Cross Source Context Cluster): query centres x candidate centres -> one local score per candidate.

Spec section 4 (the authors' ``CrossCluster.forward``). Centres are split into H heads of d channels
(head-major, as SCC writes them). For a query Q (M_q centres) and a candidate D (M_d centres), per head:

    C_ij  = sigmoid(beta2 + alpha2 * cos(Q_i, D_j))      on the raw SCC outputs       [M_q x M_d]
    keep the max_matches (500) largest of the M_q*M_d (10 000) entries, zero the rest (masked C)
    h_ij  = l_c([C_ij * l_q(Q_i), C_ij * l_d(D_j)])      l_q, l_d: d -> 128 -> d, l_c: 2d -> 128 -> d
    g_j   = sum_i h_ij / (1 + sum_i C_ij)
    g     = sum_j g_j / (1 + mean_i sum_j C_ij)                                           [d]
    concat heads -> l_f: H*d -> 128 -> 1 -> sigmoid = the local score r_s

alpha2 (init 1) and beta2 (init 0) are learned scalars shared by the heads; l_q, l_d, l_c are shared by
the heads too. Masked pairs have zero input to l_c, so in the authors' code each contributes l_c(0)
(zero only while the biases are zero); ``masked_pairs="excluded"`` drops them instead (the paper's
wording). The normalisers use the masked C in both modes.

Two implementations of the same function (RerankerConfig.cscc_impl):
    "naive": the literal form above, l_c on all M_q*M_d pairs (~1 GMAC and ~0.8 GB of activations
        per query-candidate pair at the paper size). Kept as the reference the fast form is tested
        against.
    "fast": ``CSCC.fast_features`` (spec 11.3, derivation in its docstring): masked pairs in closed form, l_c's first layer
        split into per-centre query and candidate parts, its second (linear) layer applied after the
        sums, so only the kept pairs cost a GELU.

Top-k: ``torch.topk`` over the flattened M_q*M_d pairs of each head and candidate, ranked on the
logits alpha2 * cos (``top_pairs``), which order the pairs as C does since beta2 is a common shift and
the sigmoid is increasing. Both implementations select there, so they keep the same pairs bit for bit.
Which of two equal correlations is kept is unspecified (ties have probability zero for continuous
features); ranking on logits only settles ties that float32 sigmoid would create by rounding two
different logits to one C.

Cost (paper size, one query x N candidates, torch CPU, see bench/bench_rerank_torch.py): the fast form is
~20-30x cheaper than the naive one; what is left is dominated by the top-k over 8 x 10 000 logits and
the 8 x 500 x 128 GELUs per candidate, both of which the exact function needs.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from model.networks.mlp import Mlp
from model.networks.unit_vectors import l2_normalize
from model.rerankers.base import init_linear_weights
from model.rerankers.config import RerankerConfig

FirstLayer = Literal["split", "pairs"]
FIRST_LAYER: FirstLayer = "pairs"


def _rows(table: torch.Tensor, index: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """table [R x F], index [...] int64 into R -> [*shape x F] (shape = the index's shape)."""
    # The caller passes the shape with the candidate count read from the input tensor: sizes of
    # intermediate tensors are constant-folded by the ONNX exporter, which would pin N.
    return table.index_select(0, index.reshape(-1)).view(*shape, table.shape[-1])


class CSCC(nn.Module):
    """Cross Source Context Cluster (see the module docstring)."""

    def __init__(self, cfg: RerankerConfig) -> None:
        super().__init__()
        self.heads, self.head_dim = cfg.heads, cfg.head_dim
        self.max_matches = cfg.max_matches
        self.masked_pairs = cfg.masked_pairs
        self.impl = cfg.cscc_impl
        d = cfg.head_dim
        self.alpha = nn.Parameter(torch.ones(1))
        self.beta = nn.Parameter(torch.zeros(1))
        self.l_q = Mlp(d, cfg.cscc_hidden, d)
        self.l_d = Mlp(d, cfg.cscc_hidden, d)
        self.l_c = Mlp(2 * d, cfg.cscc_hidden, d)
        self.l_f = Mlp(cfg.centre_dim, cfg.score_hidden, 1)
        init_linear_weights(self, cfg.init_std)

    def split_heads(self, x: torch.Tensor) -> torch.Tensor:
        """[... x M x H*d] -> [... x H x M x d]."""
        return x.unflatten(-1, (self.heads, self.head_dim)).transpose(-3, -2)

    def match_logits(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """alpha2 * cos(Q_i, D_j) per head: the correlation logits without beta2, which ranks the pairs.

        query [B x M_q x H*d], candidates [B x N x M_d x H*d] -> [B x N x H x M_q*M_d] (pair i*M_d + j).
        alpha2 scales the M_q normalised query centres rather than the M_q*M_d cosines.
        """
        heads, d = self.heads, self.head_dim
        qn = self.alpha * l2_normalize(query.unflatten(-1, (heads, d))).transpose(1, 2)
        cn = l2_normalize(candidates.unflatten(-1, (heads, d))).permute(0, 1, 3, 4, 2)
        return (qn.unsqueeze(1) @ cn).flatten(-2)  # [B x 1 x H x M_q x d] @ [B x N x H x d x M_d]

    def top_pairs(self, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """logits [... x M_q*M_d] (match_logits) -> (kept logits, kept pair indices), each [... x K].

        Ranked on the logits, which order the pairs as C = sigmoid(beta2 + logits) does; where float32
        sigmoid would round two different logits to one C, this breaks the tie (any choice among equal
        C is the literal top-k). Both implementations select here, so they keep the same pairs.
        """
        return logits.topk(self.max_matches, dim=-1, sorted=False)

    def naive_features(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """The literal form: query [B x M_q x H*d], candidates [B x N x M_d x H*d] -> g [B x N x H*d]."""
        b, n, m_d = candidates.shape[0], candidates.shape[1], candidates.shape[2]
        m_q = query.shape[1]
        logits = self.match_logits(query, candidates)  # [B x N x H x M_q*M_d]
        _, top = self.top_pairs(logits)
        # Sizes from the inputs, not zeros_like(logits): the ONNX tracer would freeze that into a constant.
        keep = torch.zeros(b, n, self.heads, m_q * m_d, dtype=logits.dtype, device=logits.device)
        keep = keep.scatter(-1, top, 1.0).unflatten(-1, (m_q, m_d))
        corr = torch.sigmoid(self.beta + logits).unflatten(-1, (m_q, m_d)) * keep  # masked C
        lq = self.l_q(self.split_heads(query)).unsqueeze(1).unsqueeze(-2)  # [B x 1 x H x M_q x 1 x d]
        ld = self.l_d(self.split_heads(candidates)).unsqueeze(-3)  # [B x N x H x 1 x M_d x d]
        w = corr.unsqueeze(-1)
        pair = torch.cat([w * lq, w * ld], dim=-1)  # both already [B x N x H x M_q x M_d x d]
        h = self.l_c(pair)  # [B x N x H x M_q x M_d x d]
        if self.masked_pairs == "excluded":
            h = h * keep.unsqueeze(-1)
        g_j = h.sum(dim=-3) / (1.0 + corr.sum(dim=-2)).unsqueeze(-1)  # [B x N x H x M_d x d]
        g = g_j.sum(dim=-2) / (1.0 + corr.sum(dim=-1).mean(dim=-1)).unsqueeze(-1)  # [B x N x H x d]
        return g.flatten(-2)

    def fast_features(
        self, query: torch.Tensor, candidates: torch.Tensor, first_layer: FirstLayer = FIRST_LAYER
    ) -> torch.Tensor:
        """query [B x M_q x H*d], candidates [B x N x M_d x H*d] -> aggregated g [B x N x H*d]: the same
        function as ``naive_features`` with a GELU only for the kept pairs.

        Derivation (per head; l_c = W2 GELU(W1 x + b1) + b2, W1 = [W1a | W1b] split at the query/candidate halves
        of the concatenated input, C the masked correlation, kept set P with |P| = max_matches):

            pre_ij = W1 [C_ij l_q(Q_i), C_ij l_d(D_j)] + b1 = C_ij (A_i + B_j) + b1,
                     A = W1a l_q(Q) (once per query centre), B = W1b l_d(D) (once per candidate centre)
            masked pair: C_ij = 0, so h_ij = l_c(0) = W2 GELU(b1) + b2
            g = sum_j w_j sum_i h_ij,   w_j = 1 / ((1 + s_j) (1 + sum_ij C_ij / M_q)),   s_j = sum_i C_ij

        Because W2 is linear it commutes with the weighted sums:

            "lc_zero":  g = W2 [ sum_{(i,j) in P} w_j GELU(pre_ij) + GELU(b1) sum_j w_j (M_q - k_j) ] + b2 M_q sum_j w_j
            "excluded": g = W2 [ sum_{(i,j) in P} w_j GELU(pre_ij) ]                                 + b2 sum_j w_j k_j

        with k_j the kept pairs in column j, so sum_j w_j k_j = sum_{(i,j) in P} w_j. Only the 500 kept pairs per
        head and candidate cost a GELU (500 x 128), then a 1 x 500 by 500 x 128 product and one W2, instead of
        l_c on all 10 000 pairs (~1 GMAC per query-candidate pair -> ~0.03 GMAC).

        pre_ij for the kept pairs can be formed two ways (``first_layer``), both exact:
            "split": gather the 128-d rows A_i and B_j, then C_ij (A_i + B_j) + b1 (spec 11.3: no matrix product
                per pair, but five passes over the 500 x 128 values per head: two gathers, add, scale, bias);
            "pairs": gather the 32-d rows l_q(Q_i) and l_d(D_j) (one gather from a stacked table, a quarter of
                the bytes), scale by C_ij, then one (K x 64) x (64 x 128) product with the bias (and, in ONNX
                Runtime, the GELU) fused into it. More MACs (64 per value), fewer bytes moved.
        ``bench/bench_rerank_torch.py`` times both; CSCC uses FIRST_LAYER.

        ONNX: TopK, Gather on axis 0 (row copies, with flattened offsets rather than an index expanded over
        the channels), ScatterElements with add (opset >= 16), MatMul; the candidate count N stays dynamic.
        """
        b, n, m_d = candidates.shape[0], candidates.shape[1], candidates.shape[2]
        m_q = query.shape[1]
        heads, d = self.heads, self.head_dim
        q_md = query.unflatten(-1, (heads, d))  # [B x M_q x H x d], the stored layout (no copy)
        c_md = candidates.unflatten(-1, (heads, d))  # [B x N x M_d x H x d]

        # beta2 shifts all pairs alike, so the top-k runs on alpha2 * cos; only the kept values get beta2 and
        # the sigmoid.
        top_logits, top = self.top_pairs(self.match_logits(query, candidates))  # [B x N x H x K]
        corr = torch.sigmoid(top_logits + self.beta)
        i = torch.div(top, m_d, rounding_mode="floor")
        j = top - i * m_d

        # Normalisers: column sums s_j of the masked C, and 1 + mean_i of its row sums.
        col = torch.zeros(b, n, heads, m_d, dtype=corr.dtype, device=corr.device).scatter_add(-1, j, corr)
        norm = 1.0 + corr.sum(dim=-1, keepdim=True) / m_q  # [B x N x H x 1]
        w = 1.0 / ((1.0 + col) * norm)  # [B x N x H x M_d]
        w_kept = w.gather(-1, j)  # [B x N x H x K]

        # Per-centre tables in the centres' own [.. x M x H x F] layout, so no head transpose is needed:
        # row (frame * M + centre) * H + head. The query's table is shared by its N candidates.
        dev = top.device
        head = torch.arange(heads, device=dev).view(1, 1, heads, 1)
        a_row = (torch.arange(b, device=dev).view(b, 1, 1, 1) * m_q + i) * heads + head
        b_row = (torch.arange(b * n, device=dev).view(b, n, 1, 1) * m_d + j) * heads + head
        shape = (b, n, heads, self.max_matches)
        fc1, fc2 = self.l_c.fc1, self.l_c.fc2
        lq, ld = self.l_q(q_md), self.l_d(c_md)  # [B x M_q x H x d], [B x N x M_d x H x d]
        if first_layer == "split":
            a = F.linear(lq, fc1.weight[:, :d]).flatten(0, -2)  # A rows [B*M_q*H x hidden]
            bc = F.linear(ld, fc1.weight[:, d:]).flatten(0, -2)  # B rows [B*N*M_d*H x hidden]
            pre = corr.unsqueeze(-1) * (_rows(a, a_row, shape) + _rows(bc, b_row, shape)) + fc1.bias
        else:
            # One gather of both halves: rows of the stacked [l_q table; l_d table], the query row then the
            # candidate row of each pair, which lie side by side as the 2d-wide input of l_c.
            table = torch.cat([lq.flatten(0, -2), ld.flatten(0, -2)], dim=0)
            pair_rows = torch.stack([a_row, b_row + b * m_q * heads], dim=-1)
            pair = table.index_select(0, pair_rows.reshape(-1)).view(*shape, 2 * d)
            pre = fc1(corr.unsqueeze(-1) * pair)
        summed = (w_kept.unsqueeze(-2) @ F.gelu(pre)).squeeze(-2)  # [B x N x H x hidden]

        w_total = w.sum(dim=-1, keepdim=True)  # sum_j w_j
        w_kept_total = w_kept.sum(dim=-1, keepdim=True)  # sum_j w_j k_j
        if self.masked_pairs == "lc_zero":
            summed = summed + F.gelu(fc1.bias) * (m_q * w_total - w_kept_total)
            bias_weight = m_q * w_total
        else:
            bias_weight = w_kept_total
        g = F.linear(summed, fc2.weight) + bias_weight * fc2.bias  # [B x N x H x d]
        return g.flatten(-2)

    def features(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """query [B x M_q x H*d], candidates [B x N x M_d x H*d] -> aggregated g [B x N x H*d]."""
        if self.impl == "naive":
            return self.naive_features(query, candidates)
        return self.fast_features(query, candidates)

    def forward(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """Local scores.

        query [B x M_q x H*d]: the query frame's SCC centres (100 x 256).
        candidates [B x N x M_d x H*d]: N candidate frames' SCC centres per query.
        Returns scores [B x N] in (0, 1), higher = more likely the same place.
        """
        return torch.sigmoid(self.l_f(self.features(query, candidates))).squeeze(-1)
