"""The served reranker can learn from its first step: a score that varies with the candidate, and
gradients that reach SCC. With the authors' init on the cpu variant's narrow layers neither holds
(model/variants.py, CPU_RERANKER), which is what kept its reranking loss at the base rate."""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F

from model.rerankers import build_reranker
from model.variants import get_variant


def _inputs(dense_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """taps [9 x 300 x dense_dim] (a query and 8 candidates) and centre neighbours [9 x 100 x 20]."""
    g = torch.Generator().manual_seed(0)
    taps = F.leaky_relu(torch.randn(9, 300, dense_dim, generator=g), 0.2)
    nbrs = torch.randint(0, 300, (9, 100, 20), generator=g)
    return taps, nbrs


def _first_step(reranker_cfg) -> tuple[float, float]:  # noqa: ANN001
    """(std of the 8 scores, gradient norm of SCC's first layer) for one BCE step at init."""
    torch.manual_seed(0)
    reranker = build_reranker(reranker_cfg)
    taps, nbrs = _inputs(reranker_cfg.dense_dim)
    centres = reranker.frame_features(taps, nbrs)
    scores = reranker.score(centres[0:1], centres[1:].unsqueeze(0)).squeeze(0)
    labels = torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    F.binary_cross_entropy(scores, labels).backward()
    return float(scores.detach().std()), float(reranker.frame.q.weight.grad.norm())


def test_the_cpu_reranker_starts_with_a_varying_score_and_live_gradients() -> None:
    spread, grad = _first_step(get_variant("cpu").reranker)
    assert spread > 1e-2
    assert grad > 1e-5


def test_the_authors_init_on_the_same_layers_does_not() -> None:
    # The reason for CPU_RERANKER's init: the check above fails with trunc-normal(0.02) weights.
    authors = dataclasses.replace(get_variant("cpu").reranker, init_std=0.02, masked_pairs="lc_zero")
    spread, grad = _first_step(authors)
    assert spread < 1e-3
    assert grad < 1e-7
