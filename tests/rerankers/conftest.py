"""Shared helpers of the reranker tests, handed out by the ``rr`` fixture (conftest modules are not
importable by name): a small config, random (non-zero) parameters, random taps and centres."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import pytest
import torch
from torch import nn

from model.rerankers import RerankerConfig

# Small enough that the naive CSCC (l_c on every pair) runs in milliseconds; every size differs from the
# others so a swapped axis shows up as a shape error.
SMALL = RerankerConfig(
    dense_dim=12,
    heads=2,
    head_dim=8,
    mlp_ratio=2.0,
    cscc_hidden=20,
    score_hidden=6,
    max_matches=30,
    num_centres=11,
    centre_knn=4,
)
SMALL_POINTS = 37


def randomize_(module: nn.Module, seed: int = 0, scale: float = 1.0, bias_std: float = 0.5) -> nn.Module:
    """Overwrite every parameter: matrices ~ N(0, scale^2 / fan_in), vectors and scalars ~ N(0, bias_std^2)
    (non-zero biases make l_c(0) != 0, so the masked-pair term is exercised)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            if p.dim() >= 2:
                p.copy_(torch.randn(p.shape, generator=gen) * scale / math.sqrt(p.shape[-1]))
            else:
                p.copy_(torch.randn(p.shape, generator=gen) * bias_std)
    return module


def random_tap(
    cfg: RerankerConfig, batch: int, points: int, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """tap [B x P x dense_dim] and centre_nbrs [B x M x K] (distinct neighbours per centre)."""
    gen = torch.Generator().manual_seed(seed)
    tap = torch.randn(batch, points, cfg.dense_dim, generator=gen)
    nbrs = torch.stack(
        [
            torch.stack(
                [torch.randperm(points, generator=gen)[: cfg.centre_knn] for _ in range(cfg.num_centres)]
            )
            for _ in range(batch)
        ]
    )
    return tap, nbrs


def random_centres(
    cfg: RerankerConfig, batch: int, n: int, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """query [B x M x centre_dim] and candidates [B x N x M x centre_dim] centre features."""
    gen = torch.Generator().manual_seed(seed)
    q = torch.randn(batch, cfg.num_centres, cfg.centre_dim, generator=gen)
    c = torch.randn(batch, n, cfg.num_centres, cfg.centre_dim, generator=gen)
    return q, c


@dataclass(frozen=True)
class Helpers:
    small: RerankerConfig
    small_points: int
    randomize: Callable[..., nn.Module]
    tap: Callable[..., tuple[torch.Tensor, torch.Tensor]]
    centres: Callable[..., tuple[torch.Tensor, torch.Tensor]]


@pytest.fixture(scope="session")
def rr() -> Helpers:
    return Helpers(SMALL, SMALL_POINTS, randomize_, random_tap, random_centres)
