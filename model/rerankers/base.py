"""Reranker: the interface every reranker kind implements, and the authors' weight init.

See the package docstring (``model/rerankers/__init__.py``) for the contract.
"""

from __future__ import annotations

import torch
from torch import nn

from model.networks.mlp import init_linear
from model.rerankers.config import RerankerConfig


def init_linear_weights(module: nn.Module, std: float | None) -> None:
    """Truncated-normal weights and zero biases on every nn.Linear below module: std `std` (the
    authors' ``Model._init_weights``) or, when None, 1/sqrt(fan_in) per layer (see
    RerankerConfig.init_std). Zero biases make l_c(0) = 0 at init, so masked CSCC pairs contribute
    nothing until training moves the biases."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            init_linear(m, m.in_features**-0.5 if std is None else std)


def gather_centres(points: torch.Tensor, centre_nbrs: torch.Tensor) -> torch.Tensor:
    """Mean of each centre's neighbours.

    points [B x P x C] features of the tap points; centre_nbrs [B x M x K] int64 indices into P.
    Returns [B x M x C], the mean over K.
    """
    b, p, c = points.shape
    m, k = centre_nbrs.shape[1], centre_nbrs.shape[2]
    # One row gather on the flattened batch (ONNX Gather on axis 0 copies rows) rather than a
    # GatherElements with an index expanded over C.
    offsets = torch.arange(b, device=points.device, dtype=centre_nbrs.dtype).view(-1, 1, 1) * p
    rows = points.reshape(b * p, c).index_select(0, (centre_nbrs + offsets).reshape(-1))
    return rows.view(b, m, k, c).mean(dim=2)


class Reranker(nn.Module):
    """Base class: ``frame_features`` once per frame, ``score`` once per query and batch of candidates."""

    cfg: RerankerConfig

    def __init__(self, cfg: RerankerConfig) -> None:
        super().__init__()
        self.cfg = cfg

    @property
    def centre_dim(self) -> int:
        """Width of a centre feature (heads * head_dim = 256 in the paper configuration)."""
        return self.cfg.centre_dim

    def frame_features(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> torch.Tensor:
        """tap [B x P x dense_dim] (P = 300 level-2 points), centre_nbrs [B x M x K] int64 into P
        (M = 100 centres, K = 20) -> centres [B x M x centre_dim]."""
        raise NotImplementedError

    def score(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """query [B x M x centre_dim], candidates [B x N x M x centre_dim] -> scores [B x N] in (0, 1)."""
        raise NotImplementedError

    def forward(self, query: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """= score: query [B x M x centre_dim], candidates [B x N x M x centre_dim] -> scores [B x N]."""
        return self.score(query, candidates)

    def _check_tap(self, tap: torch.Tensor, centre_nbrs: torch.Tensor) -> None:
        if tap.dim() != 3 or tap.shape[-1] != self.cfg.dense_dim:
            raise ValueError(f"tap must be [B x P x {self.cfg.dense_dim}], got {tuple(tap.shape)}")
        if centre_nbrs.dim() != 3 or centre_nbrs.dtype != torch.int64:
            raise ValueError(
                f"centre_nbrs must be [B x M x K] int64, got {tuple(centre_nbrs.shape)} {centre_nbrs.dtype}"
            )

    def _check_centres(self, query: torch.Tensor, candidates: torch.Tensor) -> None:
        d = self.cfg.centre_dim
        if query.dim() != 3 or query.shape[-1] != d:
            raise ValueError(f"query must be [B x M x {d}], got {tuple(query.shape)}")
        if candidates.dim() != 4 or candidates.shape[-1] != d:
            raise ValueError(f"candidates must be [B x N x M x {d}], got {tuple(candidates.shape)}")
