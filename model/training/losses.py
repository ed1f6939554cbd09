"""Training losses (spec 5.1, 5.2, 11.5).

Global (per sample of 1 query, P positives, P negatives; d = 1 - cos):
    triplet  = mean_i max(d(a, p_i) - d(a, n_i) + margin, 0)        (positives paired with negatives)
    circle   = softplus(logsumexp(a_n (s_n - m) g) + logsumexp(-a_p (s_p - (1 - m)) g)),
               a_p = max((1 - m) - s_p, 0), a_n = max(s_n + m, 0), both detached (the authors' O_p = 1 - m)
    L_g      = 100 triplet + 0.01 circle, averaged over the batch.
Reranking (scores r in (0, 1) of query-candidate pairs, labels 1 = same place):
    "bce"        per-pair binary cross-entropy, averaged over pairs (the paper's Eq. 5, the default)
    "softmax_ce" the authors' code: -sum_{positives} log softmax(r) over each sample's candidates
                 (sigmoid scores used as logits, float targets), summed over the batch.
    "listwise"   -mean_{positives} log softmax(logit(r)) over each sample's candidates, averaged over the
                 batch: the same list-wise ranking objective on the scores' logits. It is invariant to
                 a common shift of a query's logits, so nothing pushes every score towards 1, which
                 is what "softmax_ce" does on the cpu reranker (all scores saturate to 1.0 and tie).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor

RerankLossKind = Literal["bce", "softmax_ce", "listwise"]
RERANK_LOSSES = ("bce", "softmax_ce", "listwise")


@dataclass(frozen=True)
class GlobalLossConfig:
    """Weights and margins of the global loss (spec 5.1: the CLI defaults 100 / 0.01, margin 0.2, gamma 1)."""

    triplet_weight: float = 100.0
    circle_weight: float = 0.01
    margin: float = 0.2
    circle_margin: float = 0.2
    circle_gamma: float = 1.0


def triplet_loss(anchor: Tensor, positives: Tensor, negatives: Tensor, margin: float = 0.2) -> Tensor:
    """anchor [B x D], positives [B x P x D], negatives [B x P x D] (unit vectors) -> [B] per-sample loss."""
    if positives.shape != negatives.shape:
        raise ValueError(f"triplet pairs positives with negatives: {positives.shape} vs {negatives.shape}")
    d_pos = 1.0 - torch.einsum("bd,bpd->bp", anchor, positives)
    d_neg = 1.0 - torch.einsum("bd,bpd->bp", anchor, negatives)
    return F.relu(d_pos - d_neg + margin).mean(dim=1)


def circle_loss(
    anchor: Tensor, positives: Tensor, negatives: Tensor, margin: float = 0.2, gamma: float = 1.0
) -> Tensor:
    """anchor [B x D], positives [B x P x D], negatives [B x Q x D] -> [B] circle loss (authors' form)."""
    s_p = torch.einsum("bd,bpd->bp", anchor, positives)
    s_n = torch.einsum("bd,bpd->bp", anchor, negatives)
    a_p = torch.clamp_min((1.0 - margin) - s_p.detach(), 0.0)
    a_n = torch.clamp_min(s_n.detach() + margin, 0.0)
    logit_n = a_n * (s_n - margin) * gamma
    logit_p = -a_p * (s_p - (1.0 - margin)) * gamma
    return F.softplus(torch.logsumexp(logit_n, dim=1) + torch.logsumexp(logit_p, dim=1))


def global_loss(
    anchor: Tensor, positives: Tensor, negatives: Tensor, cfg: GlobalLossConfig | None = None
) -> tuple[Tensor, dict[str, float]]:
    """L_g averaged over the batch, and its parts (floats) for the log. Shapes as triplet_loss."""
    cfg = GlobalLossConfig() if cfg is None else cfg
    trip = triplet_loss(anchor, positives, negatives, cfg.margin).mean()
    circ = circle_loss(anchor, positives, negatives, cfg.circle_margin, cfg.circle_gamma).mean()
    total = cfg.triplet_weight * trip + cfg.circle_weight * circ
    return total, {"triplet": float(trip.detach()), "circle": float(circ.detach())}


def rerank_loss(scores: Tensor, labels: Tensor, kind: RerankLossKind = "bce") -> Tensor:
    """scores [B x N] in (0, 1), labels [B x N] in {0, 1} -> scalar loss (see the module docstring)."""
    labels = labels.to(scores.dtype)
    if kind == "bce":
        eps = 1e-6
        return F.binary_cross_entropy(scores.clamp(eps, 1.0 - eps), labels)
    if kind == "softmax_ce":
        return -(labels * torch.log_softmax(scores, dim=1)).sum()
    if kind == "listwise":
        # The clamp bounds logit() where float32 sigmoid rounds to 0 or 1 (|logit| > ~16).
        logits = torch.logit(scores.clamp(1e-7, 1.0 - 1e-7))
        per_query = -(labels * torch.log_softmax(logits, dim=1)).sum(dim=1) / labels.sum(dim=1).clamp(min=1.0)
        return per_query.mean()
    raise ValueError(f"unknown rerank loss {kind!r}; use one of {RERANK_LOSSES}")
