"""CSCC's fast form: the same function as ``CSCC.naive_features`` with a GELU only for the kept pairs.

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

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import torch
import torch.nn.functional as F

if TYPE_CHECKING:
    from model.rerankers.cscc import CSCC

FirstLayer = Literal["split", "pairs"]
FIRST_LAYER: FirstLayer = "pairs"


def _rows(table: torch.Tensor, index: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """table [R x F], index [...] int64 into R -> [*shape x F] (shape = the index's shape)."""
    # The caller passes the shape with the candidate count read from the input tensor: sizes of
    # intermediate tensors are constant-folded by the ONNX exporter, which would pin N.
    return table.index_select(0, index.reshape(-1)).view(*shape, table.shape[-1])


def fast_features(
    m: CSCC, query: torch.Tensor, candidates: torch.Tensor, first_layer: FirstLayer = FIRST_LAYER
) -> torch.Tensor:
    """query [B x M_q x H*d], candidates [B x N x M_d x H*d] -> aggregated g [B x N x H*d]."""
    b, n, m_d = candidates.shape[0], candidates.shape[1], candidates.shape[2]
    m_q = query.shape[1]
    heads, d = m.heads, m.head_dim
    q_md = query.unflatten(-1, (heads, d))  # [B x M_q x H x d], the stored layout (no copy)
    c_md = candidates.unflatten(-1, (heads, d))  # [B x N x M_d x H x d]

    # beta2 shifts all pairs alike, so the top-k runs on alpha2 * cos; only the kept values get beta2 and
    # the sigmoid.
    top_logits, top = m.top_pairs(m.match_logits(query, candidates))  # [B x N x H x K]
    corr = torch.sigmoid(top_logits + m.beta)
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
    shape = (b, n, heads, m.max_matches)
    fc1, fc2 = m.l_c.fc1, m.l_c.fc2
    lq, ld = m.l_q(q_md), m.l_d(c_md)  # [B x M_q x H x d], [B x N x M_d x H x d]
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
    if m.masked_pairs == "lc_zero":
        summed = summed + F.gelu(fc1.bias) * (m_q * w_total - w_kept_total)
        bias_weight = m_q * w_total
    else:
        bias_weight = w_kept_total
    g = F.linear(summed, fc2.weight) + bias_weight * fc2.bias  # [B x N x H x d]
    return g.flatten(-2)
